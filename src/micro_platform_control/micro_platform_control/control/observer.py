"""Observer-based law for a known computation delay: state feedback on a delay-augmented model,
with an input-disturbance observer for integral action (the 1 kHz ``robust`` law).

Per decoupled axis the plant is ``g(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2)`` (eq. 9 through the
static decoupler ``G(0)^-1``, the same axis model as :mod:`.pid`). Its exact ZOH model at the loop
period ``T`` is ``x[k+1] = A x[k] + B v``, ``y = C x``. The law's output ``v[k]`` reaches the plant
one sample later (the computation delay), so the plant input during ``[k, k+1)`` is ``q[k] =
v[k-1]``, and a constant input disturbance ``d`` stands for everything the model gets wrong at low
frequency (a DC gain off by a factor of 2 on the 18-plant grid)::

    x[k+1] = A x[k] + B (q[k] + d[k]),   q[k+1] = v[k],   d[k+1] = d[k],   y[k] = C x[k]

**Control.** State feedback on ``[x, q]`` by pole placement (Ackermann's formula), about the steady
state that the model with the estimated disturbance needs for ``y = r``: ``x_s = (r, 0)`` and ``q_s
= r - m_d`` (unit DC gain)::

    v[k] = q_s - K_x (m_x[k] - x_s) - K_q (q[k] - q_s)
         = (1 + K_x1 + K_q) r[k] - K_x m_x[k] - K_q q[k] - (1 + K_q) m_d[k]

That is the law's integral action, and it is offset-free for any plant gain: at rest the observer's
innovation is zero, so ``m_x1 = y`` and ``m_d = y - q``, and the law then holds only at ``y = r``.
(Cancelling ``m_d`` with gain 1 instead, the textbook disturbance feedforward, leaves an offset
when the plant's gain is off, because ``K_q`` acts on the known ``q`` and not on the disturbance.)

**Observer** (current form, on ``z = [x, d]``; ``q`` is the law's own past output and needs no
estimate)::

    m[k]   = p[k] + L (y[k] - H p[k])            (measurement update with y[k] = r[k] - e[k])
    p[k+1] = F m[k] + G q[k]                     F = [[A, B], [0, 1]], G = [B; 0], H = [C, 0]

with ``F L`` by pole placement on the dual system (the estimation error obeys ``F (I - L H)``). By
the separation principle the nominal closed loop has exactly the controller poles and the observer
poles (plus the delay line's pole at z = 0), which the tests check. The law's state is ``[p (3), q
(1)]`` per axis; in the project's two-degree-of-freedom form (:class:`.runtime.DiscreteLaw`, ``e =
r - y``):

    a = [[F (I - L H), G], [-K' (I - L H), -K_q]]      K' = [K_x, 1 + K_q],  N = 1 + K_x1 + K_q
    b = [[-F L], [K' L]],   b_ref = [[F L], [N - K' L]]
    c = [-K' (I - L H), -K_q],   d = K' L,   d_ref = N - K' L

With a reference model the state is ``[p (3), q, xr (2), qr]`` and ``K_r = [K_rx, K_rq]``::

    a = [[F (I - L H), G, 0, 0], [c], [0, 0, A, B], [0, 0, -K_rx, -K_rq]]
    c = [-K' (I - L H), -K_q, K_x - K_rx, K_q - K_rq],   d = K' L,   d_ref = N_r - K' L
    b = [[-F L], [d], [0], [0]],   b_ref = [[F L], [d_ref], [0], [N_r]]

**Reference model** (optional, :class:`ReferencePoles`: the second degree of freedom). Without
it the reference response has the controller's poles, so a fast response to the reference and a
loop that is gentle with a plant unlike the model are one choice. With it, the reference drives a
copy of the nominal delay-augmented axis under its own state feedback ``K_r`` (placing the
reference poles), a trajectory that the nominal plant can follow exactly::

    xr[k+1] = A xr[k] + B qr[k],   qr[k+1] = vr[k],   vr[k] = N_r r[k] - K_r [xr[k]; qr[k]]
    N_r = 1 + K_r1 + K_r3                               (steady state xr = (r, 0), qr = vr = r)

and the feedback acts on the deviation from it (``(xr, qr - m_d)`` in place of ``(x_s, q_s)``)::

    v[k] = vr[k] - m_d[k] - K_x (m_x[k] - xr[k]) - K_q (q[k] - qr[k] + m_d[k])

On the model the tracking error ``xi = [m_x - xr; q - qr + m_d]`` obeys ``xi[k+1] = (A_3 - B_3
K) xi[k]``: on the nominal plant the output is the reference model's ``C xr`` exactly, and the
feedback poles only act on what the model gets wrong. At rest ``xr = (r, 0)``, ``qr = vr = r``, and
the same argument as above gives ``y = r``. With ``K_r = K`` the reference-model states drop out of
the output and the law is the one above.

The three axes are identical; volts are ``u = G(0)^-1 v``. Anti-windup is exact for this structure:
the ``q`` state is set to the decoupled input actually applied, ``G(0) u_sat`` (the runtime's
back-calculation gain has rows ``G(0)`` at the ``q`` states and zeros elsewhere). The poles are the
design parameters; the ones of the registered law come from a worst-case search on the 18-plant
grid (``bench/tune_robust.py --structure observer-reference``). The reference-model states evolve
from the reference alone: the feedback ``(a, b, c, d)`` restricted to ``[p, q]`` is the one-DOF
law's, so margins and stability on the corners do not depend on the reference poles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from micro_platform_control.control.runtime import DiscreteLaw
from micro_platform_control.errors import SynthesisError
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import zoh_discretise

__all__ = [
    'AxisDesign',
    'ObserverPoles',
    'ReferencePoles',
    'ROBUST_1KHZ_POLES',
    'ROBUST_1KHZ_RATE_HZ',
    'ackermann_gain',
    'axis_design',
    'axis_observer_law',
    'observer_law',
]


def _pair_and_real(rad_s: float, damping: float, real_rad_s: float) -> NDArray[np.complex128]:
    """The s-plane poles of a pair ``s^2 + 2 damping rad_s s + rad_s^2`` (two real poles for
    damping >= 1) and a real pole ``-real_rad_s``."""
    if damping < 1.0:
        pair = -damping * rad_s + 1j * rad_s * np.sqrt(1.0 - damping**2)
        first, second = pair, np.conj(pair)
    else:
        root = np.sqrt(damping**2 - 1.0)
        first, second = -rad_s * (damping - root), -rad_s * (damping + root)
    return np.array([first, second, -real_rad_s], dtype=np.complex128)


@dataclass(frozen=True)
class ReferencePoles:
    """Continuous-time poles (rad/s) of the reference model (module docstring), mapped by ``z =
    exp(s T)``.

    Attributes
    ----------
    rad_s : float
        Natural frequency of its pair, > 0.
    damping : float
        Damping ratio of the pair, > 0 (from 1 on, two real poles).
    real_rad_s : float
        Its real pole, > 0.
    """

    rad_s: float
    damping: float
    real_rad_s: float

    def __post_init__(self) -> None:
        """Reject non-finite or non-positive values."""
        values = (self.rad_s, self.damping, self.real_rad_s)
        if not all(np.isfinite(v) and v > 0 for v in values):
            raise SynthesisError(
                f'reference-model poles and damping must be finite and > 0, got {values}'
            )

    def discrete(self, dt_s: float) -> NDArray[np.complex128]:
        """The three poles in the z-plane for sample time ``dt_s``."""
        return np.exp(_pair_and_real(self.rad_s, self.damping, self.real_rad_s) * dt_s)


@dataclass(frozen=True)
class ObserverPoles:
    """Continuous-time pole locations (rad/s) of the observer-based law, mapped by ``z = exp(s
    T)``.

    Attributes
    ----------
    control_rad_s : float
        Natural frequency of the controller's complex pair.
    control_damping : float
        Damping ratio of that pair, in (0, 1).
    control_real_rad_s : float
        The controller's real pole (the reference response's slow mode), > 0.
    observer_rad_s : tuple of 3 float
        The observer's three real poles, > 0.
    reference : ReferencePoles or None
        Poles of the reference model; None: none (the reference response has the controller's
        poles).
    """

    control_rad_s: float
    control_damping: float
    control_real_rad_s: float
    observer_rad_s: tuple[float, float, float]
    reference: ReferencePoles | None = None

    def __post_init__(self) -> None:
        """Reject non-finite or non-positive frequencies and a damping outside (0, 1)."""
        values = (self.control_rad_s, self.control_real_rad_s, *self.observer_rad_s)
        if not all(np.isfinite(v) and v > 0 for v in values):
            raise SynthesisError(
                f'observer-law pole frequencies must be finite and > 0, got {values}'
            )
        if not (0.0 < self.control_damping < 1.0):
            raise SynthesisError(
                f'control_damping must be in (0, 1), got {self.control_damping!r}'
            )

    def discrete(self, dt_s: float) -> tuple[NDArray[np.complex128], NDArray[np.complex128]]:
        """(controller poles, observer poles) in the z-plane for sample time ``dt_s``."""
        control_s = _pair_and_real(
            self.control_rad_s, self.control_damping, self.control_real_rad_s
        )
        observer_s = -np.asarray(self.observer_rad_s, dtype=np.complex128)
        return np.exp(control_s * dt_s), np.exp(observer_s * dt_s)


#: Loop rate of the observer-based ``robust`` law (its poles are tuned for it).
ROBUST_1KHZ_RATE_HZ = 1000.0

#: Poles of the 1 kHz ``robust`` law: the best point of ``bench/tune_robust.py --structure
#: observer-reference --objective interpolated --min-disk-margin 0.8`` from the one-DOF law of
#: ``--structure observer`` (worst Index over the 18-plant grid with one sample of delay 0.900,
#: every one of the 128 per-leg corners stable with a spectral radius below 0.995 for one and two
#: samples of delay, disk margin 0.822 with one sample; docs/beyond_the_paper.md).
ROBUST_1KHZ_POLES = ObserverPoles(
    control_rad_s=3617.2,
    control_damping=0.177,
    control_real_rad_s=169.7,
    observer_rad_s=(656.7, 1992.1, 427.0),
    reference=ReferencePoles(rad_s=2479.9, damping=0.238, real_rad_s=158.0),
)


def ackermann_gain(
    a: NDArray[np.float64], b: NDArray[np.float64], poles: NDArray[np.complex128]
) -> NDArray[np.float64]:
    """Single-input pole placement ``K = [0 ... 0 1] W_c^-1 phi(A)`` (Ackermann), so that ``eig(A -
    B K) = poles``.

    Raises
    ------
    SynthesisError
        If ``(a, b)`` is not controllable.
    """
    n = a.shape[0]
    ctrb = np.hstack([np.linalg.matrix_power(a, i) @ b for i in range(n)])
    if np.linalg.matrix_rank(ctrb) < n:
        raise SynthesisError('pole placement needs a controllable pair (a, b)')
    phi = np.real(np.poly(poles))
    phi_a = sum(coef * np.linalg.matrix_power(a, n - i) for i, coef in enumerate(phi))
    last = np.zeros((1, n))
    last[0, -1] = 1.0
    return np.asarray(last @ np.linalg.solve(ctrb, phi_a), dtype=np.float64)


@dataclass(frozen=True)
class AxisDesign:
    """The pieces of one axis' law in their natural form (module docstring): observer model ``f, g,
    h``, observer gain ``gain_l`` (current form), state feedback ``k_prime = [K_x, 1 + K_q]`` (on
    ``[x, d]``) and ``k_q``; the reference model's state feedback ``k_ref = [K_rx, K_rq]`` and
    reference gain ``n_ref = 1 + K_r1 + K_r3`` (without a reference model ``K_r = K``, so ``n_ref =
    1 + K_x1 + K_q``)."""

    f: NDArray[np.float64]
    g: NDArray[np.float64]
    h: NDArray[np.float64]
    gain_l: NDArray[np.float64]
    k_prime: NDArray[np.float64]
    k_q: float
    k_ref: NDArray[np.float64]
    n_ref: float


def axis_design(params: PlantParameters, poles: ObserverPoles, *, dt_s: float) -> AxisDesign:
    """Pole placement of the controller and the observer of one decoupled axis (module
    docstring)."""
    wn, zeta = params.natural_frequency_rad_s, params.damping_ratio
    a_c = np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]])
    b_c = np.array([[0.0], [wn**2]])
    a_d, b_d = zoh_discretise(a_c, b_c, dt_s)
    control_z, observer_z = poles.discrete(dt_s)
    # state feedback on [x, q]: q[k+1] = v[k]
    a3 = np.block([[a_d, b_d], [np.zeros((1, 3))]])
    b3 = np.array([[0.0], [0.0], [1.0]])
    k = ackermann_gain(a3, b3, control_z)
    # observer on [x, d] with q as known input
    f = np.block([[a_d, b_d], [np.zeros((1, 2)), np.ones((1, 1))]])
    g = np.vstack([b_d, [[0.0]]])
    h = np.array([[1.0, 0.0, 0.0]])
    # the current-form error dynamics are F (I - L H) = F - (F L) H: place F L by duality, then L =
    # F^-1 (F L)
    gain_l = np.linalg.solve(f, ackermann_gain(f.T, h.T, observer_z).T)
    k_x1, k_x2, k_q = (float(v) for v in k[0])
    reference = poles.reference
    k_ref = k if reference is None else ackermann_gain(a3, b3, reference.discrete(dt_s))
    return AxisDesign(
        f=f,
        g=g,
        h=h,
        gain_l=gain_l,
        k_prime=np.array([[k_x1, k_x2, 1.0 + k_q]]),
        k_q=k_q,
        k_ref=k_ref,
        n_ref=1.0 + float(k_ref[0, 0]) + float(k_ref[0, 2]),
    )


def axis_observer_law(
    params: PlantParameters, poles: ObserverPoles, *, dt_s: float
) -> dict[str, NDArray[np.float64]]:
    """The scalar law of one decoupled axis in state-space form (module docstring): ``a, b, b_ref,
    c, d, d_ref, ref_init``; states ``[p, q, xr, qr]`` (7) with a reference model, ``[p, q]`` (4)
    without one (where ``K_r = K`` makes ``xr, qr`` unobservable: they are dropped)."""
    ax = axis_design(params, poles, dt_s=dt_s)
    f, g, h, gain_l, k_prime, k_q = ax.f, ax.g, ax.h, ax.gain_l, ax.k_prime, ax.k_q
    k_x, k_rx, k_rq = k_prime[:, :2], ax.k_ref[:, :2], float(ax.k_ref[0, 2])
    i_lh = np.eye(3) - gain_l @ h
    kl = float((k_prime @ gain_l).item())
    d_ref = ax.n_ref - kl
    c = np.hstack([-k_prime @ i_lh, [[-k_q]], k_x - k_rx, [[k_q - k_rq]]])
    a = np.zeros((7, 7))
    a[:3, :3], a[:3, 3:4] = f @ i_lh, g
    a[3] = c[0]
    a[4:6, 4:6], a[4:6, 6:7] = f[:2, :2], g[:2]
    a[6, 4:6], a[6, 6] = -k_rx[0], -k_rq
    law = {
        'a': a,
        'b': np.vstack([-f @ gain_l, [[kl]], np.zeros((3, 1))]),
        'b_ref': np.vstack([f @ gain_l, [[d_ref]], [[0.0], [0.0], [ax.n_ref]]]),
        'c': c,
        'd': np.array([[kl]]),
        'd_ref': np.array([[d_ref]]),
        # steady reference r on the model: x = (r, 0), d = 0, q = v = r (unit DC gain); xr = (r,
        # 0), qr = r
        'ref_init': np.array([[1.0], [0.0], [0.0], [1.0], [1.0], [0.0], [1.0]]),
    }
    if poles.reference is not None:
        return law
    n = 4
    return {
        'a': law['a'][:n, :n],
        'b': law['b'][:n],
        'b_ref': law['b_ref'][:n],
        'c': law['c'][:, :n],
        'd': law['d'],
        'd_ref': law['d_ref'],
        'ref_init': law['ref_init'][:n],
    }


def observer_law(
    params: PlantParameters,
    poles: ObserverPoles = ROBUST_1KHZ_POLES,
    *,
    dt_s: float,
    name: str = 'robust',
) -> DiscreteLaw:
    """The 3x3 observer-based law (three identical axes, volts through ``G(0)^-1``; module
    docstring)."""
    axis = axis_observer_law(params, poles, dt_s=dt_s)
    g0 = np.asarray(params.dc_gain, dtype=np.float64)
    g0_inv = np.asarray(np.linalg.inv(g0), dtype=np.float64)

    def diag3(m: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(scipy.linalg.block_diag(m, m, m), dtype=np.float64)

    n_axis = axis['a'].shape[0]
    antiwindup = np.zeros((3 * n_axis, 3))
    for i in range(3):
        antiwindup[n_axis * i + 3] = g0[i]  # q (state 3) of axis i holds (G(0) u_sat)_i
    ref = poles.reference
    info = {
        'variant': 'observer-based, delay-augmented, 1 sample'
        + (', reference model' if ref is not None else ''),
        'order': 3 * n_axis,
        'poles_rad_s': {
            'control': [poles.control_rad_s, poles.control_damping, poles.control_real_rad_s],
            'observer': list(poles.observer_rad_s),
            'reference': None if ref is None else [ref.rad_s, ref.damping, ref.real_rad_s],
        },
    }
    return DiscreteLaw(
        name=name,
        a=diag3(axis['a']),
        b=diag3(axis['b']),
        c=g0_inv @ diag3(axis['c']),
        d=g0_inv * float(axis['d'].item()),
        dt_s=float(dt_s),
        antiwindup_gain=antiwindup,
        b_ref=diag3(axis['b_ref']),
        d_ref=g0_inv * float(axis['d_ref'].item()),
        ref_init=diag3(axis['ref_init']),
        info=info,
    )
