"""Registry of control laws: continuous design + discretisation, cached (one place that builds
every law).

Each entry of :data:`LAW_REGISTRY` turns a plant and options into a :class:`ContinuousDesign`;
:func:`design_laws` discretises them at the loop rate (ZOH, :func:`runtime.discretise`). New laws
('limit', 2-DOF, robust) are added with :func:`register_law`; ``micro-platform table2`` and
``synth`` build their rows from the registry.

Laws (all act on ``e = r - y`` in SI and return volts about the bias):

``pid``        eq. (10) with the DC decoupler, SIMC gains, derivative filter (:mod:`pid`).
``h2``         per-axis mixed-sensitivity H2, 4th order per axis (Table II's H2 row).
``hinf``       per-axis mixed-sensitivity H-infinity, 4th order per axis (Table II's H-infinity row).
``h2_mimo``    full-order 3x3 H2 on the 6-state plant (12 states), kept beside the per-axis law.
``hinf_mimo``  full-order 3x3 H-infinity (12 states).
``fast``       two-degree-of-freedom: time-optimal step feedforward (:mod:`feedforward`) + the
               per-axis H-infinity law on the model error (:mod:`two_dof`); designed for a
               computation delay of ``ff_delay_samples``.
``robust``     tuned for the worst case over the 18-plant grid and stable on the 128 per-leg corners
               (:mod:`uncertainty`). At 10 kHz two-degree-of-freedom: smooth minimum-jerk
               feedforward (``robust_rise_time_s``) + a PIDF feedback; at 1 kHz the law of
               :mod:`worst_case`: a sixth-order feedback designed for one sample of computation
               delay + a feedforward that is a linear program over the uncertainty box.
``robust_observer`` 1 kHz only: the observer-based law of :mod:`observer` with a reference model,
               for a loop that sometimes gives two samples of delay (a device whose sample grid
               slips against the host's): it keeps its margins there, where ``robust`` does not.

Two-degree-of-freedom laws are registered with a ``wrap`` that turns the discretised feedback into
the full law; their continuous design (for ``synth``: order, gamma, closed-loop poles) is that of
the feedback, which is the whole loop (the reference path is outside it).
"""  # noqa: E501

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable, Literal, Mapping, TypedDict, cast

import control
import numpy as np
from numpy.typing import NDArray

from micro_platform_control.control.delay_design import (
    H2_GAMMA_FACTOR,
    PID_TAU_C_PER_THETA,
    delay_pid_theta_s,
    discrete_mixsyn,
)
from micro_platform_control.control.feedforward import (
    design_step_feedforward,
    smooth_step_feedforward,
)
from micro_platform_control.control.mixsyn import (
    Norm,
    Structure,
    DEFAULT_GAMMA_FACTOR,
    continuous_loop_poles,
    synthesise,
)
from micro_platform_control.control.pid import (
    DEFAULT_DERIVATIVE_FILTER_N,
    DEFAULT_TAU_C_S,
    ROBUST_LOOP_RATE_HZ,
    ROBUST_PIDF,
    ROBUST_RISE_TIME_S,
    design_pid,
    pidf_controller,
)
from micro_platform_control.control.observer import ROBUST_1KHZ_POLES, observer_law
from micro_platform_control.control.worst_case import (
    ROBUST_1KHZ_FEEDBACK,
    ROBUST_1KHZ_RATE_HZ,
    feedback_law,
    worst_case_law,
)
from micro_platform_control.control.two_dof import two_dof_law
from micro_platform_control.control.runtime import (
    DEFAULT_TRACKING_TIME_S,
    DiscreteLaw,
    discrete_law,
    discretise,
)
from micro_platform_control.errors import SynthesisError
from micro_platform_control.plant import PlantParameters, state_space_model

__all__ = [
    'ContinuousDesign',
    'LawSpec',
    'LAW_REGISTRY',
    'PAPER_LAWS',
    'DEFAULT_OPTIONS',
    'LawOptions',
    'merged_options',
    'register_law',
    'continuous_design',
    'design_laws',
    'available_laws',
    'delay_mismatch',
]


