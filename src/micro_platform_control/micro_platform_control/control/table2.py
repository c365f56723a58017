"""The paper's step experiment in simulation and Table II beside ours.

For every registered law (:data:`laws.LAW_REGISTRY`): design at the loop rate, run the paper's
steps (:func:`experiments.paper_steps`: 1 um x, 1 um y, 0.002 deg alpha; single-axis by default)
through :class:`runtime.RuntimeController` and :class:`simulation.PlantSimulator` with
:func:`closed_loop.simulate`, and measure every step with :func:`metrics.step_metrics` (SPEC
section 5) and :func:`metrics.paper_index`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from micro_platform_control.control.closed_loop import ClosedLoopResult, SampledPlant, simulate
from micro_platform_control.control.laws import (
    LAW_REGISTRY,
    PAPER_LAWS,
    available_laws,
    design_laws,
    merged_options,
)
from micro_platform_control.control.robustness import (
    discrete_closed_loop_matrix,
    loop_margins,
    spectral_radius,
)
from micro_platform_control.control.runtime import DiscreteLaw, RuntimeController
from micro_platform_control.experiments import AXES, StepSchedule, paper_steps
from micro_platform_control.metrics import StepMetrics, paper_index, step_metrics
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import PlantSimulator

__all__ = [
    'PAPER_TABLE2',
    'DEFAULT_TABLE_RATE_HZ',
    'LawRun',
    'schedule_steps',
    'run_law',
    'table2',
    'robustness_table',
]

#: Loop rate of our Table II (Hz). The paper does not state its sample time; its PID (tau_c = 0.6
#: ms, loop crossover ~1500 rad/s) is unstable at 1 kHz and needs a rate of a few kHz; a DS1103
#: runs 10 kHz loops.
DEFAULT_TABLE_RATE_HZ = 10000.0

#: Table II as printed: overshoot (%) and settling time (s) for x, y, alpha, and the Index.
PAPER_TABLE2: dict[str, dict[str, object]] = {
    'pid': {
        'overshoot_pct': [20.27, 19.30, 15.27],
        'settling_time_s': [0.016, 0.016, 0.014],
        'index': 1.289,
    },
    'h2': {
        'overshoot_pct': [0.785, 1.167, 1.915],
        'settling_time_s': [0.022, 0.026, 0.048],
        'index': 0.852,
    },
    'hinf': {
        'overshoot_pct': [3.859, 2.354, 5.600],
        'settling_time_s': [0.015, 0.018, 0.011],
        'index': 0.555,
    },
}


def schedule_steps(schedule: StepSchedule) -> list[tuple[int, float, float, float, float]]:
    """Every step of a schedule: (axis, t_cmd_s, initial, target, window_end_s), SPEC section 5
    windows."""
    steps = []
    previous = np.asarray(schedule.initial_pose, dtype=float)
    times = [c.t_s for c in schedule.commands] + [schedule.duration_s]
    for j, cmd in enumerate(schedule.commands):
        pose = np.asarray(cmd.pose, dtype=float)
        for axis in range(3):
            if pose[axis] != previous[axis]:
                steps.append(
                    (axis, cmd.t_s, float(previous[axis]), float(pose[axis]), times[j + 1])
                )
        previous = pose
    return steps


@dataclass(frozen=True)
class LawRun:
    """One law through the step experiment: the run, metrics per axis, index, stability."""

    name: str
    result: ClosedLoopResult
    metrics: dict[str, StepMetrics]
    index: float
    spectral_radius: float

    @property
    def stable(self) -> bool:
        """True if the sampled nominal loop is stable (spectral radius < 1)."""
        return self.spectral_radius < 1.0


def run_law(
    name: str,
    laws: Mapping,
    *,
    schedule: StepSchedule,
    params: PlantParameters,
    band: float = 0.02,
    sim_params: PlantParameters | None = None,
    extra_delay_samples: int = 0,
    measure: Callable[[SampledPlant], SampledPlant] | None = None,
) -> LawRun:
    """Simulate one law on ``sim_params`` (default: the design plant) and measure its steps;
    ``measure`` wraps the simulated plant in what the loop reads of it (e.g. quantised scales,
    :class:`~micro_platform_control.realtime.session.QuantisedScales`)."""
    law = laws[name]
    plant = sim_params if sim_params is not None else params
    controller = RuntimeController(laws, active=name)
    sim: SampledPlant = PlantSimulator(dt_s=law.dt_s, params=plant)
    if measure is not None:
        sim = measure(sim)
    result = simulate(
        schedule,
        controller=controller,
        simulator=sim,
        dt_s=law.dt_s,
        extra_delay_samples=extra_delay_samples,
    )
    metrics: dict[str, StepMetrics] = {}
    t = result.times_s
    for axis, t_cmd, initial, target, t_end in schedule_steps(schedule):
        window = (t >= t_cmd - 1e-9 * law.dt_s) & (t < t_end - 1e-9 * law.dt_s)
        metrics[AXES[axis]] = step_metrics(
            t[window],
            result.outputs[window, axis],
            t_cmd_s=t_cmd,
            initial=initial,
            target=target,
            band=band,
        )
    if all(a in metrics for a in AXES):
        index = paper_index(
            [metrics[a].overshoot_pct for a in AXES], [metrics[a].settling_time_s for a in AXES]
        )
    else:
        index = math.inf
    radius = spectral_radius(
        discrete_closed_loop_matrix(law, plant, delay_samples=extra_delay_samples)
    )
    return LawRun(name=name, result=result, metrics=metrics, index=index, spectral_radius=radius)


def feedback_part(law: DiscreteLaw) -> DiscreteLaw:
    """The feedback law ``e -> u`` of a two-degree-of-freedom law (its last states), else the law
    itself.

    The reference register of :func:`two_dof.two_dof_law` is driven by ``r`` only, so from ``e`` it
    stays at zero and the transfer ``e -> u`` is that of the feedback states alone: the same
    margins, on a system tens of times smaller (the 10 kHz ``robust`` law has 423 states, its
    feedback 6).
    """
    details = law.info.get('details')
    register = details.get('register_states', 0) if isinstance(details, Mapping) else 0
    if not isinstance(register, int):
        register = 0
    if not law.has_reference_path or register <= 0:
        return law
    return DiscreteLaw(
        name=law.name,
        a=law.a[register:, register:],
        b=law.b[register:],
        c=law.c[:, register:],
        d=law.d,
        dt_s=law.dt_s,
        info=law.info,
    )


def _finite_or_none(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def table2(
    *,
    loop_rate_hz: float = DEFAULT_TABLE_RATE_HZ,
    simultaneous: bool = False,
    band: float = 0.02,
    names: Sequence[str] | None = None,
    params: PlantParameters | None = None,
    hold_s: float = 0.15,
    with_limit: bool = True,
    delay_samples: int | None = None,
    **options: object,
) -> tuple[dict, dict[str, LawRun]]:
    """Table II: the paper's rows and ours (SPEC section 5 ``table2 --json`` object) plus the runs.

    Every law is run with the computation delay it is designed for
    (:meth:`LawSpec.design_delay_samples`: 0 for the paper's laws, 1 for ``pid_d1``, ``h2_d1``,
    ``hinf_d1``, ``fast``, ``robust``), or with ``delay_samples`` for all of them when given
    (``table2 --delay-samples 1``: the paper's laws as they behave in real time). Each row also has
    ``delay_samples`` and the loop's balanced ``disk_margin`` with that delay
    (:func:`robustness.loop_margins`; null if that loop is unstable). With ``with_limit`` two
    ``limit`` rows bound every law from below (:func:`limit_rows`).

    Returns
    -------
    (table, runs)
        ``table`` is JSON-ready; a non-finite overshoot, settling time or index is ``null``.
    """
    p = params if params is not None else PlantParameters()
    chosen = list(names) if names is not None else list(available_laws(loop_rate_hz))
    laws = design_laws(loop_rate_hz=loop_rate_hz, params=p, names=tuple(chosen), **options)
    schedule = paper_steps(simultaneous=simultaneous, hold_s=hold_s)
    rows: list[dict[str, object]] = []
    for name in PAPER_LAWS:
        ref = PAPER_TABLE2[name]
        rows.append(
            {
                'controller': name,
                'source': 'paper',
                'variant': 'Table II',
                'overshoot_pct': ref['overshoot_pct'],
                'settling_time_s': ref['settling_time_s'],
                'index': ref['index'],
                'stable': None,
                'order': 4 if name != 'pid' else None,
                'delay_samples': None,
                'disk_margin': None,
            }
        )
    merged = merged_options(options)
    runs: dict[str, LawRun] = {}
    delays = {
        name: (
            LAW_REGISTRY[name].design_delay_samples(merged)
            if delay_samples is None
            else int(delay_samples)
        )
        for name in chosen
    }
    for name in chosen:
        delay = delays[name]
        run = run_law(
            name, laws, schedule=schedule, params=p, band=band, extra_delay_samples=delay
        )
        runs[name] = run
        info = laws[name].info
        row_controller = LAW_REGISTRY[name].paper_row or name
        disk = (
            float(
                loop_margins(
                    feedback_part(laws[name]), p, delay_samples=delay, n_points=800
                ).disk_margin
            )
            if run.stable
            else None
        )
        rows.append(
            {
                'controller': row_controller,
                'source': 'ours',
                'variant': f"{name}: {info['variant']}, {loop_rate_hz:g} Hz",
                'overshoot_pct': [_finite_or_none(run.metrics[a].overshoot_pct) for a in AXES],
                'settling_time_s': [_finite_or_none(run.metrics[a].settling_time_s) for a in AXES],
                'index': _finite_or_none(run.index),
                'stable': bool(run.stable),
                'order': info['order'] if isinstance(info['order'], int) else None,
                'delay_samples': int(delay),
                'disk_margin': disk,
            }
        )
    if with_limit:
        rows.extend(
            limit_rows(
                loop_rate_hz=loop_rate_hz,
                params=p,
                band=band,
                delay_samples=int(merged['ff_delay_samples']),
                substeps=int(merged['ff_substeps']),
            )
        )
    assumptions = {
        'loop_rate_hz': float(loop_rate_hz),
        'band': float(band),
        'steps': 'simultaneous' if simultaneous else 'single-axis',
        'step_sizes': '1e-6 m (x), 1e-6 m (y), 0.002 deg = 3.49e-5 rad (alpha)',
        'hold_s': float(hold_s),
        'plant': 'eq. (9) nominal (wn = %.2f rad/s, zeta = %.4f), exact ZOH, no non-idealities'
        % (p.natural_frequency_rad_s, p.damping_ratio),
        'computation_delay_samples': delays,
        'delay_samples_override': None if delay_samples is None else int(delay_samples),
        'discretisation': 'zoh (step invariant) of every continuous law',
        'voltage': 'bias 5 V, saturation 0..10 V, back-calculation anti-windup',
        'pid': 'SIMC series PID, tau1 = tau2 = 1/wn, theta = 0, tau_c = %g s, tau_I = tau1, '
        'derivative filter '
        'tau_D/N with N = %g' % (merged['tau_c_s'], merged['derivative_filter_n']),
        'mixsyn': 'per-axis on G G(0)^-1 (Table II rows h2, hinf; 4th order per axis) and full '
        '3x3 (h2_mimo, '
        'hinf_mimo; 12th order); W_p pole at -0.01 kept; H2 with the W_p feedthrough dropped (D11 '
        '= 0)',
        'hinf_gamma_factor': float(merged['hinf_gamma_factor']),
        'tracking_time_s': float(merged['tracking_time_s']),
        'derivative_filter_n': float(merged['derivative_filter_n']),
        'tau_c_s': float(merged['tau_c_s']),
    }
    return {'assumptions': assumptions, 'rows': rows}, runs


def robustness_table(
    *,
    loop_rate_hz: float = DEFAULT_TABLE_RATE_HZ,
    params: PlantParameters | None = None,
    names: Sequence[str] | None = None,
    band: float = 0.02,
    factor: float = 0.3,
    **options: object,
) -> list[dict[str, object]]:
    """Margins, and stability + Index under +/- ``factor`` on wn and zeta and one extra sample of
    delay.

    The laws are designed on the nominal plant; the simulated plant is ``params.scaled(...)``
    (``keep='numerator'``: eq. (9)'s numerators fixed, so the DC gain moves with 1/wn^2).
    """
    p = params if params is not None else PlantParameters()
    chosen = list(names) if names is not None else list(available_laws(loop_rate_hz))
    laws = design_laws(loop_rate_hz=loop_rate_hz, params=p, names=tuple(chosen), **options)
    schedule = paper_steps()
    cases: list[tuple[str, PlantParameters, int]] = [('nominal', p, 0)]
    for label, wn_factor, zeta_factor in (
        (f'wn x{1 + factor:g}', 1 + factor, 1.0),
        (f'wn x{1 - factor:g}', 1 - factor, 1.0),
        (f'zeta x{1 + factor:g}', 1.0, 1 + factor),
        (f'zeta x{1 - factor:g}', 1.0, 1 - factor),
    ):
        cases.append((label, p.scaled(frequency_factor=wn_factor, damping_factor=zeta_factor), 0))
    cases.append(('+1 sample delay', p, 1))
    out = []
    for name in chosen:
        entry: dict[str, object] = {'controller': name}
        margins = loop_margins(laws[name], p)
        entry['margins'] = margins.as_dict()
        results = {}
        for label, plant, delay in cases:
            run = run_law(
                name,
                laws,
                schedule=schedule,
                params=p,
                sim_params=plant,
                band=band,
                extra_delay_samples=delay,
            )
            results[label] = {
                'stable': bool(run.stable),
                'spectral_radius': run.spectral_radius,
                'overshoot_pct': [_finite_or_none(run.metrics[a].overshoot_pct) for a in AXES],
                'settling_time_s': [_finite_or_none(run.metrics[a].settling_time_s) for a in AXES],
                'index': _finite_or_none(run.index),
            }
        entry['cases'] = results
        out.append(entry)
    return out


def limit_rows(
    *, loop_rate_hz: float, params: PlantParameters, band: float, delay_samples: int, substeps: int
) -> list[dict[str, object]]:
    """The physical limit as table rows (:mod:`.limit`): minimum settling under the 0..10 V bound.

    * ``limit`` at the loop rate with the two-DOF laws' computation delay, the band also held
      between samples (``substeps``): no causal law on this grid and delay settles sooner;
    * ``limit`` of the continuous plant (0.05 ms grid, no delay, samples only): the physics alone.

    Overshoot is reported as 0 (it is free in the bound), so ``index`` is a lower bound of eq.
    (12).
    """
    from micro_platform_control.control.limit import settling_limit

    rows: list[dict[str, object]] = []
    dt_s = 1.0 / loop_rate_hz
    # (variant, grid dt_s, delay_samples, substeps, max_settle_s)
    cases = [
        (
            f'minimum-time bound at {loop_rate_hz:g} Hz, delay {delay_samples}, band held between '
            'samples',
            dt_s,
            delay_samples,
            substeps,
            max(6e-3, 8 * dt_s),
        ),
        ('minimum-time bound of the continuous plant (0.05 ms grid, no delay)', 5e-5, 0, 1, 2e-3),
    ]
    for variant, grid_dt_s, delay, steps, max_settle_s in cases:
        lim = settling_limit(
            band=band,
            params=params,
            dt_s=grid_dt_s,
            delay_samples=delay,
            substeps=steps,
            max_settle_s=max_settle_s,
        )
        rows.append(
            {
                'controller': 'limit',
                'source': 'ours',
                'variant': variant,
                'overshoot_pct': [0.0, 0.0, 0.0],
                'settling_time_s': [float(v) for v in lim.settling_time_s],
                'index': float(lim.index_lower_bound),
                'stable': None,
                'order': None,
                'delay_samples': int(delay),
                'disk_margin': None,
            }
        )
    return rows


def grid_table(
    *,
    loop_rate_hz: float = DEFAULT_TABLE_RATE_HZ,
    names: Sequence[str] | None = None,
    band: float = 0.02,
    hold_s: float = 0.06,
    **options: object,
) -> list[dict[str, object]]:
    """The robustness report: per law, the Index on each of the 18 grid plants and stability on the
    128.

    Every law is designed on the nominal plant and run on each perturbed plant with the computation
    delay it is designed for (:meth:`LawSpec.design_delay_samples`; 1 for fast/robust, 0 for the
    paper's laws); stability on the per-leg corners is checked with one and two samples of delay.
    """
    from micro_platform_control.control.uncertainty import (
        closed_loop_radius,
        per_leg_corners,
        perturbation_grid,
    )

    p = PlantParameters()
    merged = merged_options(options)
    chosen = list(names) if names is not None else list(available_laws(loop_rate_hz))
    laws = design_laws(loop_rate_hz=loop_rate_hz, params=p, names=tuple(chosen), **options)
    grid = perturbation_grid(p)
    corners = per_leg_corners(p)
    schedule = paper_steps(hold_s=hold_s)
    out = []
    for name in chosen:
        delay = LAW_REGISTRY[name].design_delay_samples(merged)
        indices = {}
        for plant in grid:
            run = run_law(
                name,
                laws,
                schedule=schedule,
                params=p,
                sim_params=plant.params,
                band=band,
                extra_delay_samples=delay,
            )
            indices[plant.label] = _finite_or_none(run.index)
        radii = {
            d: max(closed_loop_radius(laws[name], c, delay_samples=d) for c in corners)
            for d in (1, 2)
        }
        finite = [v for v in indices.values() if v is not None]
        out.append(
            {
                'controller': name,
                'loop_rate_hz': float(loop_rate_hz),
                'evaluation_delay_samples': delay,
                'worst_index': max(finite) if len(finite) == len(indices) else None,
                'indices': indices,
                'stable_128_delay_1': bool(radii[1] < 1.0),
                'stable_128_delay_2': bool(radii[2] < 1.0),
                'max_spectral_radius_128': {str(d): float(r) for d, r in radii.items()},
            }
        )
    return out
