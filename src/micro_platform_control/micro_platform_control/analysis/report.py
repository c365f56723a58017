"""Analysis reports: the ``analyze --json`` object (SPEC section 5) and a Table II-style text comparison.

The Index of each bag (paper eq. 12) is computed over the first step of each axis; its key in ``index`` is
the bag's controller (from our run metadata) when that is known and unique among the bags, else the bag
label. An Index that cannot be computed (an axis without a step, or a first step that never settles, which
makes eq. 12 infinite and JSON has no infinity) is left out of ``index``, with a warning on stderr.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from micro_platform_control.analysis.run import RunData
from micro_platform_control.analysis.steps import StepResult, measure_steps, run_index
from micro_platform_control.experiments import AXES

__all__ = ['BagAnalysis', 'analyse_run', 'analysis_json', 'format_text', 'index_keys']


@dataclass
class BagAnalysis:
    """One bag's run, its measured steps and Index."""

    run: RunData
    results: list[StepResult]
    index: float | None
    index_note: str | None
    warnings: list[str] = field(default_factory=list)


def analyse_run(run: RunData, *, band: float = 0.02) -> BagAnalysis:
    """Measure every step of a run and its Index (first step per axis)."""
    results = measure_steps(run, band=band)
    index, note = run_index(results)
    warnings = list(run.warnings)
    if not results:
        warnings.append(f'{run.bag}: no step found in {run.namespace}/pose_cmd')
    for r in results:
        if r.metrics is None:
            warnings.append(f'{run.bag}: step on {r.step.axis_name} at t={r.step.t_cmd_s:.6f} s not measured: '
                            f'{r.note}')
    if note:
        warnings.append(f'{run.bag}: {note}')
    return BagAnalysis(run, results, index, note, warnings)


def index_keys(analyses: list[BagAnalysis]) -> list[str]:
    """Key of each bag in ``index``: its controller if known and unique, else its label (made unique)."""
    controllers = [a.run.controller for a in analyses]
    keys: list[str] = []
    for a in analyses:
        c = a.run.controller
        key = c if (c is not None and controllers.count(c) == 1) else a.run.bag
        base, n = key, 2
        while key in keys:
            key, n = f'{base}#{n}', n + 1
        keys.append(key)
    return keys


def _finite_or_none(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def analysis_json(analyses: list[BagAnalysis]) -> dict[str, Any]:
    """The SPEC section 5 object, exactly its keys (the Index rule is in the module docstring)."""
    steps = []
    for a in analyses:
        for r in a.results:
            if r.metrics is None:
                continue
            m = r.metrics
            steps.append({
                'bag': a.run.bag, 'controller': a.run.controller, 'axis': r.step.axis_name,
                't_cmd_s': m.t_cmd_s, 'step_size': m.step_size, 'overshoot_pct': m.overshoot_pct,
                'settling_time_s': _finite_or_none(m.settling_time_s), 'rise_time_s': _finite_or_none(m.rise_time_s),
                'steady_state_error': m.steady_state_error,
            })
    index: dict[str, float] = {}
    for key, a in zip(index_keys(analyses), analyses):
        if a.index is not None:
            index[key] = a.index
    # the real-time inner loop's timing (SPEC section 5): of the first bag that recorded it, else null
    realtime = next((dict(a.run.realtime) for a in analyses if a.run.realtime is not None), None)
    if realtime is not None:
        realtime = {k: realtime[k] for k in ('rate_hz', 'samples', 'deadline_misses', 'period_jitter_p99_s')}
    return {'steps': steps, 'index': index, 'realtime': realtime}


def _fmt(v: float | None, spec: str) -> str:
    return '-' if v is None else format(v, spec)


def format_text(analyses: list[BagAnalysis], *, band: float) -> str:
    """Every step, then a Table II-style comparison (overshoot %, settling s, Index) per bag."""
    lines = [f'steps (settling band {band:g} x |step|; times from the command):',
             f'{"bag":<20} {"ctrl":<6} {"axis":<5} {"t_cmd s":>10} {"step":>11} {"OS %":>8} {"Ts s":>8} '
             f'{"Tr s":>8} {"ss error":>11}']
    for a in analyses:
        for r in a.results:
            if r.metrics is None:
                continue
            m = r.metrics
            lines.append(f'{a.run.bag[:20]:<20} {str(a.run.controller or "-")[:6]:<6} {r.step.axis_name:<5} '
                         f'{m.t_cmd_s:>10.4f} {m.step_size:>11.4g} {m.overshoot_pct:>8.3f} '
                         f'{_fmt(m.settling_time_s, ">8.4f")} {_fmt(m.rise_time_s, ">8.4f")} '
                         f'{m.steady_state_error:>11.3g}')
    lines.append('')
    lines.append('Table II style (first step per axis):')
    lines.append(f'{"":<20} {"Overshoot (%)":^26} {"Settling time (s)":^26} {"Index":>7}')
    lines.append(f'{"run":<20} ' + ' '.join(f'{ax:>8}' for ax in AXES) + '  '
                 + ' '.join(f'{ax:>8}' for ax in AXES) + f' {"":>7}')
    for key, a in zip(index_keys(analyses), analyses):
        first: dict[int, StepResult] = {}
        for r in a.results:
            if r.metrics is not None and r.step.axis not in first:
                first[r.step.axis] = r
        os_cells = [_fmt(first[i].metrics.overshoot_pct if i in first else None, '8.3f') for i in range(3)]
        st_cells = [_fmt(first[i].metrics.settling_time_s if i in first else None, '8.4f') for i in range(3)]
        lines.append(f'{key[:20]:<20} ' + ' '.join(f'{c:>8}' for c in os_cells) + '  '
                     + ' '.join(f'{c:>8}' for c in st_cells) + f' {_fmt(a.index, "7.3f"):>7}')
    return '\n'.join(lines)