@dataclass(frozen=True)
class ContinuousDesign:
    """A continuous law with what the reports need.

    Attributes
    ----------
    name : str
    controller : control.StateSpace
        Error (SI) -> volts about the bias, 3x3; continuous, or discrete at the loop rate for a law
        designed in discrete time (``controller.dt > 0``, used as is instead of being
        ZOH-discretised).
    order : int
        Order of one synthesised controller (per axis for the decoupled laws).
    variant : str
        How it was built (e.g. 'per-axis', 'mimo', 'simc').
    gamma, h2_norm : float or None
    closed_loop_poles : ndarray
        Continuous loop with the design plant (rad/s); for a discrete design ``log(z)/T`` of the
        sampled loop's poles (delay included, poles at z = 0 left out).
    details : dict
        Law-specific numbers (gains, weights, rcond...).
    """

    name: str
    controller: control.StateSpace
    order: int
    variant: str
    gamma: float | None
    h2_norm: float | None
    closed_loop_poles: NDArray[np.complex128]
    details: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class LawSpec:
    """One registered law: a name, a one-line description and its design function.

    ``delay_samples``: the computation delay the law is designed for (unless ``delay_option`` names
    the option that sets it). ``rate_dependent``: the design needs the loop rate (it receives
    ``options['loop_rate_hz']``) and may return a discrete controller at that rate
    (``ContinuousDesign.controller.dt = 1/rate``).
    """

    name: str
    description: str
    design: Callable[[PlantParameters, LawOptions], ContinuousDesign]
    paper_row: str | None = None
    wrap: Callable[[DiscreteLaw, PlantParameters, LawOptions], DiscreteLaw] | None = None
    delay_option: str | None = None
    loop_rates_hz: tuple[float, ...] | None = None
    delay_samples: int = 0
    rate_dependent: bool = False

    def available_at(self, loop_rate_hz: float) -> bool:
        """True unless the law is tuned for other loop rates only (``loop_rates_hz``)."""
        return self.loop_rates_hz is None or any(
            abs(loop_rate_hz - r) <= 1e-9 * r for r in self.loop_rates_hz
        )

    def design_delay_samples(self, options: Mapping[str, object]) -> int:
        """Computation delay (samples) this law is designed for and evaluated with (0 for the
        paper's laws)."""
        if not self.delay_option:
            return self.delay_samples
        value = options.get(self.delay_option, DEFAULT_OPTIONS['ff_delay_samples'])
        if not isinstance(value, int):
            raise SynthesisError(f'{self.delay_option} must be a whole number, got {value!r}')
        return value


LAW_REGISTRY: dict[str, LawSpec] = {}

#: The three laws of the paper, in Table II order.
PAPER_LAWS: tuple[str, ...] = ('pid', 'h2', 'hinf')


class _LawOptionsRequired(TypedDict):
    tau_c_s: float
    derivative_filter_n: float
    integral_rule: Literal['tau1', 'simc']
    tracking_time_s: float
    hinf_gamma_factor: float
    ff_delay_samples: int
    ff_substeps: int
    ff_voltage_budget: float
    ff_slew_v_per_s: float
    robust_rise_time_s: float
    robust_pidf: tuple[float, float, float, float]


class LawOptions(_LawOptionsRequired, total=False):
    """The design options with their types (defaults: :data:`DEFAULT_OPTIONS`; the fine
    controller's ``design.*`` parameters, :class:`.design_options.DesignOptions`), plus
    ``loop_rate_hz``, which a rate-dependent law's design receives."""

    loop_rate_hz: float


#: Options understood by the built-in laws and their defaults.
DEFAULT_OPTIONS: LawOptions = {
    'tau_c_s': DEFAULT_TAU_C_S,
    'derivative_filter_n': DEFAULT_DERIVATIVE_FILTER_N,
    'integral_rule': 'tau1',
    'tracking_time_s': DEFAULT_TRACKING_TIME_S,
    'hinf_gamma_factor': DEFAULT_GAMMA_FACTOR,
    'ff_delay_samples': 1,
    'ff_substeps': 4,
    'ff_voltage_budget': 4.5,
    'ff_slew_v_per_s': 0.0,
    'robust_rise_time_s': ROBUST_RISE_TIME_S,
    'robust_pidf': ROBUST_PIDF,
}


