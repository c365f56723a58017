"""Step-response metrics and the paper's performance Index (SPEC section 5, paper eq. 12 of Sec.
V).

All functions take plain arrays (time in s, signal in SI) and are used by the offline experiment,
by ``micro-platform table2`` and by the bag analysis alike: one implementation of each definition.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control.errors import InvalidInputError

__all__ = [
    'StepMetrics',
    'step_metrics',
    'paper_index',
    'INDEX_OVERSHOOT_SCALE_PCT',
    'INDEX_SETTLING_SCALE_S',
]

#: Normalisation of overshoot in the Index (paper: "10 % ... selected from requirement of the
#: performance").
INDEX_OVERSHOOT_SCALE_PCT = 10.0
#: Normalisation of settling time in the Index (paper: 0.02 s).
INDEX_SETTLING_SCALE_S = 0.02


@dataclass(frozen=True)
class StepMetrics:
    """Metrics of one step response (SPEC section 5 definitions).

    Attributes
    ----------
    t_cmd_s : float
        Time of the command change.
    step_size : float
        Target minus the previous target (SI, signed).
    overshoot_pct : float
        max(0, peak excursion past the target in the step's direction) / |step| x 100.
    settling_time_s : float or None
        Time from the command to the last entry into ``|y - target| <= band |step|`` after which y
        stays inside until the window ends; None if it never settles.
    rise_time_s : float or None
        Time from the first crossing of 10 % to the first crossing of 90 % of the step; None if not
        reached.
    steady_state_error : float
        Target minus the mean of y over the last 10 % of the window (at least one sample), SI.
    """

    t_cmd_s: float
    step_size: float
    overshoot_pct: float
    settling_time_s: float | None
    rise_time_s: float | None
    steady_state_error: float

    def as_dict(self) -> dict[str, float | None]:
        """The metrics as a plain dict (JSON-ready)."""
        return asdict(self)


def _first_crossing_time(
    t: NDArray[np.float64], progress: NDArray[np.float64], level: float
) -> float | None:
    """Time at which ``progress`` first reaches ``level``, linearly interpolated between
    samples."""
    idx = np.flatnonzero(progress >= level)
    if idx.size == 0:
        return None
    k = int(idx[0])
    if k == 0:
        return float(t[0])
    p0, p1 = progress[k - 1], progress[k]
    frac = (level - p0) / (p1 - p0) if p1 != p0 else 0.0
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def step_metrics(
    t_s: ArrayLike,
    y: ArrayLike,
    *,
    t_cmd_s: float,
    initial: float,
    target: float,
    band: float = 0.02,
) -> StepMetrics:
    """Measure one step response over its window.

    Parameters
    ----------
    t_s : array_like
        Sample times of the window (s), increasing; samples before ``t_cmd_s`` are ignored.
    y : array_like
        Measured output at ``t_s`` (SI).
    t_cmd_s : float, keyword-only
        Time the command changed.
    initial, target : float, keyword-only
        Previous and new command value; ``step = target - initial`` must be non-zero.
    band : float, keyword-only
        Settling band as a fraction of |step| (SPEC default 0.02).

    Returns
    -------
    StepMetrics

    Raises
    ------
    InvalidInputError
        On a zero or non-finite step, a non-positive band, or no samples at or after the command.
    """
    t = np.asarray(t_s, dtype=float)
    yy = np.asarray(y, dtype=float)
    step = float(target) - float(initial)
    if not np.isfinite(step) or step == 0.0:
        raise InvalidInputError(f'step size must be finite and non-zero, got {step!r}')
    if not (np.isfinite(band) and band > 0.0):
        raise InvalidInputError(f'band must be > 0, got {band!r}')
    keep = t >= t_cmd_s
    t, yy = t[keep], yy[keep]
    finite = np.isfinite(yy)
    t, yy = t[finite], yy[finite]
    if t.size == 0:
        raise InvalidInputError(f'no finite samples at or after the command at t={t_cmd_s:.6f} s')
    direction = np.sign(step)
    progress = (yy - initial) / step  # 0 before, 1 at target
    excursion = float(np.max((yy - target) * direction))
    overshoot = max(0.0, excursion) / abs(step) * 100.0
    outside = np.abs(yy - target) > band * abs(step)
    if outside[-1]:
        settling: float | None = None
    elif not outside.any():
        settling = float(t[0] - t_cmd_s)
    else:
        last_out = int(np.flatnonzero(outside)[-1])
        settling = float(t[last_out + 1] - t_cmd_s)
    t10 = _first_crossing_time(t, progress, 0.1)
    t90 = _first_crossing_time(t, progress, 0.9)
    rise = None if (t10 is None or t90 is None) else t90 - t10
    tail = max(1, int(np.ceil(0.1 * t.size)))
    steady_state_error = float(target - np.mean(yy[-tail:]))
    return StepMetrics(
        t_cmd_s=float(t_cmd_s),
        step_size=step,
        overshoot_pct=float(overshoot),
        settling_time_s=settling,
        rise_time_s=rise,
        steady_state_error=steady_state_error,
    )


def paper_index(
    overshoot_pct: Sequence[float] | Mapping[str, float],
    settling_time_s: Sequence[float | None] | Mapping[str, float | None],
) -> float:
    """The paper's smaller-the-better Index (its second eq. (12), Sec. V).

    .. math:: Index = \\frac{1}{6}\\Big(\\sum_{x,y,\\alpha} \\frac{overshoot}{10} +
              \\sum_{x,y,\\alpha} \\frac{settling\\ time}{0.02}\\Big)

    Overshoot in percent, settling time in seconds, one step per axis. A step that never settles
    makes the Index infinite. (The paper numbers this equation (12) a second time; the first (12)
    is the synthesis problem.)
    """
    os_values = (
        list(overshoot_pct.values()) if isinstance(overshoot_pct, Mapping) else list(overshoot_pct)
    )
    st_values = (
        list(settling_time_s.values())
        if isinstance(settling_time_s, Mapping)
        else list(settling_time_s)
    )
    if len(os_values) != 3 or len(st_values) != 3:
        raise InvalidInputError(
            f'the Index needs one step per axis (3 values each), got {len(os_values)} and '
            f'{len(st_values)}'
        )
    settled = [float(s) for s in st_values if s is not None]
    if len(settled) != 3:
        return float('inf')
    total = sum(float(o) / INDEX_OVERSHOOT_SCALE_PCT for o in os_values)
    total += sum(s / INDEX_SETTLING_SCALE_S for s in settled)
    return total / 6.0
