"""The 1 kHz ``robust`` law: a fixed-order feedback designed for the computation delay, acting on
the model error, and a feedforward designed for the worst case over the uncertainty box.

Per decoupled axis (the plant through the static decoupler ``G(0)^-1``, normalised to unit DC
gain on the nominal plant) the plant seen by the law is the exact ZOH model of ``g(s) = b / (s^2 +
2 zeta wn s + wn^2)`` with the one sample of computation delay::

    y = z^-1 P(z) u,   P(z) = (n_1 z + n_0) / (z^2 + d_1 z + d_0)

(``b = wn^2`` on the nominal plant; on a grid plant ``b = ratio wn^2`` with ``ratio`` its DC gain
over the nominal one.) The law is the two-degree-of-freedom structure of :mod:`.two_dof`::

    u[k] = u_ff[k] + C(z) (y_m - y)[k],   y_m = z^-1 P_0(z) u_ff

**Feedback** ``C(z) = N_c(z) / ((z - 1) D_c(z))`` (:class:`AxisFeedback`): a fixed-order discrete
transfer function with integral action, whose coefficients come from a worst-case search
(``bench/tune_robust.py --structure worst-case``). The loop is ``C`` alone (the reference path is
outside it), so the margins and the stability on the 128 per-leg corners are those of ``C``.

**Feedforward** (:func:`grid_feedforward`). On a plant ``P`` the response is linear in the
feedforward sequence::

    y = T_P u_ff,   T_P = z^-1 P (1 + C z^-1 P_0) / (1 + C z^-1 P)

(on the nominal plant ``T_P0 = z^-1 P_0``: ``y = y_m``). The unit-step sequence ``u_ff[j]``, free
for ``j < M`` and 1 from ``M`` on, solves one linear program over the design plants
(:func:`design_plants`: a 7 x 7 grid of the box of the 18-plant grid, with the numerator and with
the DC gain kept, which contains the 18 plants of :func:`.uncertainty.perturbation_grid`), sampled
responses ``y_p[k]``, ``k < N``::

    minimise s   subject to, for every design plant p:
        y_p[k] - 1 <= o + s                   (every k: overshoot at most o)
        |y_p[k] - 1| <= band + s              (k >= K: inside the band from sample K on)
        |u_ff[j]| <= u_max                    (bounded, in units of the steady input)
        x_0[M + 1] = x_ss                     (the nominal model at rest at the target when the
                                               free samples end, so y_m = 1 from M + 1 on)

``s <= 0`` means every design plant settles by sample K with an overshoot of at most ``o``: an
Index of at most ``(o / 1 % / 10 + K T / 0.02 s) / 2`` on each (all three axes respond alike).
The plants between the 18 matter: a feedforward fitted to those 18 alone reached the same worst
Index on them but 1.06 on 300 plants drawn from the box, against 0.73 with the finer grid. The
three axes use the same scalar sequences along ``G(0)^-1 e_a``
(:class:`.feedforward.StepFeedforward`), so a step of any size and sign, and simultaneous steps,
are sums of unit steps.

**What it costs.** The sequence uses its bound (20 times the steady input, 0.9 V per leg for the
paper's 1 um step of x: steps above about 5 um saturate it), the feedback's disk margin is 0.51
(the observer-based law before it had 0.82), the feedforward is exact for one sample of delay (with
a second sample the nominal Index is 1.82), and the band is held at the samples, as the Index
measures it: between samples the error after K reaches 4.6 % (docs/beyond_the_paper.md).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal
from numpy.typing import NDArray
from scipy.optimize import linprog

from micro_platform_control.control.feedforward import StepFeedforward
from micro_platform_control.control.runtime import DiscreteLaw, default_antiwindup_gain
from micro_platform_control.control.two_dof import two_dof_law
from micro_platform_control.errors import SynthesisError
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import zoh_discretise

__all__ = [
    'AxisFeedback',
    'GridFeedforward',
    'ROBUST_1KHZ_FEEDBACK',
    'ROBUST_1KHZ_RATE_HZ',
    'axis_plant',
    'design_plants',
    'feedback_law',
    'grid_feedforward',
    'grid_responses',
    'worst_case_law',
]

#: Loop rate of the worst-case ``robust`` law (its feedback is tuned for it).
ROBUST_1KHZ_RATE_HZ = 1000.0

Poly = NDArray[np.float64]


@dataclass(frozen=True)
class AxisFeedback:
    """``C(z) = numerator(z) / denominator(z)`` of one decoupled axis (volts about the bias per
    unit error, before ``G(0)^-1``), with the targets of its feedforward program.

    Attributes
    ----------
    numerator, denominator : tuple of float
        Coefficients in z, highest power first, of equal length (a proper law with a direct
        term); the denominator is monic and has the root z = 1 (integral action).
    settle_samples : int
        K of the feedforward program (module docstring).
    overshoot : float
        o of the feedforward program (fraction of the step).
    taps : int
        M, the free samples of the feedforward.
    max_input : float
        u_max, the feedforward's bound in units of its steady value.
    design_points : int
        The program's plants: :func:`design_plants` with this many factors per parameter.
    """

    numerator: tuple[float, ...]
    denominator: tuple[float, ...]
    settle_samples: int = 22
    overshoot: float = 0.01
    taps: int = 45
    max_input: float = 20.0
    design_points: int = 7

    def __post_init__(self) -> None:
        """Reject non-finite coefficients, unequal degrees, a non-monic denominator or one
        without the integrator."""
        num, den = np.asarray(self.numerator, float), np.asarray(self.denominator, float)
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
            raise SynthesisError('worst-case feedback coefficients must be finite')
        if num.size != den.size or den.size < 2:
            raise SynthesisError(
                f'worst-case feedback needs numerator and denominator of equal length >= 2, got '
                f'{num.size} and {den.size}'
            )
        if den[0] != 1.0 or abs(np.polyval(den, 1.0)) > 1e-9:
            raise SynthesisError(
                'worst-case feedback denominator must be monic with the root z = 1 (integral '
                f'action), got {self.denominator}'
            )
        if not (
            self.settle_samples >= 1
            and self.taps >= 2
            and self.max_input > 1.0
            and self.design_points >= 3
            and self.design_points % 2 == 1
        ):
            raise SynthesisError(
                f'feedforward targets out of range: settle_samples {self.settle_samples}, taps '
                f'{self.taps}, max_input {self.max_input}, design_points {self.design_points} '
                '(odd, >= 3)'
            )


def axis_plant(
    plant: PlantParameters, nominal: PlantParameters, *, dt_s: float
) -> tuple[Poly, Poly]:
    """``(n, d)`` of ``P(z)``: the exact ZOH model of one axis of ``plant`` (identical legs)
    through the nominal decoupler, ``ratio wn^2 / (s^2 + 2 zeta wn s + wn^2)`` with ``ratio`` its
    DC gain over the nominal one."""
    ratio = float(np.trace(plant.dc_gain @ np.linalg.inv(nominal.dc_gain))) / 3.0
    wn, zeta = plant.natural_frequency_rad_s, plant.damping_ratio
    a = np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]])
    b = np.array([[0.0], [ratio * wn**2]])
    ad, bd = zoh_discretise(a, b, dt_s)
    num, den = scipy.signal.ss2tf(ad, bd, np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    return np.asarray(np.squeeze(num)[1:], dtype=np.float64), np.asarray(den, dtype=np.float64)


#: Feedback of the 1 kHz ``robust`` law (``bench/tune_robust.py --structure worst-case``;
#: docs/beyond_the_paper.md).
ROBUST_1KHZ_FEEDBACK = AxisFeedback(
    numerator=(
        39.46443947625677,
        -67.26519766816872,
        38.24125715560929,
        -8.103637417959359,
        1.9144666334441176,
        -0.1756221821888396,
        0.022004595783317024,
    ),
    denominator=(
        1.0,
        0.28757554512983263,
        -0.6116473500845097,
        -0.5928045315163418,
        -0.06969375689255555,
        -0.012872670363373176,
        -0.0005572362730523946,
    ),
)


def design_plants(nominal: PlantParameters, *, points: int) -> list[PlantParameters]:
    """The feedforward program's plants: natural frequency and damping ratio each scaled by
    ``points`` factors evenly spaced in [0.7, 1.3], with the numerator and with the DC gain kept
    (``2 points^2`` plants). With an odd ``points`` they include the 18-plant grid (factors 0.7, 1,
    1.3); the points between keep the feedforward from fitting the grid's 18 plants only."""
    factors = np.linspace(0.7, 1.3, points)
    return [
        nominal.scaled(frequency_factor=float(fw), damping_factor=float(fz), keep=keep)
        for keep in ('numerator', 'dc_gain')
        for fw in factors
        for fz in factors
    ]