def register_law(spec: LawSpec) -> LawSpec:
    """Add (or replace) a law in the registry; returns it."""
    LAW_REGISTRY[spec.name] = spec
    return spec


def _pid(params: PlantParameters, options: LawOptions) -> ContinuousDesign:
    d = design_pid(
        params=params,
        tau_c_s=float(options['tau_c_s']),
        derivative_filter_n=float(options['derivative_filter_n']),
        integral_rule=options['integral_rule'],
    )
    poles = continuous_loop_poles(state_space_model(params), d.controller)
    details = {
        'kc': d.gains.kc,
        'tau_i_s': d.gains.tau_i_s,
        'tau_d_s': d.gains.tau_d_s,
        'tau_f_s': d.tau_f_s,
        'tau_c_s': d.tau_c_s,
        'derivative_filter_n': d.derivative_filter_n,
        'integral_rule': options['integral_rule'],
    }
    return ContinuousDesign(
        name='pid',
        controller=d.controller,
        order=d.order,
        variant='simc-decoupled',
        gamma=None,
        h2_norm=None,
        closed_loop_poles=poles,
        details=details,
    )


def _mixsyn_factory(
    norm: Norm, structure: Structure
) -> Callable[[PlantParameters, LawOptions], ContinuousDesign]:
    def design(params: PlantParameters, options: LawOptions) -> ContinuousDesign:
        d = synthesise(
            norm,
            params=params,
            structure=structure,
            gamma_factor=float(options['hinf_gamma_factor']),
        )
        name = norm if structure == 'per-axis' else f'{norm}_mimo'
        details: dict[str, object] = {
            'axis_norms': list(d.axis_norms),
            'rcond': list(d.rcond),
            'structure': structure,
            'total_states': int(d.controller.nstates),
        }
        if d.gamma is not None:
            factor = float(options['hinf_gamma_factor'])
            details['gamma_factor'] = factor
            details['gamma_opt'] = d.gamma / factor
        return ContinuousDesign(
            name=name,
            controller=d.controller,
            order=d.order,
            variant=structure,
            gamma=d.gamma,
            h2_norm=d.h2_norm,
            closed_loop_poles=d.closed_loop_poles,
            details=details,
        )

    return design


register_law(
    LawSpec(
        'pid',
        'PID-based: G(0)^-1 decoupler + SIMC series PID with derivative filter (eq. 10)',
        _pid,
        paper_row='pid',
    )
)
register_law(
    LawSpec(
        'h2',
        'mixed-sensitivity H2, per axis on the decoupled plant (4th order per axis)',
        _mixsyn_factory('h2', 'per-axis'),
        paper_row='h2',
    )
)
register_law(
    LawSpec(
        'hinf',
        'mixed-sensitivity H-infinity, per axis on the decoupled plant (4th order per axis)',
        _mixsyn_factory('hinf', 'per-axis'),
        paper_row='hinf',
    )
)
register_law(
    LawSpec(
        'h2_mimo',
        'mixed-sensitivity H2, full 3x3 design (12 states)',
        _mixsyn_factory('h2', 'mimo'),
        paper_row='h2',
    )
)
register_law(
    LawSpec(
        'hinf_mimo',
        'mixed-sensitivity H-infinity, full 3x3 design (12 states)',
        _mixsyn_factory('hinf', 'mimo'),
        paper_row='hinf',
    )
)


def _discrete_poles_as_continuous(
    z: NDArray[np.complex128], dt_s: float
) -> NDArray[np.complex128]:
    """``log(z)/T`` of the poles off the origin (the delay line's poles sit at z = 0)."""
    z = z[np.abs(z) > 1e-9].astype(np.complex128)
    return np.asarray(np.log(z) / dt_s, dtype=np.complex128)


