"""Registry of control laws: continuous design + discretisation, cached (one place that builds every law).

Each entry of :data:`LAW_REGISTRY` turns a plant and options into a :class:`ContinuousDesign`; :func:`design_laws`
discretises them at the loop rate (ZOH, :func:`runtime.discretise`). New laws (issue 7: 'limit', 2-DOF,
robust) are added with :func:`register_law`; ``micro-platform table2`` and ``synth`` build their rows from the
registry.

Laws (all act on ``e = r - y`` in SI and return volts about the bias):

``pid``        eq. (10) with the DC decoupler, SIMC gains, derivative filter (:mod:`pid`).
``h2``         per-axis mixed-sensitivity H2, 4th order per axis (Table II's H2 row).
``hinf``       per-axis mixed-sensitivity H-infinity, 4th order per axis (Table II's H-infinity row).
``h2_mimo``    full-order 3x3 H2 on the 6-state plant (12 states), kept beside the per-axis law.
``hinf_mimo``  full-order 3x3 H-infinity (12 states).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping

import control
import numpy as np
from numpy.typing import NDArray

from micro_platform_control.control.mixsyn import DEFAULT_GAMMA_FACTOR, continuous_loop_poles, synthesise
from micro_platform_control.control.pid import DEFAULT_DERIVATIVE_FILTER_N, DEFAULT_TAU_C_S, design_pid
from micro_platform_control.control.runtime import DEFAULT_TRACKING_TIME_S, DiscreteLaw, discretise
from micro_platform_control.errors import SynthesisError
from micro_platform_control.plant import PlantParameters, state_space_model

__all__ = [
    'ContinuousDesign',
    'LawSpec',
    'LAW_REGISTRY',
    'PAPER_LAWS',
    'DEFAULT_OPTIONS',
    'register_law',
    'continuous_design',
    'design_laws',
]


@dataclass(frozen=True)
class ContinuousDesign:
    """A continuous law with what the reports need.

    Attributes
    ----------
    name : str
    controller : control.StateSpace
        Error (SI) -> volts about the bias, 3x3.
    order : int
        Order of one synthesised controller (per axis for the decoupled laws).
    variant : str
        How it was built (e.g. 'per-axis', 'mimo', 'simc').
    gamma, h2_norm : float or None
    closed_loop_poles : ndarray
        Continuous loop with the design plant (rad/s).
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
    """One registered law: a name, a one-line description and its design function."""

    name: str
    description: str
    design: Callable[[PlantParameters, Mapping[str, object]], ContinuousDesign]
    paper_row: str | None = None


LAW_REGISTRY: dict[str, LawSpec] = {}

#: The three laws of the paper, in Table II order.
PAPER_LAWS: tuple[str, ...] = ('pid', 'h2', 'hinf')

#: Options understood by the built-in laws and their defaults.
DEFAULT_OPTIONS: dict[str, object] = {
    'tau_c_s': DEFAULT_TAU_C_S,
    'derivative_filter_n': DEFAULT_DERIVATIVE_FILTER_N,
    'integral_rule': 'tau1',
    'tracking_time_s': DEFAULT_TRACKING_TIME_S,
    'hinf_gamma_factor': DEFAULT_GAMMA_FACTOR,
}


def register_law(spec: LawSpec) -> LawSpec:
    """Add (or replace) a law in the registry; returns it."""
    LAW_REGISTRY[spec.name] = spec
    return spec


def _pid(params: PlantParameters, options: Mapping[str, object]) -> ContinuousDesign:
    d = design_pid(params=params, tau_c_s=float(options['tau_c_s']),  # type: ignore[arg-type]
                   derivative_filter_n=float(options['derivative_filter_n']),  # type: ignore[arg-type]
                   integral_rule=options['integral_rule'])  # type: ignore[arg-type]
    poles = continuous_loop_poles(state_space_model(params), d.controller)
    details = {'kc': d.gains.kc, 'tau_i_s': d.gains.tau_i_s, 'tau_d_s': d.gains.tau_d_s, 'tau_f_s': d.tau_f_s,
               'tau_c_s': d.tau_c_s, 'derivative_filter_n': d.derivative_filter_n,
               'integral_rule': options['integral_rule']}
    return ContinuousDesign(name='pid', controller=d.controller, order=d.order, variant='simc-decoupled',
                            gamma=None, h2_norm=None, closed_loop_poles=poles, details=details)


def _mixsyn_factory(norm: str, structure: str) -> Callable[[PlantParameters, Mapping[str, object]], ContinuousDesign]:
    def design(params: PlantParameters, options: Mapping[str, object]) -> ContinuousDesign:
        d = synthesise(norm, params=params, structure=structure,  # type: ignore[arg-type]
                       gamma_factor=float(options['hinf_gamma_factor']))  # type: ignore[arg-type]
        name = norm if structure == 'per-axis' else f'{norm}_mimo'
        details: dict[str, object] = {'axis_norms': list(d.axis_norms), 'rcond': list(d.rcond),
                                      'structure': structure, 'total_states': int(d.controller.nstates)}
        if d.gamma is not None:
            factor = float(options['hinf_gamma_factor'])  # type: ignore[arg-type]
            details['gamma_factor'] = factor
            details['gamma_opt'] = d.gamma / factor
        return ContinuousDesign(name=name, controller=d.controller, order=d.order, variant=structure,
                                gamma=d.gamma, h2_norm=d.h2_norm, closed_loop_poles=d.closed_loop_poles,
                                details=details)
    return design


