"""Model validation: the recorded voltages through the plant model, compared with the recorded
pose.

Input: the voltage command in force at each pose sample, paired as identification does
(:func:`~micro_platform_control.analysis.pairing.inputs_at_samples`): the command stamped with the
sample's time (older header-less bags: by sequence, else by log time; ``voltage_bias`` on every leg
before the first command). The plant model is
:class:`~micro_platform_control.simulation.PlantSimulator` (exact ZOH of eq. 8, non-idealities off)
at the median pose sample period, started at rest.

The model output is aligned to the recording by

* a transport delay of ``d`` whole samples (``u`` shifted by ``d``), chosen in
  0..``max_delay_samples`` to maximise the mean fit (the model is LTI, so a shifted input gives the
  shifted output: one simulation);
* a constant pose offset per axis (least squares: the mean of recorded minus model), since the pose
  at the operating point is not part of the model.

Fit per axis (NRMSE, the "fit %" of system identification toolboxes):

.. math:: fit = 100 \\left(1 - \\frac{\\lVert y - \\hat y \\rVert_2}{\\lVert y - \\bar y \\rVert_2}\\right)
"""  # noqa: E501

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.analysis.pairing import held_inputs, inputs_at_samples
from micro_platform_control.analysis.run import RunData
from micro_platform_control.analysis.sysid import common_prefix
from micro_platform_control.errors import BagError, InvalidInputError
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import PlantSimulator

__all__ = ['ReplayResult', 'held_inputs', 'nrmse_fit_pct', 'replay_run']


@dataclass(frozen=True)
class ReplayResult:
    """Model vs recording: times (s), recorded and model pose (n, 3), inputs (n, 3), fit % per
    axis."""

    bag: str
    t_s: NDArray[np.float64]
    recorded: NDArray[np.float64]
    model: NDArray[np.float64]
    volts: NDArray[np.float64]
    fit_pct: NDArray[np.float64]
    delay_samples: int
    dt_s: float
    offset: NDArray[np.float64]

    def as_dict(self) -> dict[str, object]:
        """JSON-ready summary."""
        return {
            'bag': self.bag,
            'fit_pct': dict(zip(('x', 'y', 'alpha'), map(float, self.fit_pct))),
            'delay_samples': self.delay_samples,
            'dt_s': self.dt_s,
            'samples': int(self.t_s.size),
            'pose_offset': [float(v) for v in self.offset],
        }


def nrmse_fit_pct(y: NDArray[np.float64], y_hat: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per-column fit % (module docstring); NaN for a column with no variation."""
    y = np.asarray(y, float).reshape(len(y), -1)
    y_hat = np.asarray(y_hat, float).reshape(len(y_hat), -1)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    num = np.linalg.norm(y - y_hat, axis=0)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(den > 0, 100.0 * (1.0 - num / den), np.nan)


def replay_run(
    run: RunData,
    *,
    params: PlantParameters | None = None,
    voltage_bias: float = 5.0,
    max_delay_samples: int = 5,
) -> ReplayResult:
    """Feed the recorded voltages through the plant model; fit per axis (module docstring).

    Raises
    ------
    BagError
        No voltage commands, or too few pose samples.
    """
    if run.volts_t_s.size == 0:
        raise BagError(
            f'{run.bag}: no voltage commands ({run.namespace}/fine/voltage_cmd) to replay'
        )
    if run.pose_t_s.size < 10:
        raise BagError(
            f'{run.bag}: only {run.pose_t_s.size} pose samples, need at least 10 to replay'
        )
    if not 0 <= int(max_delay_samples) < run.pose_t_s.size:
        raise InvalidInputError(
            f'max_delay_samples must be in 0..{run.pose_t_s.size - 1} (the bag has '
            f'{run.pose_t_s.size} pose samples), got {max_delay_samples}'
        )
    dt = run.sample_period_s
    t = run.pose_t_s
    run, _ = common_prefix(run)
    t = run.pose_t_s
    u, _, _ = inputs_at_samples(run, pairing='auto', bias_v=voltage_bias)
    sim = PlantSimulator(
        dt_s=dt,
        params=params if params is not None else PlantParameters(),
        voltage_bias=voltage_bias,
    )
    # one simulation on a uniform grid; the recording may have gaps, so index by the nearest grid
    # sample
    k = np.rint((t - t[0]) / dt).astype(np.int64)
    n = int(k[-1]) + 1 + max_delay_samples
    # the input held over each grid sample: the paired input of the pose sample at or before it
    owner = np.searchsorted(k, np.arange(n), side='right') - 1
    grid_u = np.where((owner >= 0)[:, None], u[np.maximum(owner, 0)], float(voltage_bias))
    y_grid = sim.run_open_loop(grid_u)
    best = None
    for d in range(max_delay_samples + 1):
        shifted = np.vstack([np.zeros((d, 3)), y_grid[: n - d]])[k]
        offset = np.mean(run.pose - shifted, axis=0)
        fit = nrmse_fit_pct(run.pose, shifted + offset)
        score = float(np.nanmean(fit)) if np.any(np.isfinite(fit)) else -np.inf
        if best is None or score > best[0]:
            best = (score, d, shifted + offset, fit, offset)
    assert best is not None
    _, d, model, fit, offset = best
    return ReplayResult(
        bag=run.bag,
        t_s=t,
        recorded=run.pose,
        model=model,
        volts=u,
        fit_pct=fit,
        delay_samples=d,
        dt_s=dt,
        offset=offset,
    )