def _delay_mixsyn_factory(
    norm: Norm, delay: int
) -> Callable[[PlantParameters, LawOptions], ContinuousDesign]:
    def design(params: PlantParameters, options: LawOptions) -> ContinuousDesign:
        dt_s = 1.0 / float(options['loop_rate_hz'])
        d = discrete_mixsyn(
            norm,
            params=params,
            dt_s=dt_s,
            delay_samples=delay,
            gamma_factor=float(options['hinf_gamma_factor']),
        )
        details: dict[str, object] = {
            'gamma_opt': list(d.gamma_opt),
            'delay_samples': delay,
            'total_states': int(d.controller.nstates),
            'weights': 'eq. (13), Tustin',
        }
        if norm == 'hinf':
            details['gamma_factor'] = float(options['hinf_gamma_factor'])
        else:
            details['gamma_factor_h2_limit'] = H2_GAMMA_FACTOR
        return ContinuousDesign(
            name=f'{norm}_d{delay}',
            controller=d.controller,
            order=d.order,
            variant=f'per-axis discrete, {delay} sample delay',
            gamma=d.gamma if norm == 'hinf' else None,
            h2_norm=d.h2_norm,
            closed_loop_poles=_discrete_poles_as_continuous(d.closed_loop_poles_z, dt_s),
            details=details,
        )

    return design


def _delay_pid_factory(
    delay: int,
) -> Callable[[PlantParameters, LawOptions], ContinuousDesign]:
    def design(params: PlantParameters, options: LawOptions) -> ContinuousDesign:
        dt_s = 1.0 / float(options['loop_rate_hz'])
        n_filter = float(options['derivative_filter_n'])
        theta = delay_pid_theta_s(
            dt_s=dt_s,
            delay_samples=delay,
            filter_time_s=1.0 / (params.natural_frequency_rad_s * n_filter),
        )
        d = design_pid(
            params=params,
            tau_c_s=PID_TAU_C_PER_THETA * theta,
            theta_s=theta,
            integral_rule='simc',
            derivative_filter_n=n_filter,
        )
        poles = continuous_loop_poles(state_space_model(params), d.controller)
        details = {
            'kc': d.gains.kc,
            'tau_i_s': d.gains.tau_i_s,
            'tau_d_s': d.gains.tau_d_s,
            'tau_f_s': d.tau_f_s,
            'tau_c_s': d.tau_c_s,
            'theta_s': theta,
            'derivative_filter_n': d.derivative_filter_n,
            'integral_rule': 'simc',
            'delay_samples': delay,
        }
        return ContinuousDesign(
            name=f'pid_d{delay}',
            controller=d.controller,
            order=d.order,
            variant=f'simc-decoupled, theta = {theta * 1e3:.3g} ms ({delay} sample delay + ZOH + '
            'filter)',
            gamma=None,
            h2_norm=None,
            closed_loop_poles=poles,
            details=details,
        )

    return design


register_law(
    LawSpec(
        'pid_d1',
        'PID-based with SIMC dead time = one sample of computation delay + half a sample '
        '(ZOH) + the derivative filter, tau_c = 1.5 theta',
        _delay_pid_factory(1),
        paper_row='pid',
        delay_samples=1,
        rate_dependent=True,
    )
)
register_law(
    LawSpec(
        'h2_d1',
        'H2 per axis, designed in discrete time for one sample of computation delay '
        '(eq. 13 weights, Tustin)',
        _delay_mixsyn_factory('h2', 1),
        paper_row='h2',
        delay_samples=1,
        rate_dependent=True,
    )
)
register_law(
    LawSpec(
        'hinf_d1',
        'H-infinity per axis, designed in discrete time for one sample of computation delay '
        '(eq. 13 weights, Tustin)',
        _delay_mixsyn_factory('hinf', 1),
        paper_row='hinf',
        delay_samples=1,
        rate_dependent=True,
    )
)

#: Disk margin the fast law's feedback must keep with its computation delay (the target is 0.67).
FAST_MIN_DISK_MARGIN = 0.8


