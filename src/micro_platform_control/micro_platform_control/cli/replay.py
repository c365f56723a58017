"""``micro-platform replay BAG``: recorded voltages through the plant model vs the recorded
pose."""

from __future__ import annotations

import argparse
import math
import sys

from micro_platform_control.cli._json import strict_json

COMMAND = 'replay'
HELP = 'model validation: feed recorded voltages through the plant model, fit (NRMSE %) per axis'
DESCRIPTION = """\
Feed the recorded fine/voltage_cmd (held between commands) through the plant model (PlantSimulator, eq. 8 at
the pose sample period) and compare with the recorded pose: fit = 100 (1 - |y - y_model| / |y - mean y|)
per axis, after the best whole-sample input delay (0..--max-delay) and a constant pose offset.

examples:
  micro-platform replay bags/hinf
  micro-platform replay bags/sine --json --plot reports/replay.png
"""  # noqa: E501


#: Largest --max-delay accepted: 1 s at 1 kHz, far beyond any delay a stable loop survives.
MAX_DELAY_SAMPLES = 1000


def _delay(value: str) -> int:
    try:
        number = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'must be a whole number of samples, got {value!r}'
        ) from None
    if not 0 <= number <= MAX_DELAY_SAMPLES:
        raise argparse.ArgumentTypeError(f'must be in 0..{MAX_DELAY_SAMPLES} samples, got {value}')
    return number


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``replay``."""
    parser.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    parser.add_argument('--json', action='store_true', help='print the result as one JSON object')
    parser.add_argument('--plot', metavar='PNG', help='write recorded vs model plot to this file')
    parser.add_argument(
        '--voltage-bias', type=float, default=5.0, help='operating-point voltage (V, default 5)'
    )
    parser.add_argument(
        '--max-delay',
        type=_delay,
        default=5,
        metavar='N',
        help=f'largest input delay searched (whole samples, 0..{MAX_DELAY_SAMPLES}; default 5)',
    )
    parser.add_argument('--namespace', default=None, help='topic namespace (default /platform)')


def run(args: argparse.Namespace) -> int:
    """Replay one bag."""
    from micro_platform_control.analysis.replay import replay_run
    from micro_platform_control.analysis.run import load_run
    from micro_platform_control.errors import InvalidInputError

    if not math.isfinite(args.voltage_bias):
        raise InvalidInputError(
            f'--voltage-bias must be a finite voltage, got {args.voltage_bias!r}'
        )
    run_data = load_run(args.bag, namespace=args.namespace, need_volts=True)
    for w in run_data.warnings:
        print(f'micro-platform replay: warning: {w}', file=sys.stderr)
    result = replay_run(run_data, voltage_bias=args.voltage_bias, max_delay_samples=args.max_delay)
    if args.plot:
        from micro_platform_control.analysis.plots import plot_replay

        print(
            f'micro-platform replay: wrote {plot_replay(result, out_path=args.plot)}',
            file=sys.stderr,
        )
    if args.json:
        print(strict_json(result.as_dict()))
    else:
        print(
            f'{result.bag}: {result.t_s.size} samples at {result.dt_s * 1e3:.3f} ms, '
            f'input delay {result.delay_samples} sample(s)'
        )
        for name, fit in zip(('x', 'y', 'alpha'), result.fit_pct):
            print(f'  fit {name:<5} {fit:8.2f} %')
    return 0
