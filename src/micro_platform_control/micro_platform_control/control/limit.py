"""The physical limit: minimum-time settling of the plant under the real input bound.

For one step of size ``s`` on one axis, find the piecewise-constant voltages on a fine grid
``dt_s`` that make the stepped axis settle soonest, subject to

* every voltage inside [voltage_min, voltage_max] (absolute, i.e. ``-bias .. 10 - bias`` about the
  bias);
* the stepped axis inside ``target +/- band |s|`` from sample K on (the settling constraint);
* the other two axes inside ``+/- band`` times their own paper step size at every sample (no
  cross-talk that a single-axis measurement would hide);
* at the end of the horizon the plant at rest at the target (``x_H = x_ss``, input ``u_ss = G(0)^-1
  target`` from then on), so the response stays settled after the horizon;
* ``delay_samples`` leading samples at the bias (a computation delay of that many grid samples).

Feasibility is monotone in K (a solution that settles at K also settles at K + 1), so the minimum K
is found by bisection over linear feasibility programs (scipy HiGHS). With the ZOH model

.. math:: y_k = \\sum_{j<k} C A_d^{k-1-j} B_d u_j,\\qquad x_H = \\sum_{j<H} A_d^{H-1-j} B_d u_j

every constraint is linear in the voltages. The minimum settling times bound every causal law from
below on the same grid; since overshoot is >= 0, ``(1/6) sum_axes T_min / 0.02`` bounds the paper's
Index from below.
"""

from __future__ import annotations

import functools

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linprog

from micro_platform_control.errors import SynthesisError
from micro_platform_control.experiments import AXES, PAPER_STEP_SIZES
from micro_platform_control.metrics import INDEX_OVERSHOOT_SCALE_PCT, INDEX_SETTLING_SCALE_S
from micro_platform_control.plant import PlantParameters, state_space_model
from micro_platform_control.simulation import zoh_discretise

__all__ = ['AxisLimit', 'SettlingLimit', 'minimum_time_step', 'settling_limit']


@dataclass(frozen=True)
class AxisLimit:
    """The minimum-time step on one axis.

    Attributes
    ----------
    axis : str
    step_size : float
        SI.
    settling_time_s : float
        K dt: the earliest sample from which the stepped axis stays in the band.
    overshoot_pct : float
        Overshoot of the sampled response (SPEC definition).
    volts : ndarray, shape (H, 3)
        The optimal absolute voltages on the grid (then ``u_ss`` for ever).
    outputs : ndarray, shape (H + 1, 3)
        The sampled response, y_0 .. y_H.
    dt_s : float
    """

    axis: str
    step_size: float
    settling_time_s: float
    volts: NDArray[np.float64]
    outputs: NDArray[np.float64]
    dt_s: float
    overshoot_pct: float = 0.0
    delay_samples: int = 0

    @property
    def index_term(self) -> float:
        """This axis' share of eq. (12) before the 1/6: settling/0.02 + overshoot/10."""
        return (
            self.settling_time_s / INDEX_SETTLING_SCALE_S
            + self.overshoot_pct / INDEX_OVERSHOOT_SCALE_PCT
        )


@dataclass(frozen=True)
class SettlingLimit:
    """Minimum-time settling per axis and the Index lower bound it implies."""

    axes: tuple[AxisLimit, AxisLimit, AxisLimit]
    dt_s: float
    delay_samples: int
    band: float
    minimise_index: bool = False

    @property
    def settling_time_s(self) -> list[float]:
        """Minimum settling time per axis (s)."""
        return [a.settling_time_s for a in self.axes]

    @property
    def index_lower_bound(self) -> float:
        """(1/6) sum T_min/0.02: eq. (12) with zero overshoot and the minimum settling times.

        With ``minimise_index`` it is instead the least achievable Index on this grid, (1/6) sum of
        the per-axis minima of T/0.02 + overshoot/10 (the axes are independent single-axis steps).
        """
        return (
            sum(
                a.index_term
                if not np.isnan(a.overshoot_pct)
                else a.settling_time_s / INDEX_SETTLING_SCALE_S
                for a in self.axes
            )
            / 6.0
            if self.minimise_index
            else sum(t / INDEX_SETTLING_SCALE_S for t in self.settling_time_s) / 6.0
        )


