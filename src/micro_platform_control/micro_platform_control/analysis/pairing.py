"""Which voltage command was held over each pose sample of a recorded run (identification and
replay).

A command of the current contract (micro_platform_interfaces/VoltageCommand) names the sample it
answers by its ``header.stamp``, so the input of pose sample k is the command stamped ``t_k``
(*stamp* pairing), held over ``[t_k, t_{k+1})``; a sample without such a command keeps the previous
input (zero-order hold), and the number of such samples is reported.

Bags of the earlier contract hold header-less ``std_msgs/Float64MultiArray`` commands. There the
graph answered every pose sample with exactly one command, so with as many commands as pose samples
command j belongs to sample j (*sequence* pairing). Otherwise the only time a command has is its
MCAP log time, the recorder's receive time on its own clock, which in lockstep runs ahead of the
sample time by up to ~0.1 s (measured: a log-time ZOH of a lockstep sine dwell gave wn 283 rad/s
and zeta 1.12 for the nominal 223.05 rad/s / 0.9103 plant), so *log_time* pairing is a fallback
with a warning.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.analysis.run import RunData
from micro_platform_control.errors import InvalidInputError

__all__ = ['PAIRINGS', 'held_inputs', 'inputs_at_samples']

#: How voltage commands are paired with pose samples (:func:`inputs_at_samples`).
PAIRINGS = ('auto', 'stamp', 'sequence', 'log_time')


def held_inputs(
    t_s: NDArray[np.float64],
    volts_t_s: NDArray[np.float64],
    volts: NDArray[np.float64],
    *,
    voltage_bias: float,
) -> NDArray[np.float64]:
    """Voltage in force at each time: the last command at or before it (ZOH), ``voltage_bias``
    before any."""
    idx = np.searchsorted(volts_t_s, t_s + 1e-9, side='right') - 1
    u = np.full((t_s.size, 3), float(voltage_bias))
    ok = idx >= 0
    u[ok] = volts[idx[ok]]
    return u


def inputs_at_samples(
    run: RunData, *, pairing: str = 'auto', bias_v: float | None = None
) -> tuple[NDArray[np.float64], str, list[str]]:
    """The voltages held over each pose sample (module docstring).

    Parameters
    ----------
    run : RunData
    pairing : {'auto', 'stamp', 'sequence', 'log_time'}, keyword-only
        ``stamp``: the command stamped with the sample's time (needs stamped commands);
        ``sequence``: command j answers pose sample j (needs equal counts); ``log_time``: the last
        command logged at or before ``t_k``; ``auto``: stamp for stamped commands, else sequence
        when the counts are equal, else log time.
    bias_v : float, optional, keyword-only
        Voltage before the first command; default the median command.

    Returns
    -------
    u : ndarray, shape (n, 3)
    used : str
        The pairing applied.
    warnings : list of str

    Raises
    ------
    InvalidInputError
        Unknown ``pairing``, ``stamp`` on header-less commands, or ``sequence`` with unequal counts
        (both counts named).
    """
    if pairing not in PAIRINGS:
        raise InvalidInputError(f'pairing must be one of {list(PAIRINGS)}, got {pairing!r}')
    n_pose, n_volts = run.pose_t_s.size, run.volts_t_s.size
    bias = float(np.median(run.volts)) if bias_v is None else float(bias_v)
    if pairing == 'stamp' and not run.volts_stamped:
        raise InvalidInputError(
            f'{run.bag}: the voltage commands have no stamp (an older bag with '
            'Float64MultiArray commands); use pairing sequence or log_time'
        )
    if pairing in ('auto', 'stamp') and run.volts_stamped:
        u = held_inputs(run.pose_t_s, run.volts_t_s, run.volts, voltage_bias=bias)
        idx = np.minimum(np.searchsorted(run.volts_t_s, run.pose_t_s), max(n_volts - 1, 0))
        answered = (
            (n_volts > 0) & (run.volts_t_s[idx] == run.pose_t_s)
            if n_volts
            else np.zeros(n_pose, bool)
        )
        missing = int(n_pose - np.count_nonzero(answered))
        warnings = (
            [
                f'{run.bag}: {missing} of {n_pose} pose samples have no command stamped with '
                'their time '
                '(the previous input is held there)'
            ]
            if missing
            else []
        )
        return u, 'stamp', warnings
    if pairing == 'sequence' and n_pose != n_volts:
        raise InvalidInputError(
            f'{run.bag}: sequence pairing needs one voltage command per pose sample, the bag '
            f'has {n_volts} commands and {n_pose} pose samples; use pairing log_time'
        )
    if pairing in ('auto', 'sequence') and n_pose == n_volts:
        return np.array(run.volts, dtype=float), 'sequence', []
    warnings = []
    if pairing == 'auto':
        warnings.append(
            f'{run.bag}: {n_volts} voltage commands for {n_pose} pose samples (messages missing), '
            'so commands are placed by their log time (receive time of the recorder), which can '
            'misplace them by many samples in a lockstep run'
        )
    return (
        held_inputs(run.pose_t_s, run.volts_t_s, run.volts, voltage_bias=bias),
        'log_time',
        warnings,
    )
