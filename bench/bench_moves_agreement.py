"""The seeded move schedule three ways, compared move by move: HIL, the simulator graph, offline.

1. ``offline``: :func:`micro_platform_control.dual_stage_sim.run_moves` on
   ``move_schedule(N, seed)`` with the graph's settings (coarse non-idealities on, the fine stage
   without hysteresis or scale noise as the graph's simulator, 0.3 s settle window), law hinf at
   1 kHz;
2. ``sim``: ``micro-platform run --experiment moves --moves N --seed S --out SIM`` (lockstep
   simulator graph);
3. ``hil``: ``micro-platform run --hardware emulator --experiment moves --clock lockstep --moves N
   --seed S --out HIL`` (emulator with its coarse drives, bridge over UDP 127.0.0.1).

A bag directory that already holds a bag is analysed as it is (so a long HIL run can be made once
and compared again); otherwise the run is made here and its wall time printed. Each bag's move
table is :func:`micro_platform_control.analysis.move_agreement.move_table_from_run` (the figures of
``micro-platform analyze`` plus the saturated samples per move); the pairs hil - sim,
hil - offline and sim - offline go through
:func:`~micro_platform_control.analysis.move_agreement.compare_move_tables` with the tolerance of
the emulator's 5 nm scale counts (``emulator_tolerance``; docs/dual_stage.md section 8).

Usage::

    nice -n 5 .venv/bin/python bench/bench_moves_agreement.py --moves 50 --seed 0 \\
        --sim /tmp/moves50/sim --hil /tmp/moves50/hil [--json]

Each run's own figures (min / median / max over the moves) include the move-and-settle time over
the coarse stage's minimum-time trajectory plus the fine settling time (both from the offline run:
the plan's duration at the planner limits, and the law's settling on the paper's steps), and the
moves within 1.2 x that bound. Exit status 0 if every pair agrees on every move and every run ends
every move inside the band and the time bound with 0 saturated samples, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import _sources  # noqa: E402, F401  (first: the sources on the path)

import numpy as np  # noqa: E402

from micro_platform_control.analysis.move_agreement import (  # noqa: E402
    MoveAgreement,
    MoveRow,
    compare_move_tables,
    move_table_from_run,
)
from micro_platform_control.analysis.moves import DEFAULT_MOVE_BAND  # noqa: E402

CLI = [
    sys.executable,
    '-c',
    'import sys; from micro_platform_control.cli import main; sys.exit(main(sys.argv[1:]))',
]


def has_bag(path: Path) -> bool:
    """A bag directory with its metadata (a finished recording)."""
    return (path / 'metadata.yaml').is_file()


def run_graph(kind: str, out: Path, *, moves: int, seed: int, timeout_s: float) -> float:
    """Make the ``sim`` or ``hil`` bag with the CLI; wall time (s). The CLI's report goes to
    stderr."""
    args = ['run', '--experiment', 'moves', '--moves', str(moves), '--seed', str(seed)]
    if kind == 'hil':
        args += ['--hardware', 'emulator', '--clock', 'lockstep']
    args += ['--out', str(out), '--timeout-s', str(timeout_s), '--no-progress']
    print(f'{kind}: micro-platform {" ".join(args)}', file=sys.stderr, flush=True)
    t0 = time.monotonic()
    subprocess.run([*CLI, *args], check=True, timeout=timeout_s + 120.0, stdout=sys.stderr)
    return time.monotonic() - t0


def bag_table(path: Path) -> list[MoveRow]:
    """The move table of a bag (warnings to stderr)."""
    from micro_platform_control.analysis.run import load_run

    rows, warnings = move_table_from_run(load_run(path, need_volts=True, progress=False))
    for w in warnings:
        print(f'warning: {w}', file=sys.stderr)
    return rows


def offline_table(moves: int, seed: int) -> tuple[list[MoveRow], list[float]]:
    """The offline experiment with the graph's settings (module docstring), and per move the
    coarse minimum time plus the fine settling time (s; the time bound is 1.2 x this)."""
    from micro_platform_control.dual_stage_sim import (
        GRAPH_SETTLE_WINDOW_S,
        move_schedule,
        run_moves,
    )

    schedule = move_schedule(moves, seed=seed)
    run = run_moves(
        list(schedule.targets),
        fine_nonideal=False,
        coarse_nonideal=True,
        settle_window_s=GRAPH_SETTLE_WINDOW_S,
    )
    rows = [MoveRow.from_record(m) for m in run.moves]
    return rows, [m.coarse_min_time_s + run.fine_settle_s for m in run.moves]


def run_figures(rows: list[MoveRow], min_plus_fine_s: list[float]) -> dict[str, object]:
    """One run's own figures: |final error| (min / median / max), moves inside the band, settle
    time and its ratio to the coarse minimum time plus the fine settling (``min_plus_fine_s``, per
    move), moves within 1.2 x that, stroke peak, saturated samples."""
    err = np.abs(np.array([r.final_error for r in rows]))
    ratio = [
        (r.settle_time_s if r.settle_time_s is not None else np.inf) / ref
        for r, ref in zip(rows, min_plus_fine_s)
    ]
    band = np.asarray(DEFAULT_MOVE_BAND)
    settle = [r.settle_time_s for r in rows if r.settle_time_s is not None]
    stroke = [r.fine_stroke_peak for r in rows if r.fine_stroke_peak is not None]

    def dist(x: object) -> list[float]:
        a = np.asarray(x, dtype=float)
        return [float(np.min(a)), float(np.median(a)), float(np.max(a))] if a.size else []

    return {
        'moves': len(rows),
        'inside_band': int(np.sum(np.all(err <= band, axis=1))),
        'settled': len(settle),
        'final_error_x_nm': dist(err[:, 0] * 1e9),
        'final_error_y_nm': dist(err[:, 1] * 1e9),
        'final_error_alpha_urad': dist(err[:, 2] * 1e6),
        'settle_time_s': dist(settle),
        'settle_over_min_plus_fine': dist(ratio),
        'within_time_bound': int(np.sum(np.asarray(ratio) <= 1.2)),
        'fine_stroke_peak': dist(stroke),
        'saturated_samples': int(sum(r.saturated_samples for r in rows)),
    }


def per_move_lines(tables: dict[str, list[MoveRow]]) -> list[str]:
    """A markdown table: per move the settle times, the final errors and the stroke peaks."""
    names = list(tables)
    head = (
        '| move | '
        + ' | '.join(f'settle {n} (s)' for n in names)
        + ' | '
        + ' | '.join(f'final error {n} x, y (nm), alpha (urad)' for n in names)
        + ' | '
        + ' | '.join(f'stroke {n}' for n in names)
        + ' | saturated |'
    )
    lines = [head, '|' + '---|' * (2 + 3 * len(names))]
    for i in range(len(tables[names[0]])):
        rows = [tables[n][i] for n in names]
        settle = ' | '.join(
            f'{r.settle_time_s:.3f}' if r.settle_time_s is not None else '-' for r in rows
        )
        errors = ' | '.join(
            f'{r.final_error[0] * 1e9:+.3f}, {r.final_error[1] * 1e9:+.3f}, '
            f'{r.final_error[2] * 1e6:+.3f}'
            for r in rows
        )
        stroke = ' | '.join(
            f'{r.fine_stroke_peak:.3f}' if r.fine_stroke_peak is not None else '-' for r in rows
        )
        sat = '/'.join(str(r.saturated_samples) for r in rows)
        lines.append(f'| {i + 1} | {settle} | {errors} | {stroke} | {sat} |')
    return lines


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--moves', type=int, default=50, help='moves of the schedule (default 50)')
    p.add_argument('--seed', type=int, default=0, help='schedule seed (default 0)')
    p.add_argument('--sim', type=Path, required=True, help='simulator graph bag (made if absent)')
    p.add_argument('--hil', type=Path, required=True, help='HIL bag (made if absent)')
    p.add_argument(
        '--timeout-s', type=float, default=5400.0, help='wall-time limit of each graph run (s)'
    )
    p.add_argument(
        '--first',
        type=int,
        default=None,
        metavar='K',
        help='compare only the first K moves (e.g. those before a run stopped or faulted)',
    )
    p.add_argument('--per-move', action='store_true', help='print the per-move table')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    args = p.parse_args(argv)
    wall: dict[str, float | None] = {}
    for kind, path in (('sim', args.sim), ('hil', args.hil)):
        wall[kind] = None
        if not has_bag(path):
            wall[kind] = run_graph(
                kind, path, moves=args.moves, seed=args.seed, timeout_s=args.timeout_s
            )
    t0 = time.monotonic()
    offline, min_plus_fine = offline_table(args.moves, args.seed)
    tables = {'hil': bag_table(args.hil), 'sim': bag_table(args.sim), 'offline': offline}
    wall['offline_and_analysis'] = time.monotonic() - t0
    compared = args.moves if args.first is None else max(1, min(args.first, args.moves))
    tables = {k: v[:compared] for k, v in tables.items()}
    pairs: dict[str, MoveAgreement] = {
        f'{a}-{b}': compare_move_tables(tables[a], tables[b], labels=(a, b))
        for a, b in (('hil', 'sim'), ('hil', 'offline'), ('sim', 'offline'))
    }
    figures = {k: run_figures(v, min_plus_fine[:compared]) for k, v in tables.items()}
    requirement = all(
        f['inside_band'] == f['moves'] == f['within_time_bound'] == compared
        and f['saturated_samples'] == 0
        for f in figures.values()
    )
    ok = requirement and all(a.ok for a in pairs.values())
    if args.json:
        print(
            json.dumps(
                {
                    'moves': args.moves,
                    'compared': compared,
                    'seed': args.seed,
                    'wall_s': wall,
                    'runs': figures,
                    'differences': {
                        k: {'distribution': a.distribution, 'failures': a.failures}
                        for k, a in pairs.items()
                    },
                    'ok': ok,
                },
                indent=1,
            )
        )
        return 0 if ok else 1
    print(f'{args.moves} moves ({compared} compared), seed {args.seed}; wall time (s): {wall}')
    for name, f in figures.items():
        print(f'{name}: {f}')
    for a in pairs.values():
        print('\n'.join(a.format()))
    if args.per_move:
        print('\n'.join(per_move_lines(tables)))
    print('agree, inside the band and the time bound, 0 saturated: ' + ('yes' if ok else 'NO'))
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
