"""Step feedforward for the two-degree-of-freedom laws: time-optimal and smooth.

The plant is linear, so the input for a step of any size on axis ``a`` is the input for a unit step
scaled by the size, and a simultaneous step is the sum of the single-axis inputs. Every sequence
here moves along the decoupling direction ``G(0)^-1 e_a`` (volts ``f_a[j] = G(0)^-1 e_a s_a[j]``
with a scalar ``s_a``): with identical legs (eq. 9 has one denominator) that moves axis ``a`` alone
at every instant, so any combination of steps settles like each step alone.

**Time-optimal** (:func:`design_step_feedforward`): one linear program designs the three scalar
sequences together, subject to

* stepped axis: no overshoot, and inside ``+/- share_own * band`` of the target from sample K on,
  checked also at ``substeps - 1`` instants between samples;
* the other two axes inside ``+/- share_cross * band`` of their own paper step (a check: zero for
  identical legs, binding for a plant whose legs differ);
* voltages: ``sum_a |G(0)^-1[i, a]| |s_a[j]| |step_a| <= budget`` per leg and sample, with the
  paper's step sizes, so that the paper's steps in any sign combination stay inside 0..10 V;
* at rest at the target at the end of the horizon (``x_H = x_ss``).

K is the smallest settling sample for which the program is feasible (bisection, as in
:mod:`.limit`).

**Smooth** (:func:`smooth_step_feedforward`): the model inverse of a minimum-jerk trajectory ``m(t)
= 10 s^3 - 15 s^4 + 6 s^5``, ``s = t/T_r``: ``u = m + (2 zeta/wn) m' + m''/wn^2`` per unit step
(the decoupled plant ``wn^2/(s^2 + 2 zeta wn s + wn^2)``), sampled at mid-period. Slower, but its
input has no sharp edges, so a plant that differs from the model is excited much less (the robust
law uses it).
"""

from __future__ import annotations

import functools

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linprog

from micro_platform_control.errors import SynthesisError
from micro_platform_control.experiments import PAPER_STEP_SIZES
from micro_platform_control.control.limit import response_matrices
from micro_platform_control.plant import PlantParameters

__all__ = ['StepFeedforward', 'design_step_feedforward', 'smooth_step_feedforward']


@dataclass(frozen=True)
class StepFeedforward:
    """Unit-step input and response sequences per axis.

    Attributes
    ----------
    volts_per_unit : ndarray, shape (H, 3, 3)
        ``[j, leg, axis]``: voltage about the bias at sample j after the command, per unit (m or
        rad) step on ``axis``; from H on the steady value ``steady_volts_per_unit``.
    outputs_per_unit : ndarray, shape (H + 1, 3, 3)
        ``[k, output, axis]``: the model's sampled response to those voltages.
    steady_volts_per_unit : ndarray, shape (3, 3)
        ``G(0)^-1``.
    settle_samples : int
        K: samples from the command after which every axis is inside its band share.
    dt_s : float
    delay_samples : int
        Leading samples of ``volts_per_unit`` held at zero (the computation delay the design
        assumed).
    """

    volts_per_unit: NDArray[np.float64]
    outputs_per_unit: NDArray[np.float64]
    steady_volts_per_unit: NDArray[np.float64]
    settle_samples: int
    dt_s: float
    delay_samples: int
    kind: str = 'time-optimal'
    """What the sequences are (for reports)."""