def _delayed_disk_margin(law: DiscreteLaw, params: PlantParameters, delay: int) -> float:
    """Disk margin of the loop with ``delay`` samples of computation delay; 0 if that loop is
    unstable."""
    from micro_platform_control.control.robustness import (
        discrete_closed_loop_matrix,
        loop_margins,
        spectral_radius,
    )

    if spectral_radius(discrete_closed_loop_matrix(law, params, delay_samples=delay)) >= 1.0:
        return 0.0
    return float(loop_margins(law, params, delay_samples=delay, n_points=800).disk_margin)


def _fast_feedback(hinf: DiscreteLaw, params: PlantParameters, options: LawOptions) -> DiscreteLaw:
    """The per-axis H-infinity law if it keeps FAST_MIN_DISK_MARGIN with the delay, else an
    integral law.

    The integral law ``u = G(0)^-1 (k_i/s) e`` takes the largest k_i (within 1 %, 1 .. 2000 1/s)
    whose delayed loop is stable with that disk margin: it only has to remove the plant/model
    mismatch, the feedforward does the step.
    """
    delay = int(options['ff_delay_samples'])
    if _delayed_disk_margin(hinf, params, delay) >= FAST_MIN_DISK_MARGIN:
        return hinf
    decoupler = np.linalg.inv(params.dc_gain)

    def integral_law(ki: float) -> DiscreteLaw:
        return discretise(
            control.ss(np.zeros((3, 3)), np.eye(3), decoupler * ki, np.zeros((3, 3))),
            name='fast',
            dt_s=hinf.dt_s,
            tracking_time_s=float(options['tracking_time_s']),
            info={
                'order': 3,
                'variant': f'integral k_i = {ki:.4g} 1/s',
                'gamma': None,
                'h2_norm': None,
                'details': {'ki': float(ki)},
            },
        )

    # the margin falls as k_i grows: bisection in log k_i (to 1 %) between 1 and 2000 1/s
    lo, hi = 1.0, 2000.0
    if _delayed_disk_margin(integral_law(lo), params, delay) < FAST_MIN_DISK_MARGIN:
        raise SynthesisError(
            f'no feedback keeps a disk margin of {FAST_MIN_DISK_MARGIN} with {delay} samples of '
            f'delay at {1.0 / hinf.dt_s:g} Hz'
        )
    while hi / lo > 1.01:
        mid = float(np.sqrt(lo * hi))
        if _delayed_disk_margin(integral_law(mid), params, delay) >= FAST_MIN_DISK_MARGIN:
            lo = mid
        else:
            hi = mid
    return integral_law(lo)


def _fast_wrap(feedback: DiscreteLaw, params: PlantParameters, options: LawOptions) -> DiscreteLaw:
    ff = design_step_feedforward(
        dt_s=feedback.dt_s,
        delay_samples=int(options['ff_delay_samples']),
        params=params,
        substeps=int(options['ff_substeps']),
        voltage_budget=float(options['ff_voltage_budget']),
        max_settle_samples=max(8, int(np.ceil(4e-3 / feedback.dt_s))),
        max_step_v=(
            float(options['ff_slew_v_per_s']) * feedback.dt_s
            if float(options.get('ff_slew_v_per_s', 0.0)) > 0
            else None
        ),
    )
    chosen = _fast_feedback(feedback, params, options)
    law = two_dof_law(feedback=chosen, feedforward=ff, name='fast')
    return _with_info(law, chosen)


