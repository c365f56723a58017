"""Time-optimal step feedforward for the two-degree-of-freedom law (issue 7, item 2).

The plant is linear, so the best input for a step of any size on axis ``a`` is the best input for a unit step
scaled by the size, and a simultaneous step is the sum of the single-axis inputs. One linear program designs
the three unit-step input sequences **together** so that every combination of the paper's steps (any signs, one
axis or all three at once) stays inside the voltage range and settles in the band:

* sequences ``f_a[j]`` (volts per unit step about the bias, j = 0..H-1, then ``G(0)^-1 e_a`` for ever);
* plant response ``m_a[k] = sum_j C A_d^(k-1-j) B_d f_a[j]`` (the model output per unit step);
* stepped axis: no overshoot, and inside ``+/- band_share_own * band`` of the target from sample K on;
* the other two axes: inside ``+/- band_share_cross * band`` of their own paper step at every sample, so that a
  simultaneous step adds at most ``band_share_own + 2 band_share_cross <= 1`` of the band;
* voltages: ``sum_a |f_a[j]| |s_a| <= budget`` per leg and sample, with ``s_a`` the paper's step sizes, so that
  the paper's steps in any sign combination stay inside 0..10 V;
* at rest at the target at the end of the horizon (``x_H = x_ss``).

K is the smallest settling sample for which the program is feasible (bisection, as in :mod:`.limit`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linprog

from micro_platform_control.errors import SynthesisError
from micro_platform_control.experiments import PAPER_STEP_SIZES
from micro_platform_control.control.limit import response_matrices
from micro_platform_control.plant import PlantParameters

__all__ = ['StepFeedforward', 'design_step_feedforward']


@dataclass(frozen=True)
class StepFeedforward:
    """Unit-step input and response sequences per axis.

    Attributes
    ----------
    volts_per_unit : ndarray, shape (H, 3, 3)
        ``[j, leg, axis]``: voltage about the bias at sample j after the command, per unit (m or rad) step on
        ``axis``; from H on the steady value ``steady_volts_per_unit``.
    outputs_per_unit : ndarray, shape (H + 1, 3, 3)
        ``[k, output, axis]``: the model's sampled response to those voltages.
    steady_volts_per_unit : ndarray, shape (3, 3)
        ``G(0)^-1``.
    settle_samples : int
        K: samples from the command after which every axis is inside its band share.
    dt_s : float
    delay_samples : int
        Leading samples of ``volts_per_unit`` held at zero (the computation delay the design assumed).
    """

    volts_per_unit: NDArray[np.float64]
    outputs_per_unit: NDArray[np.float64]
    steady_volts_per_unit: NDArray[np.float64]
    settle_samples: int
    dt_s: float
    delay_samples: int


def _program(k_settle: int, *, phi: NDArray[np.float64], psi: NDArray[np.float64], x_ss: NDArray[np.float64],
             horizon: int, substeps: int, delay: int, band: float, share_own: float, share_cross: float,
             budget: float) -> NDArray[np.float64] | None:
    """Variables: f (3 axes x 3H, per unit step scaled to the paper's size) then |f| bounds t (same size)."""
    n_u = 3 * horizon
    n_f = 3 * n_u
    n_var = 2 * n_f
    sizes = np.abs(PAPER_STEP_SIZES)
    rows: list[NDArray[np.float64]] = []
    rhs: list[float] = []
    for axis in range(3):
        off = axis * n_u
        for q in range(horizon * substeps + 1):
            for out in range(3):
                row = np.zeros(n_var)
                row[off:off + n_u] = phi[3 * q + out] / (band * sizes[out])  # output in units of its band
                if out == axis:
                    target = 1.0 / band  # the paper step, in band units
                    rows.append(row)
                    rhs.append(target)  # no overshoot
                    if q >= k_settle * substeps:
                        rows.append(-row)
                        rhs.append(-target + share_own)
                else:
                    rows.append(row)
                    rhs.append(share_cross)
                    rows.append(-row)
                    rhs.append(share_cross)
    for idx in range(n_f):  # t >= |f|
        for sign in (1.0, -1.0):
            row = np.zeros(n_var)
            row[idx] = sign
            row[n_f + idx] = -1.0
            rows.append(row)
            rhs.append(0.0)
    for j in range(horizon):  # sum over axes of |f| per leg <= budget
        for leg in range(3):
            row = np.zeros(n_var)
            for axis in range(3):
                row[n_f + axis * n_u + 3 * j + leg] = 1.0
            rows.append(row)
            rhs.append(budget)
    norms = np.linalg.norm(psi, axis=1)
    eq_rows, eq_rhs = [], []
    for axis in range(3):
        block = np.zeros((6, n_var))
        block[:, axis * n_u:(axis + 1) * n_u] = psi / norms[:, None]
        eq_rows.append(block)
        eq_rhs.append(x_ss[:, axis] / norms)
    bounds = []
    for axis in range(3):
        bounds += [(0.0, 0.0) if j // 3 < delay else (None, None) for j in range(n_u)]
    bounds += [(0.0, None)] * n_f
    cost = np.zeros(n_var)
    cost[n_f:] = 1e-3  # among feasible inputs prefer small ones
    res = linprog(cost, A_ub=np.array(rows), b_ub=np.array(rhs), A_eq=np.vstack(eq_rows),
                  b_eq=np.concatenate(eq_rhs), bounds=bounds, method='highs')
    return res.x[:n_f] if res.status == 0 else None


def design_step_feedforward(*, dt_s: float, delay_samples: int = 1, params: PlantParameters | None = None,
                            band: float = 0.02, share_own: float = 0.5, share_cross: float = 0.25,
                            voltage_budget: float = 4.5, max_settle_samples: int = 40,
                            tail_samples: int = 8, substeps: int = 4) -> StepFeedforward:
    """Design the unit-step feedforward sequences (module docstring).

    Parameters
    ----------
    dt_s : float, keyword-only
        Loop sample time (s).
    delay_samples : int, keyword-only
        Computation delay in samples (the law's output at sample k is applied over [k+1, k+2)).
    params : PlantParameters, optional
        The model the sequences are designed for (nominal by default; autotuning passes the identified one).
    band, share_own, share_cross : float, keyword-only
        Settling band (fraction of the step) and the shares of it given to the stepped axis and to each
        cross-coupled axis (``share_own + 2 share_cross <= 1``).
    voltage_budget : float, keyword-only
        Largest sum over axes of the paper-step voltages per leg (V); 4.5 leaves 0.5 V of the 5 V each side of
        the bias for the feedback.
    max_settle_samples, tail_samples : int, keyword-only
        Search range for K and samples between K and the terminal rest constraint.
    substeps : int, keyword-only
        The band and overshoot constraints also hold at ``substeps - 1`` instants between loop samples, so the
        continuous response settles, not just its samples (an input that only zeroes the sampled error rings
        between samples through the sampling zero near z = -1).

    Raises
    ------
    SynthesisError
        If no sequences within the budget settle within ``max_settle_samples``.
    """
    if share_own + 2 * share_cross > 1.0 + 1e-12:
        raise SynthesisError(f'share_own + 2 share_cross must be <= 1, got {share_own + 2 * share_cross:g}')
    p = params if params is not None else PlantParameters()
    horizon = max_settle_samples + tail_samples
    phi, psi, ad, bd = response_matrices(p, dt_s, horizon, substeps)
    steady = np.linalg.inv(p.dc_gain)
    targets = np.diag(PAPER_STEP_SIZES)  # column a: the paper step on axis a
    x_ss = np.linalg.solve(np.eye(6) - ad, bd @ (steady @ targets))
    args = dict(phi=phi, psi=psi, x_ss=x_ss, horizon=horizon, substeps=substeps, delay=delay_samples, band=band,
                share_own=share_own, share_cross=share_cross, budget=voltage_budget)
    best = _program(max_settle_samples, **args)
    if best is None:
        raise SynthesisError(f'no feedforward within {voltage_budget} V settles the paper steps within '
                             f'{max_settle_samples} samples of {dt_s * 1e3:g} ms')
    lo, hi = delay_samples, max_settle_samples
    while hi - lo > 1:
        mid = (lo + hi) // 2
        sol = _program(mid, **args)
        if sol is None:
            lo = mid
        else:
            hi, best = mid, sol
    n_u = 3 * horizon
    volts = np.empty((horizon, 3, 3))
    outputs = np.empty((horizon + 1, 3, 3))
    for axis in range(3):
        f = best[axis * n_u:(axis + 1) * n_u] / PAPER_STEP_SIZES[axis]
        volts[:, :, axis] = f.reshape(horizon, 3)
        outputs[:, :, axis] = (phi @ f).reshape(horizon * substeps + 1, 3)[::substeps]
    return StepFeedforward(volts_per_unit=volts, outputs_per_unit=outputs, steady_volts_per_unit=steady,
                           settle_samples=hi, dt_s=dt_s, delay_samples=delay_samples)
