"""``micro-platform analyze BAG...``: step metrics, the paper's Index and a Table II-style
comparison."""

from __future__ import annotations

import argparse
import math
import sys

from micro_platform_control.cli._json import strict_json
from micro_platform_control.errors import MicroPlatformError

COMMAND = 'analyze'
HELP = 'measure every step in recorded bags: overshoot, settling, rise, steady-state error, Index'
DESCRIPTION = """\
Find every step in pose_cmd (a change of an axis) and measure the response in pose (SPEC section 5):
overshoot, settling time (band x |step|), 10-90 % rise time and steady-state error, per step; the paper's
Index (eq. 12) per bag over the first step of each axis; a Table II-style comparison across bags.
Dual-stage runs (`run --experiment moves`) also have moves (move_cmd, one per move_to goal): final error,
move-and-settle time into an absolute band (--move-band) and the peak fine stroke used, per move.

BAG is a rosbag2 bag directory or a bare .mcap file (ours, `ros2 bag record -s mcap`, rosbags, mcap-ros2).
A bag cut short is read up to the cut (warning). Bags that cannot be read are reported one line each on
stderr; the others are still analysed; the exit status is then 2.

examples:
  micro-platform analyze bags/hinf bags/h2 bags/pid
  micro-platform analyze run.mcap --json --band 0.05
  micro-platform analyze bags/hinf --plots reports/
  micro-platform analyze bags/moves --json --move-band 5e-8,5e-8,2e-6
"""  # noqa: E501


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``analyze``."""
    parser.add_argument('bags', nargs='+', metavar='BAG', help='bag directory or .mcap file')
    parser.add_argument('--json', action='store_true', help='print the SPEC section 5 JSON object')
    parser.add_argument('--plots', metavar='DIR', help='write PNG step-response plots into DIR')
    parser.add_argument(
        '--band',
        type=float,
        default=0.02,
        help='settling band as a fraction of |step| (default 0.02)',
    )
    parser.add_argument(
        '--move-band',
        default=None,
        metavar='M[,M,RAD]',
        help='absolute settling band of dual-stage moves: x,y in m and alpha in rad, or one value '
        'for x and y (default 2e-8,2e-8,1e-6: 20 nm, 20 nm, 1 urad)',
    )
    parser.add_argument(
        '--namespace',
        default=None,
        help='topic namespace (default /platform, or the only */pose_cmd in the bag)',
    )
    parser.add_argument('--no-progress', action='store_true', help='never show a progress bar')


def run(args: argparse.Namespace) -> int:
    """Analyse the bags; print text or JSON on stdout, warnings and per-bag errors on stderr."""
    from micro_platform_control.analysis.report import analyse_run, analysis_json, format_text
    from micro_platform_control.analysis.run import load_run
    from micro_platform_control.errors import InvalidInputError

    from micro_platform_control.analysis.moves import DEFAULT_MOVE_BAND, parse_move_band

    if not (math.isfinite(args.band) and 0.0 < args.band < 1.0):
        raise InvalidInputError(f'--band must be a fraction in (0, 1), got {args.band!r}')
    move_band = DEFAULT_MOVE_BAND if args.move_band is None else parse_move_band(args.move_band)
    analyses = []
    failed = 0
    for bag in args.bags:
        try:
            run_data = load_run(
                bag, namespace=args.namespace, progress=False if args.no_progress else None
            )
            analyses.append(analyse_run(run_data, band=args.band, move_band=move_band))
        except MicroPlatformError as exc:
            failed += 1
            msg = str(exc) if str(bag) in str(exc) else f'{bag}: {exc}'
            print(f'micro-platform analyze: error: {msg}', file=sys.stderr)
    for a in analyses:
        for w in a.warnings:
            print(f'micro-platform analyze: warning: {w}', file=sys.stderr)
    if analyses and args.plots:
        from micro_platform_control.analysis.plots import plot_step_responses

        for path in plot_step_responses(analyses, out_dir=args.plots, band=args.band):
            print(f'micro-platform analyze: wrote {path}', file=sys.stderr)
        for path in _plot_moves(analyses, args.plots, move_band):
            print(f'micro-platform analyze: wrote {path}', file=sys.stderr)
    if args.json:
        print(strict_json(analysis_json(analyses)))
    elif analyses:
        print(format_text(analyses, band=args.band, move_band=move_band))
    if failed:
        return 2
    return 0


def _plot_moves(analyses: list, out_dir: str, band: tuple[float, float, float]) -> list:
    """``<bag>_moves.png`` for each bag with moves (coarse motion from coarse/state when the bag
    has it)."""
    from pathlib import Path

    import numpy as np

    from micro_platform_control.analysis.coarse_bag import load_coarse
    from micro_platform_control.analysis.move_plots import coarse_pose_series, plot_moves

    written = []
    for a in analyses:
        if not a.moves:
            continue
        run = a.run
        try:
            rec = load_coarse(run.path, namespace=run.namespace or '/')
            # coarse times share the pose time base only through absolute stamps: re-base on the
            # run's t0
            coarse_t = rec.state_t_s + (rec.t0_ns - run.t0_ns) * 1e-9
            coarse_pose = coarse_pose_series(rec.position_m)
        except MicroPlatformError as exc:
            print(
                f'micro-platform analyze: warning: {run.bag}: moves plot without the coarse '
                f'motion ({exc})',
                file=sys.stderr,
            )
            coarse_t, coarse_pose = np.zeros(0), np.zeros((0, 3))
        written.append(
            plot_moves(
                Path(out_dir) / f'{run.bag}_moves.png',
                t_s=run.pose_t_s,
                pose=run.pose,
                coarse_t_s=coarse_t,
                coarse_pose=coarse_pose,
                move_t_s=run.move_t_s,
                targets=run.move,
                title=f'{run.bag}: dual-stage moves',
                band=band,
            )
        )
    return written
