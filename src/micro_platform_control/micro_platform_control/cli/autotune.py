"""``micro-platform autotune BAG``: identify the plant from a sine-dwell run, re-tune a law, write
a gains file."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from micro_platform_control.cli._json import strict_json
from micro_platform_control.cli._types import positive

COMMAND = 'autotune'
HELP = (
    'identify the plant from a sine-dwell bag, re-synthesise a law for it and write a gains file'
)
DESCRIPTION = """\
Self-tuning (control/autotune.py): the plant is identified from a sine-dwell run as `micro-platform sysid`
does (shared wn, zeta and a 3x3 DC gain, with standard errors), the chosen law is re-synthesised for it at the
loop rate, and the gains file (YAML, control/gains_file.py) is written with the identified plant. The
predicted Index (eq. 12, the paper's single-axis steps simulated with the law's design delay) of the re-tuned
law on the identified plant is printed next to the nominal-designed law on the same plant.

Load the file in the controller with its gains_file parameter; the law appears as <LAW>_tuned:
  ros2 param set /platform/fine_controller controller robust_tuned

JSON (--json): {"bag", "controller", "loop_rate_hz", "identified": {...}, "nominal": {...}, "delay_samples",
"predicted_index": {"retuned_on_identified", "nominal_design_on_identified", "nominal_design_on_nominal"},
"stable": {...}, "warnings": [...], "out": path}.

examples:
  micro-platform run --experiment sine_dwell --out bags/dwell
  micro-platform autotune bags/dwell --controller robust --loop-rate-hz 10000 --out gains/robust.yaml
  micro-platform autotune bags/dwell --controller fast --out gains/fast.yaml --json
"""  # noqa: E501


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``autotune``."""
    parser.add_argument(
        'bag', metavar='BAG', help='bag directory or .mcap file of a sine-dwell run'
    )
    parser.add_argument(
        '--controller',
        required=True,
        metavar='LAW',
        help='law to re-synthesise (a name of the registry: pid, h2, hinf, fast, robust, ...)',
    )
    parser.add_argument(
        '--loop-rate-hz',
        type=positive,
        default=None,
        help='loop rate of the law (Hz; default: the sample rate of the bag)',
    )
    parser.add_argument(
        '--out', required=True, type=Path, metavar='GAINS.yaml', help='gains file to write'
    )
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--namespace', default=None, help='topic namespace (default /platform)')


def _version() -> str:
    try:
        from importlib.metadata import version

        return version('micro_platform_control')
    except Exception:  # noqa: BLE001 - not installed (source tree)
        return '0.1.0+source'


def _writable_problem(path: Path) -> str:
    """Why ``path`` cannot be written as a file ('' if it can, as far as can be told before
    writing)."""
    if path.is_dir():
        return f'--out {path} is a directory; give a file name such as {path / "gains.yaml"}'
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        return f'cannot write gains file {path}: {parent} is not a directory'
    if not os.access(parent, os.W_OK | os.X_OK):
        return f'cannot write gains file {path}: {parent} is not writable'
    return ''


def run(args: argparse.Namespace) -> int:
    """Identify, re-tune, write, report."""
    from micro_platform_control.control.autotune import autotune_bag, check_law_name, write_gains
    from micro_platform_control.errors import InvalidInputError

    check_law_name(args.controller)
    problem = _writable_problem(args.out)
    if problem:
        raise InvalidInputError(problem)
    result = autotune_bag(
        args.bag, law=args.controller, loop_rate_hz=args.loop_rate_hz, namespace=args.namespace
    )
    out = write_gains(args.out, result, created_by=f'micro-platform autotune {_version()}')
    for w in result.sysid.warnings:
        print(f'micro-platform autotune: warning: {w}', file=sys.stderr)
    report = result.as_dict()
    if args.json:
        print(strict_json({**report, 'out': str(out)}))
        return 0
    s = result.sysid
    print(
        f'{s.bag}: identified from {len(s.segments)} sine-dwell segments at '
        f'{s.frequencies_hz.size} frequencies '
        f'({s.frequencies_hz.min():.3g}..{s.frequencies_hz.max():.3g} Hz), input delay '
        f'{s.delay_samples} '
        f'sample(s), rms relative residual {s.rms_relative_residual:.3g}'
    )
    nominal = report['nominal']
    print(
        f'  natural frequency {s.natural_frequency_rad_s:.3f} +- {s.natural_frequency_std:.3f} '
        'rad/s '
        f'(nominal {nominal["natural_frequency_rad_s"]:.3f})'
    )
    print(
        f'  damping ratio     {s.damping_ratio:.5f} +- {s.damping_ratio_std:.5f} '
        f'(nominal {nominal["damping_ratio"]:.5f})'
    )
    print('  DC gain (rows x [m/V], y [m/V], alpha [rad/V]; columns V1 V2 V3):')
    for name, row, srow in zip(('x', 'y', 'alpha'), s.dc_gain, s.dc_gain_std):
        print(f'    {name:<5} ' + '  '.join(f'{v: .4e} +- {e:.1e}' for v, e in zip(row, srow)))
    idx = report['predicted_index']
    fmt = lambda v: 'not settled' if v is None else f'{v:.4f}'  # noqa: E731
    print(
        f'{args.controller} at {result.loop_rate_hz:g} Hz, computation delay '
        f'{result.delay_samples} sample(s), '
        'predicted Index (eq. 12, paper steps):'
    )
    print(
        f'  re-tuned law on the identified plant      {fmt(idx["retuned_on_identified"])}'
        + ('' if result.stable_retuned else ' (UNSTABLE)')
    )
    print(
        f'  nominal-designed law on the identified    {fmt(idx["nominal_design_on_identified"])}'
        + ('' if result.stable_nominal_design else ' (UNSTABLE)')
    )
    print(f'  nominal-designed law on the nominal plant {fmt(idx["nominal_design_on_nominal"])}')
    print(
        f'wrote {out} (law {args.controller}; load with fine_controller gains_file, switch to '
        f'{args.controller}_tuned)'
    )
    return 0