def _program(
    k_settle: int,
    *,
    phis: list[NDArray[np.float64]],
    psis: list[NDArray[np.float64]],
    x_ss: NDArray[np.float64],
    horizon: int,
    substeps: int,
    delay: int,
    band: float,
    share_own: float,
    share_cross: float,
    budget: float,
    leg_weights: NDArray[np.float64],
    step_budget: float | None = None,
) -> NDArray[np.float64] | None:
    """Variables: s (3 axes x H, per paper-size step), |s| bounds t (same size), then, with a
    ``step_budget``, bounds r on the sample-to-sample changes |s[j] - s[j-1]| (same size);
    returns s or None."""
    n_s = 3 * horizon
    n_var = (3 if step_budget is not None else 2) * n_s
    sizes = np.abs(PAPER_STEP_SIZES)
    rows: list[NDArray[np.float64]] = []
    rhs: list[float] = []
    for axis in range(3):
        off = axis * horizon
        for q in range(horizon * substeps + 1):
            for out in range(3):
                row = np.zeros(n_var)
                row[off : off + horizon] = phis[axis][3 * q + out] / (
                    band * sizes[out]
                )  # in units of the band
                if out == axis:
                    target = 1.0 / band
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
    for idx in range(n_s):  # t >= |s|
        for sign in (1.0, -1.0):
            row = np.zeros(n_var)
            row[idx] = sign
            row[n_s + idx] = -1.0
            rows.append(row)
            rhs.append(0.0)
    for j in range(horizon):  # sum over axes of |volts| per leg <= budget
        for leg in range(3):
            row = np.zeros(n_var)
            for axis in range(3):
                row[n_s + axis * horizon + j] = leg_weights[leg, axis]
            rows.append(row)
            rhs.append(budget)
    if step_budget is not None:
        # r >= |s[j] - s[j-1]| (s[-1] = 0), and per leg sum over axes of |change| <= step_budget
        for axis in range(3):
            off = axis * horizon
            for j in range(horizon):
                for sign in (1.0, -1.0):
                    row = np.zeros(n_var)
                    row[off + j] = sign
                    if j:
                        row[off + j - 1] = -sign
                    row[2 * n_s + off + j] = -1.0
                    rows.append(row)
                    rhs.append(0.0)
        for j in range(horizon):
            for leg in range(3):
                row = np.zeros(n_var)
                for axis in range(3):
                    row[2 * n_s + axis * horizon + j] = leg_weights[leg, axis]
                rows.append(row)
                rhs.append(step_budget)
    eq_rows, eq_rhs = [], []
    for axis in range(3):
        norms = np.linalg.norm(psis[axis], axis=1)
        norms[norms == 0] = 1.0
        block = np.zeros((6, n_var))
        block[:, axis * horizon : (axis + 1) * horizon] = psis[axis] / norms[:, None]
        eq_rows.append(block)
        eq_rhs.append(x_ss[:, axis] / norms)
    bounds: list[tuple[float | None, float | None]] = []
    for axis in range(3):
        bounds += [(0.0, 0.0) if j < delay else (None, None) for j in range(horizon)]
    bounds += [(0.0, None)] * (n_var - n_s)
    cost = np.zeros(n_var)
    cost[n_s : 2 * n_s] = 1e-3  # among feasible inputs prefer small ones
    res = linprog(
        cost,
        A_ub=np.array(rows),
        b_ub=np.array(rhs),
        A_eq=np.vstack(eq_rows),
        b_eq=np.concatenate(eq_rhs),
        bounds=bounds,
        method='highs',
    )
    return res.x[:n_s] if res.status == 0 else None


def design_step_feedforward(
    *,
    dt_s: float,
    delay_samples: int = 1,
    params: PlantParameters | None = None,
    band: float = 0.02,
    share_own: float = 0.9,
    share_cross: float = 0.05,
    voltage_budget: float = 4.5,
    max_settle_samples: int = 40,
    tail_samples: int = 8,
    substeps: int = 4,
    max_step_v: float | None = None,
) -> StepFeedforward:
    """Design the unit-step feedforward sequences (module docstring).

    Parameters
    ----------
    dt_s : float, keyword-only
        Loop sample time (s).
    delay_samples : int, keyword-only
        Computation delay in samples (the law's output at sample k is applied over [k+1, k+2)).
    params : PlantParameters, optional
        The model the sequences are designed for (nominal by default; autotuning passes the
        identified one).
    band, share_own, share_cross : float, keyword-only
        Settling band (fraction of the step) and the shares of it given to the stepped axis and to
        each cross-coupled axis (``share_own + 2 share_cross <= 1``).
    voltage_budget : float, keyword-only
        Largest sum over axes of the paper-step voltages per leg (V); 4.5 leaves 0.5 V of the 5 V
        each side of the bias for the feedback.
    max_settle_samples, tail_samples : int, keyword-only
        Search range for K and samples between K and the terminal rest constraint.
    substeps : int, keyword-only
        The band and overshoot constraints also hold at ``substeps - 1`` instants between loop
        samples, so the continuous response settles, not just its samples (an input that only
        zeroes the sampled error rings between samples through the sampling zero near z = -1).
    max_step_v : float or None, keyword-only
        Largest change per leg from one sample to the next (V), summed over axes like the budget
        (``sum_a |G(0)^-1[i, a]| |s_a[j] - s_a[j-1]| |step_a| <= max_step_v``): a slew limit
        downstream (the hardware bridge's ``slew_rate_v_per_s`` times the period) then passes the
        sequence unchanged. None: no limit (the paper-faithful design).

    Raises
    ------
    SynthesisError
        If no sequences within the budget settle within ``max_settle_samples``.
    """
    if share_own + 2 * share_cross > 1.0 + 1e-12:
        raise SynthesisError(
            f'share_own + 2 share_cross must be <= 1, got {share_own + 2 * share_cross:g}'
        )
    p = params if params is not None else PlantParameters()
    horizon = max_settle_samples + tail_samples
    phi, psi, ad, bd = response_matrices(p, dt_s, horizon, substeps)
    steady = np.asarray(np.linalg.inv(p.dc_gain), dtype=np.float64)
    # per axis: inputs along G(0)^-1 e_a, scaled to the paper's step size
    directions = [
        np.kron(np.eye(horizon), (steady[:, a] * PAPER_STEP_SIZES[a])[:, None]) for a in range(3)
    ]
    phis = [phi @ e for e in directions]
    psis = [psi @ e for e in directions]
    targets = np.diag(PAPER_STEP_SIZES)
    x_ss = np.asarray(np.linalg.solve(np.eye(6) - ad, bd @ (steady @ targets)), dtype=np.float64)
    leg_weights = np.abs(steady) * np.abs(PAPER_STEP_SIZES)[None, :]
    program = functools.partial(
        _program,
        phis=phis,
        psis=psis,
        x_ss=x_ss,
        horizon=horizon,
        substeps=substeps,
        delay=delay_samples,
        band=band,
        share_own=share_own,
        share_cross=share_cross,
        budget=voltage_budget,
        leg_weights=leg_weights,
        step_budget=max_step_v,
    )
    best = program(max_settle_samples)
    if best is None:
        raise SynthesisError(
            f'no feedforward within {voltage_budget} V settles the paper steps within '
            f'{max_settle_samples} samples of {dt_s * 1e3:g} ms'
        )
    lo, hi = delay_samples, max_settle_samples
    while hi - lo > 1:
        mid = (lo + hi) // 2
        sol = program(mid)
        if sol is None:
            lo = mid
        else:
            hi, best = mid, sol
    volts = np.empty((horizon, 3, 3))
    outputs = np.empty((horizon + 1, 3, 3))
    for axis in range(3):
        scalar = best[axis * horizon : (axis + 1) * horizon]  # per paper-size step
        volts[:, :, axis] = np.outer(scalar, steady[:, axis])  # per unit step: the size cancels
        outputs[:, :, axis] = (phis[axis] @ scalar).reshape(horizon * substeps + 1, 3)[
            ::substeps
        ] / PAPER_STEP_SIZES[axis]
    return StepFeedforward(
        volts_per_unit=volts,
        outputs_per_unit=outputs,
        steady_volts_per_unit=steady,
        settle_samples=hi,
        dt_s=dt_s,
        delay_samples=delay_samples,
    )