def grid_responses(
    feedback: AxisFeedback,
    nominal: PlantParameters,
    plants: list[PlantParameters],
    *,
    dt_s: float,
    samples: int,
) -> NDArray[np.float64]:
    """Impulse responses ``(len(plants), samples)`` of ``T_P`` (module docstring) from ``u_ff``
    to ``y`` on each plant: ``T_P = n_p (D_c z d_0 + N_c n_0) / (z d_0 (D_c z d_p + N_c n_p))``."""
    nc, dc = feedback.numerator, feedback.denominator
    n0, d0 = axis_plant(nominal, nominal, dt_s=dt_s)
    z = np.array([1.0, 0.0])
    common = np.polyadd(np.polymul(np.polymul(dc, z), d0), np.polymul(nc, n0))
    impulse = np.zeros(samples)
    impulse[0] = 1.0
    out = np.empty((len(plants), samples))
    for i, plant in enumerate(plants):
        n_p, d_p = axis_plant(plant, nominal, dt_s=dt_s)
        num = np.polymul(n_p, common)
        loop = np.polyadd(np.polymul(np.polymul(dc, z), d_p), np.polymul(nc, n_p))
        den = np.polymul(np.polymul(z, d0), loop)
        num = np.concatenate([np.zeros(len(den) - len(num)), num])
        out[i] = scipy.signal.lfilter(num / den[0], den / den[0], impulse)
    return out


