"""Analysis reports: the ``analyze --json`` object (SPEC section 5) and a Table II-style text
comparison.

The Index of each bag (paper eq. 12) is computed over the first step of each axis; its key in
``index`` is the bag's controller (from our run metadata) when that is known and unique among the
bags, else the bag label. An Index that cannot be computed (an axis without a step, or a first step
that never settles, which makes eq. 12 infinite and JSON has no infinity) is left out of ``index``,
with a warning on stderr.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from micro_platform_control.analysis.moves import DEFAULT_MOVE_BAND, MoveMetrics, measure_moves
from micro_platform_control.analysis.run import RunData
from micro_platform_control.analysis.steps import StepResult, measure_steps, run_index
from micro_platform_control.experiments import AXES
from micro_platform_control.metrics import StepMetrics

__all__ = [
    'BagAnalysis',
    'analyse_run',
    'analysis_json',
    'format_text',
    'format_moves',
    'index_keys',
]


@dataclass
class BagAnalysis:
    """One bag's run, its measured steps and Index."""

    run: RunData
    results: list[StepResult]
    index: float | None
    index_note: str | None
    warnings: list[str] = field(default_factory=list)
    moves: list[MoveMetrics] = field(default_factory=list)


def analyse_run(
    run: RunData, *, band: float = 0.02, move_band: tuple[float, float, float] = DEFAULT_MOVE_BAND
) -> BagAnalysis:
    """Measure every step of a run and its Index (first step per axis), and every dual-stage
    move."""
    results = measure_steps(run, band=band)
    moves, move_warnings = measure_moves(run, band=move_band)
    index, note = run_index(results) if (results or not moves) else (None, None)
    warnings = list(run.warnings) + move_warnings
    if not results and not moves:
        warnings.append(f'{run.bag}: no step found in {run.namespace}/pose_cmd')
    for r in results:
        if r.metrics is None:
            warnings.append(
                f'{run.bag}: step on {r.step.axis_name} at t={r.step.t_cmd_s:.6f} s not measured: '
                f'{r.note}'
            )
    if note:
        warnings.append(f'{run.bag}: {note}')
    return BagAnalysis(run, results, index, note, warnings, moves)


def index_keys(analyses: list[BagAnalysis]) -> list[str]:
    """Key of each bag in ``index``: its controller if known and unique, else its label (made
    unique)."""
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
            steps.append(
                {
                    'bag': a.run.bag,
                    'controller': a.run.controller,
                    'axis': r.step.axis_name,
                    't_cmd_s': m.t_cmd_s,
                    'step_size': m.step_size,
                    'overshoot_pct': m.overshoot_pct,
                    'settling_time_s': _finite_or_none(m.settling_time_s),
                    'rise_time_s': _finite_or_none(m.rise_time_s),
                    'steady_state_error': m.steady_state_error,
                }
            )
    index: dict[str, float] = {}
    for key, a in zip(index_keys(analyses), analyses):
        if a.index is not None:
            index[key] = a.index
    # the real-time inner loop's timing (SPEC section 5): of the first bag that recorded it, else
    # null
    realtime = next((dict(a.run.realtime) for a in analyses if a.run.realtime is not None), None)
    if realtime is not None:
        realtime = {
            k: realtime[k]
            for k in ('rate_hz', 'samples', 'deadline_misses', 'period_jitter_p99_s')
        }
    moves = [
        {
            'bag': a.run.bag,
            't_cmd_s': m.t_cmd_s,
            'target': list(m.target),
            'distance': list(m.distance),
            'final_error': list(m.final_error),
            'settle_time_s': m.settle_time_s,
            'fine_stroke_peak': m.fine_stroke_peak,
        }
        for a in analyses
        for m in a.moves
    ]
    return {'steps': steps, 'index': index, 'moves': moves, 'realtime': realtime}


def _fmt(v: float | None, spec: str) -> str:
    return '-' if v is None else format(v, spec)


