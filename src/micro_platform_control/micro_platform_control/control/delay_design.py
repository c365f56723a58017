"""Laws designed for the computation delay they will see (real time: at least one sample).

In real time the voltage computed from the sample taken at ``k`` reaches the amplifiers at ``k +
1`` (the inner loop reads the scales, computes, and writes the DAC, which the device applies at its
next sample). The paper's laws are designed without that delay; one sample moves the per-axis
H-infinity law at 1 kHz from an Index of 1.69 to 3.27 (docs/controllers.md). The laws here are
designed *with* it.

**H-infinity and H2, designed in discrete time** (:func:`discrete_mixsyn`). The generalised plant
of eq. (11) is assembled from

* the decoupled axis plant ``wn^2/(s^2 + 2 zeta wn s + wn^2)`` under exact ZOH at the loop period
  ``T``, with ``d`` samples of delay on its input as a shift register (``z^-d``, exact, no Pade
  approximation)::

      x_G[k+1] = A_d x_G[k] + B_d q_d[k],   q_1[k+1] = u[k],   q_(j+1)[k+1] = q_j[k],   y = C x_G

* the weights of eq. (13), each mapped to discrete time by the bilinear (Tustin) rule
  ``s = (2/T)(z - 1)/(z + 1)``, which keeps their shape on the frequency axis up to the warping
  ``omega_d = (2/T) atan(omega T/2)`` (0.4 % at the W_p corner of 157 rad/s at 1 kHz).

The same block formulas as :func:`mixsyn.generalised_plant` interconnect discrete systems, so that
function assembles it. SLICOT SB10DD computes the discrete central H-infinity controller at a given
gamma. On this problem it is numerically fragile (the W_p pole maps to z = 1 - 1e-5 at 1 kHz, 1 -
1e-6 at 10 kHz; at 10 kHz it fails at some levels above others where it succeeds), so no bisection:
a level counts as admissible only if SB10DD returns a controller whose loop with the generalised
plant is stable *and* has an H-infinity norm (frequency sweep) of at most that level, and gamma_opt
is the smallest such level on a 1 % grid from 1 to 1e3. The law uses the first verified level from
``gamma_factor`` x gamma_opt up (1 % steps), as the continuous design uses 1.05 x gamma_opt.

H2: the central H-infinity controller tends to the H2-optimal controller as gamma grows (the
H-infinity Riccati equations tend to the H2 ones; Doyle, Glover, Khargonekar & Francis 1989, and
the same holds for the discrete formulas). ``h2_d1`` is the central controller at
:data:`H2_GAMMA_FACTOR` x gamma_opt of the H2 problem (W_p feedthrough dropped, ``D11 = 0``, as in
:mod:`mixsyn`); the tests check that scaling it by 0.9 or 1.1 raises the discrete H2 norm of the
loop.

Both laws are ``u = G(0)^-1 diag(K_x, K_y, K_alpha) e`` like the paper's per-axis laws, with
``2 + d + 1 + 1`` states per axis (5 for one sample of delay).

**PID** (:func:`delay_pid_theta_s`): SIMC with its dead time set to the delay the loop sees,
``theta = (d + 1/2) T + tau_F`` (the computation delay, half a sample for the ZOH, and the
derivative filter's lag ``tau_F = tau_D/N``, which SIMC's half rule counts as dead time), ``tau_c =
1.5 theta`` (:data:`PID_TAU_C_PER_THETA`) and ``tau_I = min(tau1, 4 (tau_c + theta))`` (SIMC's own
rule; the paper's ``tau_I = tau1`` is its zero-delay special case, and here the clip does not
bind). Skogestad's "tight" ``tau_c = theta`` overshoots 15 % at 1 kHz with one sample of delay; 1.5
theta gives 1.8 % (docs/controllers.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
from numpy.typing import NDArray

from micro_platform_control.control.mixsyn import (
    _block_diag_ss,
    decoupled_axis_plant,
    generalised_plant,
)
from micro_platform_control.control.weights import FirstOrderWeight, PaperWeights, paper_weights
from micro_platform_control.errors import SynthesisError
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import zoh_discretise

__all__ = [
    'H2_GAMMA_FACTOR',
    'TustinWeight',
    'delayed_axis_plant',
    'DiscreteMixsynDesign',
    'discrete_mixsyn',
    'discrete_h2_norm',
    'discrete_hinf_norm',
    'delay_pid_theta_s',
    'PID_TAU_C_PER_THETA',
]

#: gamma of the H2 limit of the central H-infinity controller, relative to that problem's optimum.
H2_GAMMA_FACTOR = 1e4

#: SIMC closed-loop time constant of the delay-designed PID, relative to its dead time.
PID_TAU_C_PER_THETA = 1.5

#: Relative step of the gamma grid of the discrete design.
_GAMMA_STEP = 0.01


@dataclass(frozen=True)
class TustinWeight:
    """A :class:`FirstOrderWeight` mapped to discrete time by the bilinear rule (module
    docstring)."""

    weight: FirstOrderWeight
    dt_s: float

    def state_space(self) -> tuple[float, float, float, float]:
        """Scalar discrete realisation (a, b, c, d): ``x[k+1] = a x + b e``, ``w = c x + d e``."""
        a, b, c, d = self.weight.state_space()
        sysd = control.c2d(control.ss(a, b, c, d), self.dt_s, method='tustin')
        ad, bd, cd, dd = (float(np.asarray(m).item()) for m in (sysd.A, sysd.B, sysd.C, sysd.D))
        return ad, bd, cd, dd


def delayed_axis_plant(
    params: PlantParameters, *, dt_s: float, delay_samples: int
) -> control.StateSpace:
    """Decoupled axis plant under ZOH with ``delay_samples`` on its input (module docstring),
    discrete.

    States ``[q, q', q_1 .. q_d]``; input ``u`` (decoupled units); output ``q``.
    """
    if delay_samples < 0:
        raise SynthesisError(f'delay_samples must be >= 0, got {delay_samples}')
    axis = decoupled_axis_plant(params)
    ad, bd = zoh_discretise(np.asarray(axis.A), np.asarray(axis.B), dt_s)
    n = 2 + delay_samples
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    c = np.zeros((1, n))
    a[:2, :2] = ad
    c[0, :2] = np.asarray(axis.C)[0]
    if delay_samples == 0:
        b[:2] = bd
    else:
        a[:2, n - 1 : n] = bd  # the oldest register entry drives the plant
        b[2, 0] = 1.0  # q_1[k+1] = u[k]
        for j in range(delay_samples - 1):
            a[3 + j, 2 + j] = 1.0  # q_(j+1)[k+1] = q_j[k]
    return control.ss(a, b, c, np.zeros((1, 1)), dt_s)


@dataclass(frozen=True)
class DiscreteMixsynDesign:
    """A discrete mixed-sensitivity law designed with the computation delay.

    Attributes
    ----------
    norm : {'hinf', 'h2'}
    controller : control.StateSpace
        Discrete (``dt = dt_s``), error (SI) -> volts about the bias, 3x3, ``G(0)^-1 diag(K_i)``.
    order : int
        States of one axis controller.
    gamma : float
        Level the central controller was computed at (max over axes).
    gamma_opt : tuple of float
        Discrete optimum per axis.
    h2_norm : float or None
        H2 law: root-sum-square over axes of the discrete H2 norm of the weighted loop (D11 = 0).
    closed_loop_poles_z : ndarray
        Poles of the three axis loops (discrete, z plane), delay included.
    delay_samples : int
    dt_s : float
    """

    norm: str
    controller: control.StateSpace
    order: int
    gamma: float
    gamma_opt: tuple[float, ...]
    h2_norm: float | None
    closed_loop_poles_z: NDArray[np.complex128]
    delay_samples: int
    dt_s: float


def _central(gp: control.StateSpace, gamma: float) -> control.StateSpace | None:
    """SB10DD's central controller at ``gamma``, or None unless it is admissible *and verified*:
    the closed loop of the generalised plant is stable and its H-infinity norm (frequency sweep) is
    at most ``gamma``."""
    from slycot import sb10dd

    a, b, c, d = (np.asarray(m, dtype=float) for m in (gp.A, gp.B, gp.C, gp.D))
    try:
        out = sb10dd(a.shape[0], b.shape[1], c.shape[0], 1, 1, gamma, a, b, c, d)
    except (
        Exception
    ):  # slycot raises its own error types for "not admissible" and numerical failure
        return None
    k = control.ss(out[1], out[2], out[3], out[4], gp.dt)
    if not np.all(np.isfinite(np.asarray(k.A))) or _lft_radius(gp, k) >= 1.0:
        return None
    if discrete_hinf_norm(gp.lft(k)) > gamma * (1.0 + 1e-3):
        return None
    return k


def discrete_hinf_norm(sys: control.StateSpace, *, n_points: int = 1500) -> float:
    """Peak gain of a stable discrete system over a frequency grid to Nyquist (largest singular
    value)."""
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    theta = np.concatenate([[0.0], np.logspace(-7, np.log10(np.pi), n_points)])
    eye = np.eye(a.shape[0])
    peak = 0.0
    for z in np.exp(1j * theta):
        g = c @ np.linalg.solve(z * eye - a, b) + d
        peak = max(peak, float(np.linalg.svd(g, compute_uv=False)[0]))
    return peak


def _lft_state_matrix(gp: control.StateSpace, k: control.StateSpace) -> NDArray[np.float64]:
    """State matrix of the generalised plant closed by ``u = K v`` (last input/output pair), D22 =
    0."""
    a, b, c = (np.asarray(m, dtype=float) for m in (gp.A, gp.B, gp.C))
    ak, bk, ck, dk = (np.asarray(m, dtype=float) for m in (k.A, k.B, k.C, k.D))
    b2, c2 = b[:, -1:], c[-1:, :]
    return np.block([[a + b2 @ dk @ c2, b2 @ ck], [bk @ c2, ak]])


def _lft_radius(gp: control.StateSpace, k: control.StateSpace) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(_lft_state_matrix(gp, k)))))


def discrete_h2_norm(sys: control.StateSpace) -> float:
    """H2 norm of a stable discrete system: ``sqrt(trace(C W C^T + D D^T))``, ``W = A W A^T + B
    B^T``."""
    import scipy.linalg

    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    gram = scipy.linalg.solve_discrete_lyapunov(a, b @ b.T)
    return float(np.sqrt(np.trace(c @ gram @ c.T + d @ d.T)))


def _gamma_opt(gp: control.StateSpace) -> tuple[float, control.StateSpace]:
    """Smallest verified admissible level on a 1 % grid from 1 to 1e3, and its controller (module
    docstring)."""
    for level in np.geomspace(1.0, 1e3, int(np.ceil(np.log(1e3) / np.log(1.0 + _GAMMA_STEP))) + 1):
        k = _central(gp, float(level))
        if k is not None:
            return float(level), k
    raise SynthesisError(
        'discrete H-infinity synthesis found no admissible controller for gamma in 1 .. 1e3'
    )


def _controller_at(gp: control.StateSpace, gamma: float) -> tuple[float, control.StateSpace]:
    """The verified central controller at ``gamma``, or at the next 1 % step up where SB10DD
    succeeds."""
    level = gamma
    for _ in range(200):
        k = _central(gp, level)
        if k is not None:
            return level, k
        level *= 1.0 + _GAMMA_STEP
    raise SynthesisError(
        f'no verified discrete H-infinity controller between gamma = {gamma:.6g} and {level:.6g}'
    )


def _axis_generalised_plant(
    params: PlantParameters,
    weights: PaperWeights,
    axis: int,
    *,
    dt_s: float,
    delay_samples: int,
    drop_feedthrough: bool,
) -> control.StateSpace:
    plant = delayed_axis_plant(params, dt_s=dt_s, delay_samples=delay_samples)
    gp = generalised_plant(
        plant,
        (TustinWeight(weights.performance[axis], dt_s),),
        (TustinWeight(weights.complementary[axis], dt_s),),
        (weights.control_effort[axis],),
        drop_performance_feedthrough=drop_feedthrough,
    )
    return control.ss(gp.A, gp.B, gp.C, gp.D, dt_s)


def discrete_mixsyn(
    norm: str,
    *,
    params: PlantParameters | None = None,
    dt_s: float,
    delay_samples: int,
    weights: PaperWeights | None = None,
    gamma_factor: float = 1.05,
) -> DiscreteMixsynDesign:
    """Per-axis discrete mixed-sensitivity law for ``delay_samples`` of computation delay (module
    docstring).

    Parameters
    ----------
    norm : {'hinf', 'h2'}
    params : PlantParameters, optional, keyword-only
        Design plant (default nominal).
    dt_s : float, keyword-only
        Loop period (s).
    delay_samples : int, keyword-only
        Whole samples between the law's output and the plant input.
    weights : PaperWeights, optional, keyword-only
        Default eq. (13).
    gamma_factor : float, keyword-only
        H-infinity: level relative to the discrete optimum (>= 1).

    Raises
    ------
    SynthesisError
        On a bad argument, or if no admissible stabilising controller is found.
    """
    if norm not in ('hinf', 'h2'):
        raise SynthesisError(f"norm must be 'hinf' or 'h2', got {norm!r}")
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise SynthesisError(f'dt_s must be finite and > 0, got {dt_s!r}')
    if not (np.isfinite(gamma_factor) and gamma_factor >= 1.0):
        raise SynthesisError(f'gamma_factor must be >= 1, got {gamma_factor!r}')
    p = params if params is not None else PlantParameters()
    w = weights if weights is not None else paper_weights()
    factor = gamma_factor if norm == 'hinf' else H2_GAMMA_FACTOR
    solved: dict[tuple, tuple] = {}
    ks, gammas, opts, norms, poles = [], [], [], [], []
    for i in range(3):
        key = (w.performance[i], w.complementary[i], w.control_effort[i])
        if key not in solved:  # x and y share their weights
            gp = _axis_generalised_plant(
                p, w, i, dt_s=dt_s, delay_samples=delay_samples, drop_feedthrough=norm == 'h2'
            )
            g_opt, _ = _gamma_opt(gp)
            gamma, k = _controller_at(gp, factor * g_opt)
            cl = np.linalg.eigvals(_lft_state_matrix(gp, k))
            h2 = discrete_h2_norm(gp.lft(k)) if norm == 'h2' else None
            solved[key] = (k, gamma, g_opt, h2, cl)
        k, gamma, g_opt, h2, cl = solved[key]
        ks.append(k)
        gammas.append(gamma)
        opts.append(g_opt)
        norms.append(h2)
        poles.append(cl)
    diag = _block_diag_ss(ks)
    g0_inv = np.linalg.inv(p.dc_gain)
    controller = control.ss(
        diag.A, diag.B, g0_inv @ np.asarray(diag.C), g0_inv @ np.asarray(diag.D), dt_s
    )
    h2_norm = float(np.sqrt(np.sum(np.square(norms)))) if norm == 'h2' else None
    return DiscreteMixsynDesign(
        norm=norm,
        controller=controller,
        order=int(ks[0].nstates),
        gamma=float(max(gammas)),
        gamma_opt=tuple(float(g) for g in opts),
        h2_norm=h2_norm,
        closed_loop_poles_z=np.concatenate(poles),
        delay_samples=int(delay_samples),
        dt_s=float(dt_s),
    )


def delay_pid_theta_s(*, dt_s: float, delay_samples: int, filter_time_s: float) -> float:
    """SIMC dead time of the sampled loop: ``(d + 1/2) T + tau_F`` (module docstring)."""
    return (delay_samples + 0.5) * dt_s + filter_time_s