@dataclass(frozen=True)
class GridFeedforward:
    """The solution of the feedforward program (module docstring).

    Attributes
    ----------
    inputs : ndarray, shape (M,)
        ``u_ff[0..M-1]`` per unit step (1 from M on).
    slack : float
        s: <= 0 when every grid plant meets the targets.
    model_outputs : ndarray, shape (M + 2,)
        ``y_m[0..M+1]`` (1 from M + 1 on).
    """

    inputs: NDArray[np.float64]
    slack: float
    model_outputs: NDArray[np.float64]


def _axis_model(params: PlantParameters, dt_s: float) -> tuple[NDArray, NDArray]:
    """ZOH ``(A, B)`` of the nominal axis ``wn^2 / (s^2 + 2 zeta wn s + wn^2)``, state
    ``(y, dy/dt)``."""
    wn, zeta = params.natural_frequency_rad_s, params.damping_ratio
    return zoh_discretise(
        np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]]), np.array([[0.0], [wn**2]]), dt_s
    )


def _params_key(params: PlantParameters) -> tuple:
    return (
        params.mass_kg,
        params.damping_n_s_per_m,
        params.stiffness_n_per_m,
        params.force_per_volt_n_per_v,
        tuple(np.asarray(params.output_matrix, dtype=float).ravel().tolist()),
    )


def grid_feedforward(
    nominal: PlantParameters, feedback: AxisFeedback, *, dt_s: float, band: float = 0.02
) -> GridFeedforward:
    """Solve the feedforward program of the module docstring over the 18-plant grid about
    ``nominal`` (cached: one solve per plant, feedback, sample time and band).

    Raises
    ------
    SynthesisError
        If the program has no solution (e.g. a feedback that leaves a grid plant unstable).
    """
    return _grid_feedforward(_params_key(nominal), feedback, float(dt_s), float(band))