def smooth_step_feedforward(
    *,
    dt_s: float,
    rise_time_s: float,
    delay_samples: int = 1,
    params: PlantParameters | None = None,
) -> StepFeedforward:
    """Model inverse of a minimum-jerk unit step of duration ``rise_time_s`` (module docstring).

    The law computes ``u`` at sample k and the plant gets it over [k + delay, k + delay + 1), so
    the sequence is ``u((j - delay + 1/2) dt)`` for j >= delay; ``outputs_per_unit`` is the model's
    exact sampled response to it (so the feedback of the two-degree-of-freedom law sees no error on
    the model).

    Raises
    ------
    SynthesisError
        If ``rise_time_s`` is not longer than one sample.
    """
    if not (np.isfinite(rise_time_s) and rise_time_s > dt_s):
        raise SynthesisError(
            f'rise_time_s must be longer than one sample ({dt_s} s), got {rise_time_s!r}'
        )
    p = params if params is not None else PlantParameters()
    wn, zeta = p.natural_frequency_rad_s, p.damping_ratio
    steady = np.asarray(np.linalg.inv(p.dc_gain), dtype=np.float64)
    horizon = int(np.ceil(rise_time_s / dt_s)) + delay_samples + 2
    t = (np.arange(horizon) - delay_samples + 0.5) * dt_s
    sn = np.clip(t / rise_time_s, 0.0, 1.0)
    inside = (t > 0) & (t < rise_time_s)
    m = 10 * sn**3 - 15 * sn**4 + 6 * sn**5
    m1 = np.where(inside, (30 * sn**2 - 60 * sn**3 + 30 * sn**4) / rise_time_s, 0.0)
    m2 = np.where(inside, (60 * sn - 180 * sn**2 + 120 * sn**3) / rise_time_s**2, 0.0)
    scalar = np.where(np.arange(horizon) < delay_samples, 0.0, m + 2 * zeta / wn * m1 + m2 / wn**2)
    phi, _, _, _ = response_matrices(p, dt_s, horizon, 1)
    volts = np.empty((horizon, 3, 3))
    outputs = np.empty((horizon + 1, 3, 3))
    for axis in range(3):
        volts[:, :, axis] = np.outer(scalar, steady[:, axis])
        outputs[:, :, axis] = (phi @ volts[:, :, axis].reshape(-1)).reshape(horizon + 1, 3)
    # the last sample is not exactly at rest (ZOH of a smooth input): two-DOF treats it as the
    # settled model
    return StepFeedforward(
        volts_per_unit=volts,
        outputs_per_unit=outputs,
        steady_volts_per_unit=steady,
        settle_samples=int(np.ceil(rise_time_s / dt_s)) + delay_samples,
        dt_s=dt_s,
        delay_samples=delay_samples,
        kind=f'minimum-jerk {rise_time_s * 1e3:g} ms',
    )