def _robust_design(params: PlantParameters, options: LawOptions) -> ContinuousDesign:
    """10 kHz: the decoupled PIDF of the two-DOF law; 1 kHz: the worst-case feedback of
    :mod:`.worst_case` (in discrete time, for ``synth``: the feedback alone, which is the whole
    loop; the wrap adds the worst-case feedforward)."""
    rate = float(options['loop_rate_hz'])
    if abs(rate - ROBUST_1KHZ_RATE_HZ) <= 1e-9 * rate:
        law = feedback_law(params, ROBUST_1KHZ_FEEDBACK, dt_s=1.0 / rate)
        from micro_platform_control.control.robustness import discrete_closed_loop_matrix

        z = np.linalg.eigvals(discrete_closed_loop_matrix(law, params, delay_samples=1))
        feedback = control.ss(law.a, law.b, law.c, law.d, law.dt_s)
        return ContinuousDesign(
            name='robust',
            controller=feedback,
            order=law.n_states // 3,
            variant='worst-case fixed-order feedback on the model error + worst-case '
            'feedforward (a linear program over the uncertainty box)',
            gamma=None,
            h2_norm=None,
            closed_loop_poles=_discrete_poles_as_continuous(z, law.dt_s),
            details=dict(law.info),
        )
    kp, ki, kd, tf = (float(v) for v in options['robust_pidf'])
    controller = pidf_controller(params, kp=kp, ki=ki, kd=kd, tf_s=tf)
    poles = continuous_loop_poles(state_space_model(params), controller)
    return ContinuousDesign(
        name='robust',
        controller=controller,
        order=2,
        variant='pidf-decoupled',
        gamma=None,
        h2_norm=None,
        closed_loop_poles=poles,
        details={'kp': kp, 'ki': ki, 'kd': kd, 'tf_s': tf},
    )


def _robust_wrap(
    feedback: DiscreteLaw, params: PlantParameters, options: LawOptions
) -> DiscreteLaw:
    if abs(1.0 / feedback.dt_s - ROBUST_1KHZ_RATE_HZ) <= 1e-6 * ROBUST_1KHZ_RATE_HZ:
        # the worst-case feedforward is designed for this feedback (control/worst_case.py)
        law = worst_case_law(params, dt_s=feedback.dt_s)
        info = {**feedback.info, **law.info, 'feedback_variant': feedback.info.get('variant')}
        return dataclasses.replace(law, info=info)
    ff = smooth_step_feedforward(
        dt_s=feedback.dt_s,
        rise_time_s=float(options['robust_rise_time_s']),
        delay_samples=int(options['ff_delay_samples']),
        params=params,
    )
    return _with_info(two_dof_law(feedback=feedback, feedforward=ff, name='robust'), feedback)


def _robust_observer_design(params: PlantParameters, options: LawOptions) -> ContinuousDesign:
    """The observer-based law of :mod:`.observer` at 1 kHz, its feedback part in discrete time
    (for ``synth``: the law without its reference model, which is outside the loop; the wrap
    builds the whole law)."""
    rate = float(options['loop_rate_hz'])
    whole = observer_law(params, dt_s=1.0 / rate)
    law = observer_law(
        params, dataclasses.replace(ROBUST_1KHZ_POLES, reference=None), dt_s=1.0 / rate
    )
    from micro_platform_control.control.robustness import discrete_closed_loop_matrix

    z = np.linalg.eigvals(discrete_closed_loop_matrix(law, params, delay_samples=1))
    return ContinuousDesign(
        name='robust_observer',
        controller=control.ss(law.a, law.b, law.c, law.d, law.dt_s),
        order=law.n_states // 3,
        variant='observer-based (delay-augmented state feedback + disturbance observer, '
        'reference model)',
        gamma=None,
        h2_norm=None,
        closed_loop_poles=_discrete_poles_as_continuous(z, law.dt_s),
        details=dict(whole.info),
    )


def _robust_observer_wrap(
    feedback: DiscreteLaw, params: PlantParameters, options: LawOptions
) -> DiscreteLaw:
    # the observer-based law has its own reference path and its exact anti-windup
    # (control/observer.py)
    law = observer_law(params, dt_s=feedback.dt_s)
    return dataclasses.replace(law, info={**feedback.info, **law.info})


def _with_info(law: DiscreteLaw, feedback: DiscreteLaw) -> DiscreteLaw:
    """The two-DOF law with the feedback's design data merged into its info."""
    info = dict(feedback.info)
    info.update(law.info)
    info['feedback_variant'] = feedback.info.get('variant')
    return dataclasses.replace(law, info=info)