@functools.lru_cache(maxsize=8)
def _grid_feedforward(
    key: tuple, feedback: AxisFeedback, dt_s: float, band: float
) -> GridFeedforward:
    mass, damping, stiffness, force, output = key
    nominal = PlantParameters(
        mass_kg=mass,
        damping_n_s_per_m=damping,
        stiffness_n_per_m=stiffness,
        force_per_volt_n_per_v=force,
        output_matrix=np.array(output).reshape(3, 3),
    )
    plants = design_plants(nominal, points=feedback.design_points)
    m, k_settle = feedback.taps, feedback.settle_samples
    samples = max(60, m + 15, k_settle + 15)
    h = grid_responses(feedback, nominal, plants, dt_s=dt_s, samples=samples)
    unit = np.cumsum(h, axis=1)  # each plant's response to u_ff = 1 from sample 0 on
    g = np.zeros((len(plants), samples, m))  # g[p, k, j] = h[p, k - j]
    for j in range(m):
        g[:, j:, j] = h[:, : samples - j]
    # variables: delta = u_ff - 1 (m of them) and s; the upper band from K on is implied by the
    # overshoot bound when o <= band
    every, late = g.reshape(-1, m), g[:, k_settle:, :].reshape(-1, m)
    unit_every, unit_late = unit.reshape(-1), unit[:, k_settle:].reshape(-1)
    rows = [np.hstack([every, -np.ones((every.shape[0], 1))])]
    rhs = [1.0 + feedback.overshoot - unit_every]
    if feedback.overshoot > band:
        rows.append(np.hstack([late, -np.ones((late.shape[0], 1))]))
        rhs.append(1.0 + band - unit_late)
    rows.append(np.hstack([-late, -np.ones((late.shape[0], 1))]))
    rhs.append(band - 1.0 + unit_late)
    # the nominal axis at rest at the target: x[M + 1] = sum_j A^(M-1-j) B u_ff[j] = x_ss
    ad, bd = _axis_model(nominal, dt_s)
    powers = [np.eye(2)]
    for _ in range(m):
        powers.append(ad @ powers[-1])
    psi = np.hstack([powers[m - 1 - j] @ bd for j in range(m)])
    x_ss = np.linalg.solve(np.eye(2) - ad, bd)[:, 0]
    cost = np.zeros(m + 1)
    cost[-1] = 1.0
    u_max = feedback.max_input
    res = linprog(
        cost,
        A_ub=np.vstack(rows),
        b_ub=np.concatenate(rhs),
        A_eq=np.hstack([psi, np.zeros((2, 1))]),
        b_eq=x_ss - psi @ np.ones(m),
        bounds=[(-u_max - 1.0, u_max - 1.0)] * m + [(None, None)],
        method='highs',
    )
    if res.status != 0:
        raise SynthesisError(f'worst-case feedforward program failed: {res.message}')
    inputs = res.x[:m] + 1.0
    n0, d0 = axis_plant(nominal, nominal, dt_s=dt_s)
    drive = np.concatenate([inputs, np.ones(2)])
    model = scipy.signal.lfilter(np.concatenate([[0.0, 0.0], n0]), d0, drive)
    return GridFeedforward(inputs=inputs, slack=float(res.x[-1]), model_outputs=model)


def feedback_law(
    nominal: PlantParameters, feedback: AxisFeedback, *, dt_s: float, name: str = 'robust'
) -> DiscreteLaw:
    """The 3x3 feedback: ``C(z)`` per axis (controllable canonical form), volts through
    ``G(0)^-1``."""
    a, b, c, d = scipy.signal.tf2ss(feedback.numerator, feedback.denominator)
    g0_inv = np.asarray(np.linalg.inv(nominal.dc_gain), dtype=np.float64)

    def diag3(m: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(scipy.linalg.block_diag(m, m, m), dtype=np.float64)

    law_a, law_c = diag3(a), g0_inv @ diag3(c)
    order = int(a.shape[0])
    return DiscreteLaw(
        name=name,
        a=law_a,
        b=diag3(b),
        c=law_c,
        d=g0_inv * float(d[0, 0]),
        dt_s=float(dt_s),
        antiwindup_gain=default_antiwindup_gain(law_a, law_c, dt_s=dt_s),
        info={
            'variant': f'worst-case order-{order} (per axis, integral action, 1 sample of delay)',
            'order': 3 * order,
            'numerator': list(feedback.numerator),
            'denominator': list(feedback.denominator),
        },
    )


def worst_case_law(
    nominal: PlantParameters,
    feedback: AxisFeedback | None = None,
    *,
    dt_s: float,
    name: str = 'robust',
) -> DiscreteLaw:
    """The whole law of the module docstring as one :class:`DiscreteLaw` (the structure of
    :func:`.two_dof.two_dof_law`, with the grid feedforward); ``feedback`` defaults to
    :data:`ROBUST_1KHZ_FEEDBACK`."""
    fb_axis = feedback if feedback is not None else ROBUST_1KHZ_FEEDBACK
    ff = grid_feedforward(nominal, fb_axis, dt_s=dt_s)
    steady = np.asarray(np.linalg.inv(nominal.dc_gain), dtype=np.float64)
    scalar = np.concatenate([[0.0], ff.inputs])  # one leading sample: the computation delay
    step_ff = StepFeedforward(
        volts_per_unit=np.einsum('j,la->jla', scalar, steady),
        outputs_per_unit=np.einsum('j,oa->joa', ff.model_outputs, np.eye(3)),
        steady_volts_per_unit=steady,
        settle_samples=fb_axis.settle_samples,
        dt_s=float(dt_s),
        delay_samples=1,
        kind='worst-case (uncertainty box)',
    )
    fb = feedback_law(nominal, fb_axis, dt_s=dt_s)
    law = two_dof_law(feedback=fb, feedforward=step_ff, name=name)
    info = {
        **law.info,
        'feedforward_slack': ff.slack,
        'feedback_variant': fb.info['variant'],
    }
    return dataclasses.replace(law, info=info)