def format_moves(
    analyses: list[BagAnalysis], *, move_band: tuple[float, float, float]
) -> list[str]:
    """The moves table (mm, deg, nm, urad: the units of the band), or nothing when no bag has
    moves."""
    rows = [(a.run.bag, m) for a in analyses for m in a.moves]
    if not rows:
        return []
    lines = [
        '',
        f'moves (band {move_band[0] * 1e9:g} nm, {move_band[1] * 1e9:g} nm, '
        f'{move_band[2] * 1e6:g} urad; '
        'times from the command):',
        f'{"bag":<20} {"t_cmd s":>9} {"dx mm":>8} {"dy mm":>8} {"da deg":>8} {"ex nm":>8} '
        f'{"ey nm":>8} '
        f'{"ea urad":>8} {"settle s":>9} {"stroke":>7}',
    ]
    for bag, m in rows:
        d, e = m.distance, m.final_error
        lines.append(
            f'{bag[:20]:<20} {m.t_cmd_s:>9.4f} {d[0] * 1e3:>8.4f} {d[1] * 1e3:>8.4f} '
            f'{math.degrees(d[2]):>8.3f} '
            f'{e[0] * 1e9:>8.2f} {e[1] * 1e9:>8.2f} {e[2] * 1e6:>8.3f} '
            f'{_fmt(m.settle_time_s, ">9.4f")} '
            f'{_fmt(m.fine_stroke_peak, ">7.3f")}'
        )
    return lines


def format_text(
    analyses: list[BagAnalysis],
    *,
    band: float,
    move_band: tuple[float, float, float] = DEFAULT_MOVE_BAND,
) -> str:
    """Every step, then a Table II-style comparison (overshoot %, settling s, Index) per bag, then
    the moves."""
    lines = [
        f'steps (settling band {band:g} x |step|; times from the command):',
        f'{"bag":<20} {"ctrl":<6} {"axis":<5} {"t_cmd s":>10} {"step":>11} {"OS %":>8} '
        f'{"Ts s":>8} '
        f'{"Tr s":>8} {"ss error":>11}',
    ]
    for a in analyses:
        for r in a.results:
            if r.metrics is None:
                continue
            m = r.metrics
            lines.append(
                f'{a.run.bag[:20]:<20} {str(a.run.controller or "-")[:6]:<6} '
                f'{r.step.axis_name:<5} '
                f'{m.t_cmd_s:>10.4f} {m.step_size:>11.4g} {m.overshoot_pct:>8.3f} '
                f'{_fmt(m.settling_time_s, ">8.4f")} {_fmt(m.rise_time_s, ">8.4f")} '
                f'{m.steady_state_error:>11.3g}'
            )
    lines.append('')
    lines.append('Table II style (first step per axis):')
    lines.append(f'{"":<20} {"Overshoot (%)":^26} {"Settling time (s)":^26} {"Index":>7}')
    lines.append(
        f'{"run":<20} '
        + ' '.join(f'{ax:>8}' for ax in AXES)
        + '  '
        + ' '.join(f'{ax:>8}' for ax in AXES)
        + f' {"":>7}'
    )
    for key, a in zip(index_keys(analyses), analyses):
        first: dict[int, StepMetrics] = {}
        for r in a.results:
            if r.metrics is not None and r.step.axis not in first:
                first[r.step.axis] = r.metrics
        os_cells = [_fmt(first[i].overshoot_pct if i in first else None, '8.3f') for i in range(3)]
        st_cells = [
            _fmt(first[i].settling_time_s if i in first else None, '8.4f') for i in range(3)
        ]
        lines.append(
            f'{key[:20]:<20} '
            + ' '.join(f'{c:>8}' for c in os_cells)
            + '  '
            + ' '.join(f'{c:>8}' for c in st_cells)
            + f' {_fmt(a.index, "7.3f"):>7}'
        )
    lines.extend(format_moves(analyses, move_band=move_band))
    return '\n'.join(lines)