register_law(
    LawSpec(
        'fast',
        'two-DOF: time-optimal step feedforward + feedback on the model error (per-axis '
        'H-infinity, or '
        'an integral law where H-infinity loses its disk margin with the computation delay)',
        _mixsyn_factory('hinf', 'per-axis'),
        wrap=_fast_wrap,
        delay_option='ff_delay_samples',
    )
)
register_law(
    LawSpec(
        'robust',
        'tuned for the worst case of the 18-plant grid: at 10 kHz two-DOF smooth feedforward + '
        'PIDF feedback, at 1 kHz a fixed-order feedback designed for the one sample of delay + '
        'a worst-case feedforward (a linear program over the uncertainty box)',
        _robust_design,
        wrap=_robust_wrap,
        delay_option='ff_delay_samples',
        loop_rates_hz=(ROBUST_LOOP_RATE_HZ, ROBUST_1KHZ_RATE_HZ),
        rate_dependent=True,
    )
)


register_law(
    LawSpec(
        'robust_observer',
        'at 1 kHz, for a loop whose delay is not always one sample: an observer-based law '
        '(delay-augmented state feedback + disturbance observer) with a reference model; '
        'worse on the 18-plant grid than robust, but with a disk margin of 0.82 and tolerant '
        'of a second sample of delay',
        _robust_observer_design,
        wrap=_robust_observer_wrap,
        delay_samples=1,
        loop_rates_hz=(ROBUST_1KHZ_RATE_HZ,),
        rate_dependent=True,
    )
)


def available_laws(loop_rate_hz: float) -> tuple[str, ...]:
    """Names of the registered laws that can be built at ``loop_rate_hz`` (registry order)."""
    return tuple(name for name, spec in LAW_REGISTRY.items() if spec.available_at(loop_rate_hz))


def delay_mismatch(name: str, options: Mapping[str, object], *, delay_samples: int) -> str | None:
    """Why law ``name`` should not run where the loop gives it ``delay_samples`` of computation
    delay, or None if it is designed for that delay (or is not a registered law: a law loaded
    from a gains file carries no design delay).

    A law sees its output applied ``delay_samples`` after the sample it answers (the inner loop
    beside the I/O: one sample); a law designed for less (the paper's zero-delay laws) loses its
    margins (hinf: Index 1.69 with no delay, 3.40 with one). The message names the delay-designed
    variant when one is registered (``<name>_d1``).
    """
    spec = LAW_REGISTRY.get(name)
    if spec is None:
        return None
    designed = spec.design_delay_samples({**DEFAULT_OPTIONS, **options})
    if designed == delay_samples:
        return None
    variant = f'{name}_d{delay_samples}'
    hint = f': use {variant}' if variant in LAW_REGISTRY else ''
    return (
        f'law {name} is designed for {designed} sample(s) of computation delay and this loop '
        f'gives it {delay_samples}{hint}'
    )


def _params_key(params: PlantParameters) -> tuple:
    return (
        params.mass_kg,
        params.damping_n_s_per_m,
        params.stiffness_n_per_m,
        params.force_per_volt_n_per_v,
        params.output_matrix.tobytes(),
    )


def merged_options(options: Mapping[str, object]) -> LawOptions:
    """:data:`DEFAULT_OPTIONS` updated with ``options``.

    Raises
    ------
    SynthesisError
        On an unknown option. Values are the caller's to check: the node's parameter table and
        :class:`.design_options.DesignOptions` check types and ranges before they get here.
    """
    unknown = set(options) - set(DEFAULT_OPTIONS)
    if unknown:
        raise SynthesisError(
            f'unknown design option(s) {sorted(unknown)}; known: {sorted(DEFAULT_OPTIONS)}'
        )
    # the keys are checked above; the values come from the callers' typed layers
    return cast(LawOptions, {**DEFAULT_OPTIONS, **options})


_CONTINUOUS_CACHE: dict[tuple, ContinuousDesign] = {}
_DISCRETE_CACHE: dict[tuple, DiscreteLaw] = {}