register_law(LawSpec('pid', 'PID-based: G(0)^-1 decoupler + SIMC series PID with derivative filter (eq. 10)',
                     _pid, paper_row='pid'))
register_law(LawSpec('h2', 'mixed-sensitivity H2, per axis on the decoupled plant (4th order per axis)',
                     _mixsyn_factory('h2', 'per-axis'), paper_row='h2'))
register_law(LawSpec('hinf', 'mixed-sensitivity H-infinity, per axis on the decoupled plant (4th order per axis)',
                     _mixsyn_factory('hinf', 'per-axis'), paper_row='hinf'))
register_law(LawSpec('h2_mimo', 'mixed-sensitivity H2, full 3x3 design (12 states)',
                     _mixsyn_factory('h2', 'mimo'), paper_row='h2'))
register_law(LawSpec('hinf_mimo', 'mixed-sensitivity H-infinity, full 3x3 design (12 states)',
                     _mixsyn_factory('hinf', 'mimo'), paper_row='hinf'))


def _params_key(params: PlantParameters) -> tuple:
    return (params.mass_kg, params.damping_n_s_per_m, params.stiffness_n_per_m, params.force_per_volt_n_per_v,
            params.output_matrix.tobytes())


def _merged_options(options: Mapping[str, object]) -> dict[str, object]:
    unknown = set(options) - set(DEFAULT_OPTIONS)
    if unknown:
        raise SynthesisError(f'unknown design option(s) {sorted(unknown)}; known: {sorted(DEFAULT_OPTIONS)}')
    merged = dict(DEFAULT_OPTIONS)
    merged.update(options)
    return merged


_CONTINUOUS_CACHE: dict[tuple, ContinuousDesign] = {}
_DISCRETE_CACHE: dict[tuple, DiscreteLaw] = {}


def continuous_design(name: str, *, params: PlantParameters | None = None, **options: object) -> ContinuousDesign:
    """The continuous design of one registered law (cached in memory by name, plant and options)."""
    if name not in LAW_REGISTRY:
        raise SynthesisError(f'unknown control law {name!r}; known: {sorted(LAW_REGISTRY)}')
    p = params if params is not None else PlantParameters()
    merged = _merged_options(options)
    key = (name, _params_key(p), tuple(sorted(merged.items())))
    if key not in _CONTINUOUS_CACHE:
        _CONTINUOUS_CACHE[key] = LAW_REGISTRY[name].design(p, merged)
    return _CONTINUOUS_CACHE[key]


def design_laws(*, loop_rate_hz: float = 1000.0, params: PlantParameters | None = None,
                names: tuple[str, ...] | None = None, **options: object) -> dict[str, DiscreteLaw]:
    """Design and discretise the laws at ``loop_rate_hz`` (default: every registered law).

    Parameters
    ----------
    loop_rate_hz : float, keyword-only
        Loop rate (Hz); the laws are ZOH-discretised at ``1/loop_rate_hz``.
    params : PlantParameters, optional, keyword-only
        Design plant (default nominal).
    names : tuple of str, optional, keyword-only
        Subset of the registry to build.
    **options
        ``tau_c_s``, ``derivative_filter_n``, ``integral_rule`` (PID), ``tracking_time_s`` (anti-windup, all laws).

    Returns
    -------
    dict of str to DiscreteLaw
        At least 'pid', 'h2', 'hinf'. ``law.info`` holds order, variant, gamma, h2_norm and details.

    Raises
    ------
    SynthesisError
        On an unknown law or option, a non-positive rate, or a failed synthesis.
    """
    if not (np.isfinite(loop_rate_hz) and loop_rate_hz > 0):
        raise SynthesisError(f'loop_rate_hz must be finite and > 0, got {loop_rate_hz!r}')
    p = params if params is not None else PlantParameters()
    merged = _merged_options(options)
    chosen = tuple(LAW_REGISTRY) if names is None else names
    laws: dict[str, DiscreteLaw] = {}
    for name in chosen:
        key = (name, float(loop_rate_hz), _params_key(p), tuple(sorted(merged.items())))
        if key not in _DISCRETE_CACHE:
            cd = continuous_design(name, params=p, **options)
            info = {'order': cd.order, 'variant': cd.variant, 'gamma': cd.gamma, 'h2_norm': cd.h2_norm,
                    'details': dict(cd.details), 'discretisation': 'zoh', 'loop_rate_hz': float(loop_rate_hz)}
            _DISCRETE_CACHE[key] = discretise(cd.controller, name=name, dt_s=1.0 / float(loop_rate_hz), info=info,
                                              tracking_time_s=float(merged['tracking_time_s']))  # type: ignore[arg-type]
        laws[name] = _DISCRETE_CACHE[key]
    return laws