def response_matrices(
    params: PlantParameters, dt_s: float, horizon: int, substeps: int = 1
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Linear maps from H piecewise-constant input vectors (held dt_s each) to the sampled
    response.

    Returns ``(phi, psi, ad, bd)``: ``y = phi u`` stacks the outputs at ``t_q = q dt_s / substeps``
    for q = 0 .. H substeps (so ``substeps > 1`` also sees between the loop samples), ``x_H = psi
    u`` is the state at the end, and ``ad, bd`` the ZOH matrices at dt_s.
    """
    sys = state_space_model(params)
    a, b, c = np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C)
    ad_f, bd_f = zoh_discretise(a, b, dt_s / substeps)
    ad, bd = zoh_discretise(a, b, dt_s)
    n_q = horizon * substeps
    powers = [np.eye(6)]
    for _ in range(n_q):
        powers.append(ad_f @ powers[-1])
    markov = [c @ powers[i] @ bd_f for i in range(n_q)]
    phi = np.zeros((3 * (n_q + 1), 3 * horizon))
    for q in range(1, n_q + 1):
        for r in range(q):  # fine step r uses coarse input r // substeps
            j = r // substeps
            phi[3 * q : 3 * q + 3, 3 * j : 3 * j + 3] += markov[q - 1 - r]
    psi = np.zeros((6, 3 * horizon))
    for r in range(n_q):
        j = r // substeps
        psi[:, 3 * j : 3 * j + 3] += powers[n_q - 1 - r] @ bd_f
    return phi, psi, ad, bd


def _solve(
    k_settle: int,
    *,
    horizon: int,
    phi: NDArray[np.float64],
    psi: NDArray[np.float64],
    x_ss: NDArray[np.float64],
    target: NDArray[np.float64],
    tolerance: NDArray[np.float64],
    axis: int,
    du_bounds: tuple[float, float],
    delay: int,
    substeps: int = 1,
    minimise_overshoot: bool = False,
) -> tuple[NDArray[np.float64], float] | None:
    """One linear program: settle from sample ``k_settle`` on; optionally minimise the overshoot.

    Returns (voltages about the bias, overshoot as a fraction of |step|) or None if infeasible.
    Rows are scaled by 1/tolerance (outputs in units of their band) and the terminal equalities are
    row-normalised: the raw numbers (1e-8 m) are far below the LP solver's absolute tolerances.
    """
    n_u = 3 * horizon
    n_var = n_u + (1 if minimise_overshoot else 0)
    size = target[axis]
    direction = np.sign(size)
    rows, rhs = [], []

    def add(row_u: NDArray[np.float64], bound: float, overshoot_coef: float = 0.0) -> None:
        row = np.zeros(n_var)
        row[:n_u] = row_u
        if minimise_overshoot:
            row[n_u] = overshoot_coef
        rows.append(row)
        rhs.append(bound)

    for q in range(horizon * substeps + 1):
        for out in range(3):
            centre = target[out] if out == axis else 0.0
            row = phi[3 * q + out] / tolerance[out]
            if out != axis or q >= k_settle * substeps:
                add(row, centre / tolerance[out] + 1.0)
                add(-row, -centre / tolerance[out] + 1.0)
            if out == axis and minimise_overshoot:
                # direction (y_k - target) <= o |step|, in units of the band: o |step| / tol = o /
                # band
                add(
                    direction * row,
                    direction * centre / tolerance[out],
                    -abs(size) / tolerance[out],
                )
    norms = np.linalg.norm(psi, axis=1)
    a_eq = np.zeros((psi.shape[0], n_var))
    a_eq[:, :n_u] = psi / norms[:, None]
    bounds: list[tuple[float, float | None]] = [
        (0.0, 0.0) if j // 3 < delay else du_bounds for j in range(n_u)
    ]
    cost = np.zeros(n_var)
    if minimise_overshoot:
        bounds.append((0.0, None))
        cost[n_u] = 1.0
    res = linprog(
        cost,
        A_ub=np.array(rows),
        b_ub=np.array(rhs),
        A_eq=a_eq,
        b_eq=x_ss / norms,
        bounds=bounds,
        method='highs',
    )
    if res.status != 0:
        return None
    overshoot = float(res.x[n_u]) if minimise_overshoot else float('nan')
    return res.x[:n_u], overshoot


def minimum_time_step(
    axis: int,
    *,
    step_size: float | None = None,
    dt_s: float = 1e-4,
    delay_samples: int = 0,
    band: float = 0.02,
    params: PlantParameters | None = None,
    voltage_bias: float = 5.0,
    voltage_min: float = 0.0,
    voltage_max: float = 10.0,
    max_settle_s: float = 0.02,
    tail_samples: int = 10,
    minimise_index: bool = False,
    index_search_samples: int = 10,
    substeps: int = 1,
) -> AxisLimit:
    """Minimum-time settling of one single-axis step (see module docstring).

    Parameters
    ----------
    axis : int
        0 = x, 1 = y, 2 = alpha.
    step_size : float, optional
        SI; default the paper's step on that axis.
    dt_s : float, keyword-only
        Grid of the piecewise-constant input (s).
    delay_samples : int, keyword-only
        Leading grid samples held at the bias.
    band : float, keyword-only
        Settling band as a fraction of |step|.
    max_settle_s : float, keyword-only
        Search range upper end.
    tail_samples : int, keyword-only
        Samples after K before the terminal rest constraint.
    minimise_index : bool, keyword-only
        Instead of the minimum settling time alone, minimise this axis' term of the Index,
        ``T/0.02 + overshoot/10``, over K (each K with the least overshoot).
    index_search_samples : int, keyword-only
        How many K beyond the minimum are tried when ``minimise_index``.
    substeps : int, keyword-only
        Also constrain the response at ``substeps - 1`` instants between grid samples (1: grid
        samples only). With a coarse grid (the loop rate) the sampled-only optimum may ring between
        samples.

    Raises
    ------
    SynthesisError
        If no input inside the bounds settles within ``max_settle_s``.
    """
    p = params if params is not None else PlantParameters()
    size = float(PAPER_STEP_SIZES[axis] if step_size is None else step_size)
    target = np.zeros(3)
    target[axis] = size
    tolerance = band * np.abs(PAPER_STEP_SIZES)
    tolerance[axis] = band * abs(size)
    u_ss = np.linalg.solve(p.dc_gain, target)
    du_bounds = (voltage_min - voltage_bias, voltage_max - voltage_bias)
    k_max = int(np.ceil(max_settle_s / dt_s))
    horizon = k_max + tail_samples
    phi, psi, ad, bd = response_matrices(p, dt_s, horizon, substeps)
    # rest state for constant input u_ss: x = (I - Ad)^-1 Bd u_ss
    x_ss = np.asarray(np.linalg.solve(np.eye(6) - ad, bd @ u_ss), dtype=np.float64)
    solve = functools.partial(
        _solve,
        horizon=horizon,
        phi=phi,
        psi=psi,
        x_ss=x_ss,
        target=target,
        tolerance=tolerance,
        axis=axis,
        du_bounds=du_bounds,
        delay=delay_samples,
        substeps=substeps,
    )
    best = solve(k_max)
    if best is None:
        raise SynthesisError(
            f'no input in [{voltage_min}, {voltage_max}] V settles the {AXES[axis]} step of '
            f'{size:g} within {max_settle_s} s; raise max_settle_s'
        )
    lo, hi = 0, k_max  # infeasible at lo (y_0 = 0 is outside the band), feasible at hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        sol = solve(mid)
        if sol is None:
            lo = mid
        else:
            hi, best = mid, sol
    k_settle = hi
    if minimise_index:
        # the Index trades 1 % of overshoot (0.1) against 2 ms of settling (0.1): search K >= K_min
        # for the smallest per-axis term K dt / 0.02 + overshoot / 10, each K with the overshoot
        # minimised
        best_term = np.inf
        for k in range(hi, min(k_max, hi + index_search_samples) + 1):
            sol = solve(k, minimise_overshoot=True)
            if sol is None:
                continue
            term = k * dt_s / INDEX_SETTLING_SCALE_S + 100.0 * sol[1] / INDEX_OVERSHOOT_SCALE_PCT
            if term < best_term - 1e-12:
                best_term, best, k_settle = term, sol, k
    du = best[0]
    outputs = (phi @ du).reshape(horizon * substeps + 1, 3)[::substeps]
    volts = voltage_bias + du.reshape(horizon, 3)
    fine_outputs = (phi @ du).reshape(horizon * substeps + 1, 3)
    overshoot = (
        max(0.0, float(np.max(np.sign(size) * (fine_outputs[:, axis] - size)))) / abs(size) * 100.0
    )
    return AxisLimit(
        axis=AXES[axis],
        step_size=size,
        settling_time_s=k_settle * dt_s,
        overshoot_pct=overshoot,
        volts=volts,
        outputs=outputs,
        dt_s=dt_s,
        delay_samples=delay_samples,
    )


def settling_limit(
    *,
    dt_s: float = 1e-4,
    delay_samples: int = 0,
    band: float = 0.02,
    params: PlantParameters | None = None,
    max_settle_s: float = 0.02,
    minimise_index: bool = False,
    substeps: int = 1,
) -> SettlingLimit:
    """:func:`minimum_time_step` on each axis with the paper's steps; the Index lower bound."""

    def axis_limit(a: int) -> AxisLimit:
        return minimum_time_step(
            a,
            dt_s=dt_s,
            delay_samples=delay_samples,
            band=band,
            params=params,
            max_settle_s=max_settle_s,
            minimise_index=minimise_index,
            substeps=substeps,
        )

    return SettlingLimit(
        axes=(axis_limit(0), axis_limit(1), axis_limit(2)),
        dt_s=dt_s,
        delay_samples=delay_samples,
        band=band,
        minimise_index=minimise_index,
    )
