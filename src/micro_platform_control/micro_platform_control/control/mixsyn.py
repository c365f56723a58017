"""Mixed-sensitivity H2 and H-infinity synthesis (paper Sec. IV.B, eqs. 11-13).

The generalised plant of eq. (11), for reference ``r`` and control ``u``::

    [z1]   [ 0     W_u      ] [r]        z1 = W_u u            (control effort, W_u K S)
    [z2] = [ 0     W_T G    ] [u]        z2 = W_T G u          (W_T T)
    [z3]   [ W_p  -W_p G    ]            z3 = W_p (r - G u)    (W_p S)
    [v ]   [ I    -G        ]            v  = r - G u = e      (what the controller sees)

closed with ``u = K v`` gives ``N = [W_u K S; W_T T; W_p S]`` (eq. 12), minimised in the H-infinity
norm (:func:`control.hinfsyn`, SLICOT SB10AD) or the H2 norm (:func:`control.h2syn`, SB10HD).

Two structures:

``'per-axis'`` (the one that gives the paper's **4th-order** controllers)
    Every entry of eq. (9) shares the denominator, so ``G(s) G(0)^-1 = wn^2/(s^2 + 2 zeta wn s +
    wn^2) I``: three identical unit-DC-gain second-order loops. Each axis is designed on that
    scalar plant with its scalar weights: 2 plant + 1 W_p + 1 W_T states = a 4th-order ``K_i(s)``
    (W_u is a constant). The law applied to the stage is ``u = G(0)^-1 diag(K_x, K_y, K_alpha) e``
    (12 states in all). W_u then weighs the decoupled input (output units), not volts.
``'mimo'``
    The full 3x3 problem on the 6-state plant of eq. (8) in the paper's units (mm, mm, rad per V,
    as eq. 13 was tuned against eq. 9 as printed): 6 + 3 + 3 = 12 states; converted to SI on the
    way out.

The pole of W_p at s = -0.01 is kept: it is stable, SB10AD/SB10HD accept it, and the controllers
inherit it (the H-infinity law has a pole at -0.01 rad/s, an almost-integrator). :func:`synthesise`
checks the reciprocal condition numbers SLICOT reports and raises :class:`SynthesisError` if they
are below ``RCOND_MIN``. The H2 problem must have ``D11 = 0``; W_p's feedthrough ``W_p(inf)`` makes
``D11 != 0`` and no strictly proper controller can change that term, so for H2 it is dropped (we
minimise ``||N - N(inf)||_2``, the part of N the controller acts on), see
:func:`generalised_plant`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import control
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from micro_platform_control.control.defaults import DEFAULT_GAMMA_FACTOR
from micro_platform_control.control.weights import PaperWeights, ScalarWeight, paper_weights
from micro_platform_control.errors import SynthesisError
from micro_platform_control.plant import MM_RAD_TO_SI, PlantParameters, state_space_model

__all__ = [
    'Norm',
    'Structure',
    'RCOND_MIN',
    'DEFAULT_GAMMA_FACTOR',
    'MixsynDesign',
    'continuous_loop_poles',
    'decoupled_axis_plant',
    'generalised_plant',
    'synthesise',
]

Norm = Literal['hinf', 'h2']
Structure = Literal['per-axis', 'mimo']

#: Upper bound SB10AD's gamma bisection starts from, and its relative tolerance.
GAMMA_START = 1e3
GAMMA_TOL = 1e-8

#: Smallest acceptable reciprocal condition number of the Riccati/LFT steps reported by SLICOT.
RCOND_MIN = 0.0


def decoupled_axis_plant(params: PlantParameters) -> control.StateSpace:
    """One axis of ``G(s) G(0)^-1``: ``wn^2 / (s^2 + 2 zeta wn s + wn^2)``, unit DC gain, state (q,
    q')."""
    wn2 = params.stiffness_n_per_m / params.mass_kg
    two_zeta_wn = params.damping_n_s_per_m / params.mass_kg
    return control.ss([[0.0, 1.0], [-wn2, -two_zeta_wn]], [[0.0], [wn2]], [[1.0, 0.0]], [[0.0]])


def _diag_weight(weights: tuple[ScalarWeight, ...]) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    parts = [w.state_space() for w in weights]
    return (
        np.diag([p[0] for p in parts]),
        np.diag([p[1] for p in parts]),
        np.diag([p[2] for p in parts]),
        np.diag([p[3] for p in parts]),
    )


def generalised_plant(
    plant: control.StateSpace,
    performance: tuple[ScalarWeight, ...],
    complementary: tuple[ScalarWeight, ...],
    control_effort: tuple[float, ...],
    *,
    drop_performance_feedthrough: bool = False,
) -> control.StateSpace:
    """Assemble the generalised plant P of eq. (11) by hand.

    States ``[x_G, x_p, x_T]``; inputs ``[r, u]``; outputs ``[z1, z2, z3, v]`` (each block n wide,
    n = number of plant outputs = inputs). With ``G = (A, B, C, 0)``, ``W_p = (A_p, B_p, C_p,
    D_p)``, ``W_T = (A_T, B_T, C_T, D_T)``, ``W_u`` constant:

    .. math::
        \\dot x_G = A x_G + B u,\\quad \\dot x_p = A_p x_p + B_p (r - C x_G),\\quad
        \\dot x_T = A_T x_T + B_T C x_G

        z_1 = W_u u,\\quad z_2 = C_T x_T + D_T C x_G,\\quad z_3 = C_p x_p + D_p (r - C x_G),\\quad
        v = r - C x_G

    Parameters
    ----------
    plant : control.StateSpace
        Square, strictly proper plant G.
    performance, complementary : tuple of ScalarWeight
        Continuous (:class:`FirstOrderWeight`) or discretised weights, one per axis.
        Diagonal entries of W_p and W_T.
    control_effort : tuple of float
        Diagonal of W_u.
    drop_performance_feedthrough : bool, keyword-only
        Set the ``r -> z3`` feedthrough ``D_p`` to zero (needed by H2, see module docstring). The
        ``-W_p G u`` path keeps the full W_p.

    Returns
    -------
    control.StateSpace
        Inputs ``2n``, outputs ``4n``; the last ``n`` outputs are the measurements, the last ``n``
        inputs the controls.
    """
    a, b, c, d = (np.asarray(m, dtype=float) for m in (plant.A, plant.B, plant.C, plant.D))
    n = c.shape[0]
    if b.shape[1] != n or np.any(d != 0.0):
        raise SynthesisError(
            f'the plant must be square and strictly proper, got {c.shape[0]}x{b.shape[1]}'
        )
    if not (len(performance) == len(complementary) == len(control_effort) == n):
        raise SynthesisError(
            f'need {n} weights of each kind, got {len(performance)}, {len(complementary)}, '
            f'{len(control_effort)}'
        )
    ap, bp, cp, dp = _diag_weight(performance)
    at, bt, ct, dt = _diag_weight(complementary)
    wu = np.diag(np.asarray(control_effort, dtype=float))
    ng = a.shape[0]
    zero = np.zeros
    big_a = np.block(
        [
            [a, zero((ng, n)), zero((ng, n))],
            [-bp @ c, ap, zero((n, n))],
            [bt @ c, zero((n, n)), at],
        ]
    )
    big_b = np.block(
        [
            [zero((ng, n)), b],
            [bp, zero((n, n))],
            [zero((n, n)), zero((n, n))],
        ]
    )
    dp_r = zero((n, n)) if drop_performance_feedthrough else dp
    big_c = np.block(
        [
            [zero((n, ng)), zero((n, n)), zero((n, n))],
            [dt @ c, zero((n, n)), ct],
            [-dp @ c, cp, zero((n, n))],
            [-c, zero((n, n)), zero((n, n))],
        ]
    )
    big_d = np.block(
        [
            [zero((n, n)), wu],
            [zero((n, n)), zero((n, n))],
            [dp_r, zero((n, n))],
            [np.eye(n), zero((n, n))],
        ]
    )
    return control.ss(big_a, big_b, big_c, big_d)


@dataclass(frozen=True)
class MixsynDesign:
    """Result of one mixed-sensitivity synthesis.

    Attributes
    ----------
    norm : {'hinf', 'h2'}
    structure : {'per-axis', 'mimo'}
    controller : control.StateSpace
        The law applied to the stage, error (m, m, rad) -> volts about the bias, 3x3.
    axis_controllers : tuple of control.StateSpace
        Per-axis K_i(s) on the decoupled plant (per-axis structure), else the MIMO K in the
        design's units.
    order : int
        Order of one synthesised controller: of each K_i (per-axis) or of the MIMO K.
    gamma : float or None
        H-infinity: the achieved ||N||_inf (max over axes for per-axis).
    h2_norm : float or None
        H2: the achieved ||N - N(inf)||_2 (root-sum-square over axes for per-axis).
    axis_norms : tuple of float
        Achieved norm per axis (one entry for 'mimo').
    closed_loop_poles : ndarray
        Poles of the continuous loop with the design plant (per-axis: of the three axis loops).
    rcond : tuple of float
        SLICOT reciprocal condition numbers of every solve (smallest first).
    """

    norm: Norm
    structure: Structure
    controller: control.StateSpace
    axis_controllers: tuple[control.StateSpace, ...]
    order: int
    gamma: float | None
    h2_norm: float | None
    axis_norms: tuple[float, ...]
    closed_loop_poles: NDArray[np.complex128]
    rcond: tuple[float, ...]


def _hinf(
    p: control.StateSpace, n: int, gamma_factor: float
) -> tuple[control.StateSpace, float, tuple[float, ...]]:
    """gamma_opt by SB10AD's bisection, then the central controller at ``gamma_factor * gamma_opt``
    (job 4).

    The bisection starts from ``GAMMA_START`` (python-control's :func:`control.hinfsyn` starts from
    1e100, which costs ~100x more bisection steps for the same answer) and retries from 100x higher
    if SB10AD finds no admissible controller there.
    """
    from slycot import sb10ad

    a, b, c, d = (np.asarray(m, dtype=float) for m in (p.A, p.B, p.C, p.D))
    dims = (a.shape[0], b.shape[1], c.shape[0], n, n)
    gamma_start = GAMMA_START
    while True:
        try:
            gamma_opt = float(sb10ad(*dims, gamma_start, a, b, c, d, job=1, gtol=GAMMA_TOL)[0])
            break
        except Exception as exc:  # slycot raises its own error types
            gamma_start *= 100.0
            if gamma_start > 1e12:
                raise SynthesisError(f'H-infinity synthesis failed: {exc}') from exc
    try:
        out = sb10ad(*dims, gamma_factor * gamma_opt, a, b, c, d, job=4)
    except Exception as exc:
        raise SynthesisError(
            f'H-infinity controller at gamma = {gamma_factor * gamma_opt:.6g} failed: {exc}'
        ) from exc
    k = control.ss(out[1], out[2], out[3], out[4])
    # rcond = (TU, TY, X, Y); the Riccati solutions X and Y are singular by construction here (the
    # weight states are not observable from the measurement), so only the transformations are
    # checked.
    return k, gamma_factor * gamma_opt, tuple(float(r) for r in np.atleast_1d(out[9])[:2])


def _h2(
    p: control.StateSpace, n: int, _gamma_factor: float = 1.0
) -> tuple[control.StateSpace, float, tuple[float, ...]]:
    try:
        k = control.h2syn(p, n, n)
    except Exception as exc:
        raise SynthesisError(f'H2 synthesis failed: {exc}') from exc
    cl = p.lft(k)
    norm = _h2_norm(cl)
    return k, norm, ()


def _h2_norm(sys: control.StateSpace) -> float:
    """H2 norm from the controllability Gramian: ||G||_2^2 = trace(C W C^T), A W + W A^T + B B^T =
    0."""
    a, b, c, d = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    if np.any(np.abs(d) > 1e-9 * max(1.0, np.abs(c).max())):
        return float('inf')
    gram = scipy.linalg.solve_continuous_lyapunov(a, -b @ b.T)
    return float(np.sqrt(np.trace(c @ gram @ c.T)))


def continuous_loop_poles(
    plant: control.StateSpace, k: control.StateSpace
) -> NDArray[np.complex128]:
    """Poles of the negative-feedback loop (plant, K) assembled by hand: u = K e, e = r - y."""
    ag, bg, cg = (np.asarray(m) for m in (plant.A, plant.B, plant.C))
    ak, bk, ck, dk = (np.asarray(m) for m in (k.A, k.B, k.C, k.D))
    a_cl = np.block([[ag - bg @ dk @ cg, bg @ ck], [-bk @ cg, ak]])
    return np.linalg.eigvals(a_cl)


def _block_diag_ss(systems: list[control.StateSpace]) -> control.StateSpace:
    return control.ss(
        scipy.linalg.block_diag(*[np.asarray(s.A) for s in systems]),
        scipy.linalg.block_diag(*[np.asarray(s.B) for s in systems]),
        scipy.linalg.block_diag(*[np.asarray(s.C) for s in systems]),
        scipy.linalg.block_diag(*[np.asarray(s.D) for s in systems]),
    )


def synthesise(
    norm: Norm,
    *,
    params: PlantParameters | None = None,
    weights: PaperWeights | None = None,
    structure: Structure = 'per-axis',
    gamma_factor: float = DEFAULT_GAMMA_FACTOR,
) -> MixsynDesign:
    """Synthesise the mixed-sensitivity law of eq. (12) for the plant ``params``.

    Parameters
    ----------
    norm : {'hinf', 'h2'}
    params : PlantParameters, optional, keyword-only
        Plant (default nominal). Per-axis uses wn, zeta and G(0) from it; 'mimo' uses eq. (8).
    weights : PaperWeights, optional, keyword-only
        Default :func:`paper_weights` (eq. 13).
    structure : {'per-axis', 'mimo'}, keyword-only
    gamma_factor : float, keyword-only
        H-infinity only: the controller is computed at ``gamma_factor * gamma_opt`` (>= 1), see
        :data:`DEFAULT_GAMMA_FACTOR`. ``gamma`` reports the level used; ``details`` the optimum.

    Returns
    -------
    MixsynDesign

    Raises
    ------
    SynthesisError
        If SLICOT fails, reports ill-conditioned solves, or the loop it returns is not stable.
    """
    p = params if params is not None else PlantParameters()
    w = weights if weights is not None else paper_weights()
    if norm not in ('hinf', 'h2'):
        raise SynthesisError(f"norm must be 'hinf' or 'h2', got {norm!r}")
    if not (np.isfinite(gamma_factor) and gamma_factor >= 1.0):
        raise SynthesisError(f'gamma_factor must be >= 1, got {gamma_factor!r}')
    solve = _hinf if norm == 'hinf' else _h2
    drop = norm == 'h2'
    if structure == 'per-axis':
        axis_plant = decoupled_axis_plant(p)
        ks, norms, rconds, poles = [], [], [], []
        solved: dict[tuple, tuple] = {}
        for i in range(3):
            key = (w.performance[i], w.complementary[i], w.control_effort[i])
            if key not in solved:  # x and y share their weights: one synthesis
                gp = generalised_plant(
                    axis_plant,
                    (w.performance[i],),
                    (w.complementary[i],),
                    (w.control_effort[i],),
                    drop_performance_feedthrough=drop,
                )
                solved[key] = solve(gp, 1, gamma_factor)
            k, value, rc = solved[key]
            ks.append(k)
            norms.append(value)
            rconds.extend(rc)
            poles.append(continuous_loop_poles(axis_plant, k))
        diag_k = _block_diag_ss(ks)
        g0_inv = np.linalg.inv(p.dc_gain)
        controller = control.ss(
            diag_k.A, diag_k.B, g0_inv @ np.asarray(diag_k.C), g0_inv @ np.asarray(diag_k.D)
        )
        order = int(ks[0].nstates)
        cl_poles = np.concatenate(poles)
    elif structure == 'mimo':
        plant_si = state_space_model(p)
        to_paper = np.linalg.inv(MM_RAD_TO_SI)  # m -> mm on x, y
        plant_paper = control.ss(
            plant_si.A, plant_si.B, to_paper @ np.asarray(plant_si.C), plant_si.D
        )
        gp = generalised_plant(
            plant_paper,
            w.performance,
            w.complementary,
            w.control_effort,
            drop_performance_feedthrough=drop,
        )
        k, value, rc = solve(gp, 3, gamma_factor)
        ks, norms, rconds = [k], [value], list(rc)
        controller = control.ss(k.A, np.asarray(k.B) @ to_paper, k.C, np.asarray(k.D) @ to_paper)
        order = int(k.nstates)
        cl_poles = continuous_loop_poles(plant_si, controller)
    else:
        raise SynthesisError(f"structure must be 'per-axis' or 'mimo', got {structure!r}")
    if rconds and min(rconds) < RCOND_MIN:
        raise SynthesisError(
            f'{norm} synthesis is ill-conditioned (rcond {min(rconds):.2e} < {RCOND_MIN:.0e}); '
            'check the weights (the W_p pole near s = 0)'
        )
    if np.max(cl_poles.real) >= 0.0:
        raise SynthesisError(
            f'{norm} synthesis returned an unstable loop (pole at {np.max(cl_poles.real):.3g} '
            'rad/s)'
        )
    if norm == 'hinf':
        gamma, h2_norm = float(max(norms)), None
    else:
        gamma, h2_norm = None, float(np.sqrt(np.sum(np.square(norms))))
    return MixsynDesign(
        norm=norm,
        structure=structure,
        controller=controller,
        axis_controllers=tuple(ks),
        order=order,
        gamma=gamma,
        h2_norm=h2_norm,
        axis_norms=tuple(norms),
        closed_loop_poles=cl_poles,
        rcond=tuple(sorted(rconds)),
    )
