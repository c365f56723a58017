"""``micro-platform analyze BAG...``: step metrics, the paper's Index and a Table II-style comparison."""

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

BAG is a rosbag2 bag directory or a bare .mcap file (ours, `ros2 bag record -s mcap`, rosbags, mcap-ros2).
A bag cut short is read up to the cut (warning). Bags that cannot be read are reported one line each on
stderr; the others are still analysed; the exit status is then 2.

examples:
  micro-platform analyze bags/hinf bags/h2 bags/pid
  micro-platform analyze run.mcap --json --band 0.05
  micro-platform analyze bags/hinf --plots reports/
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``analyze``."""
    parser.add_argument('bags', nargs='+', metavar='BAG', help='bag directory or .mcap file')
    parser.add_argument('--json', action='store_true', help='print the SPEC section 5 JSON object')
    parser.add_argument('--plots', metavar='DIR', help='write PNG step-response plots into DIR')
    parser.add_argument('--band', type=float, default=0.02,
                        help='settling band as a fraction of |step| (default 0.02)')
    parser.add_argument('--namespace', default=None,
                        help='topic namespace (default /platform, or the only */pose_cmd in the bag)')
    parser.add_argument('--no-progress', action='store_true', help='never show a progress bar')


def run(args: argparse.Namespace) -> int:
    """Analyse the bags; print text or JSON on stdout, warnings and per-bag errors on stderr."""
    from micro_platform_control.analysis.report import analyse_run, analysis_json, format_text
    from micro_platform_control.analysis.run import load_run
    from micro_platform_control.errors import InvalidInputError

    if not (math.isfinite(args.band) and 0.0 < args.band < 1.0):
        raise InvalidInputError(f'--band must be a fraction in (0, 1), got {args.band!r}')
    analyses = []
    failed = 0
    for bag in args.bags:
        try:
            run_data = load_run(bag, namespace=args.namespace, progress=False if args.no_progress else None)
            analyses.append(analyse_run(run_data, band=args.band))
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
    if args.json:
        print(strict_json(analysis_json(analyses)))
    elif analyses:
        print(format_text(analyses, band=args.band))
    if failed:
        return 2
    return 0