def continuous_design(
    name: str,
    *,
    params: PlantParameters | None = None,
    loop_rate_hz: float | None = None,
    **options: object,
) -> ContinuousDesign:
    """The design of one registered law (cached in memory by name, plant, options and, for a law
    whose design depends on it, the loop rate).

    Raises
    ------
    SynthesisError
        On an unknown law or option, or a rate-dependent law without ``loop_rate_hz``.
    """
    if name not in LAW_REGISTRY:
        raise SynthesisError(f'unknown control law {name!r}; known: {sorted(LAW_REGISTRY)}')
    p = params if params is not None else PlantParameters()
    merged = merged_options(options)
    if LAW_REGISTRY[name].rate_dependent:
        if loop_rate_hz is None:
            raise SynthesisError(f'law {name!r} is designed for its loop rate: give loop_rate_hz')
        merged['loop_rate_hz'] = float(loop_rate_hz)
    key = (name, _params_key(p), tuple(sorted(merged.items())))
    if key not in _CONTINUOUS_CACHE:
        _CONTINUOUS_CACHE[key] = LAW_REGISTRY[name].design(p, merged)
    return _CONTINUOUS_CACHE[key]


def design_laws(
    *,
    loop_rate_hz: float = 1000.0,
    params: PlantParameters | None = None,
    names: tuple[str, ...] | None = None,
    **options: object,
) -> dict[str, DiscreteLaw]:
    """Design and discretise the laws at ``loop_rate_hz`` (default: every registered law).

    Parameters
    ----------
    loop_rate_hz : float, keyword-only
        Loop rate (Hz); the laws are ZOH-discretised at ``1/loop_rate_hz``.
    params : PlantParameters, optional, keyword-only
        Design plant (default nominal).
    names : tuple of str, optional, keyword-only
        Subset of the registry to build (default: every law available at the rate,
        :func:`available_laws`).
    **options
        ``tau_c_s``, ``derivative_filter_n``, ``integral_rule`` (PID), ``tracking_time_s``
        (anti-windup, all laws).

    Returns
    -------
    dict of str to DiscreteLaw
        At least 'pid', 'h2', 'hinf'. ``law.info`` holds order, variant, gamma, h2_norm and
        details.

    Raises
    ------
    SynthesisError
        On an unknown law or option, a non-positive rate, or a failed synthesis.
    """
    if not (np.isfinite(loop_rate_hz) and loop_rate_hz > 0):
        raise SynthesisError(f'loop_rate_hz must be finite and > 0, got {loop_rate_hz!r}')
    p = params if params is not None else PlantParameters()
    merged = merged_options(options)
    chosen = available_laws(loop_rate_hz) if names is None else names
    laws: dict[str, DiscreteLaw] = {}
    for name in chosen:
        spec = LAW_REGISTRY.get(name)
        if spec is not None and not spec.available_at(loop_rate_hz):
            raise SynthesisError(
                f'law {name!r} is tuned for '
                f'{", ".join(f"{r:g}" for r in spec.loop_rates_hz or ())} Hz '
                f'only, not {loop_rate_hz:g} Hz (re-tune it: bench/tune_robust.py --loop-rate-hz '
                f'{loop_rate_hz:g})'
            )
        key = (name, float(loop_rate_hz), _params_key(p), tuple(sorted(merged.items())))
        if key not in _DISCRETE_CACHE:
            cd = continuous_design(name, params=p, loop_rate_hz=loop_rate_hz, **options)
            spec = LAW_REGISTRY[name]
            discrete = bool(cd.controller.dt)
            info = {
                'order': cd.order,
                'variant': cd.variant,
                'gamma': cd.gamma,
                'h2_norm': cd.h2_norm,
                'details': dict(cd.details),
                'discretisation': 'discrete design' if discrete else 'zoh',
                'loop_rate_hz': float(loop_rate_hz),
                'design_delay_samples': spec.design_delay_samples(merged),
            }
            tracking = float(merged['tracking_time_s'])
            if discrete:
                law = discrete_law(cd.controller, name=name, info=info, tracking_time_s=tracking)
            else:
                law = discretise(
                    cd.controller,
                    name=name,
                    dt_s=1.0 / float(loop_rate_hz),
                    info=info,
                    tracking_time_s=tracking,
                )
            if spec.wrap is not None:
                law = spec.wrap(law, p, merged)
            _DISCRETE_CACHE[key] = law
        laws[name] = _DISCRETE_CACHE[key]
    return laws
