"""``micro-platform sysid BAG``: identify the second-order fine-stage model from a sine-dwell
run."""

from __future__ import annotations

import argparse
import sys

from micro_platform_control.cli._json import strict_json

COMMAND = 'sysid'
HELP = (
    'identify natural frequency, damping and gain matrix from a sine-dwell run (paper Sec. III.C)'
)
DESCRIPTION = """\
The paper's identification (Sec. III.C, Figs. 4-5): the sine-dwell segments are found in the recorded
fine/voltage_cmd (one channel at a time about the bias, quiet gaps between frequencies; see
analysis/sine_dwell.py for the plan the experiment publishes), magnitude ratio and phase are measured for
every input-output pair, and G_ij(s) = K_ij wn^2 / (s^2 + 2 zeta wn s + wn^2) is fitted (shared wn, zeta)
with linearised standard errors. SI units: gains in m/V, m/V, rad/V.

examples:
  micro-platform sysid bags/sine
  micro-platform sysid bags/sine --json --plot reports/bode.png
"""  # noqa: E501


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``sysid``."""
    parser.add_argument(
        'bag', metavar='BAG', help='bag directory or .mcap file of a sine-dwell run'
    )
    parser.add_argument('--json', action='store_true', help='print the result as one JSON object')
    parser.add_argument(
        '--plot', metavar='PNG', help='write the Bode plot (points over the fit) to this file'
    )
    parser.add_argument(
        '--discard',
        type=float,
        default=0.04,
        help='transient dropped at the start of each segment (s, at least 2 cycles; default 0.04)',
    )
    parser.add_argument('--namespace', default=None, help='topic namespace (default /platform)')


def run(args: argparse.Namespace) -> int:
    """Identify from one bag."""
    import math

    from micro_platform_control.analysis.run import load_run
    from micro_platform_control.analysis.sysid import sysid_run
    from micro_platform_control.errors import InvalidInputError

    if not (math.isfinite(args.discard) and args.discard >= 0):
        raise InvalidInputError(f'--discard must be >= 0, got {args.discard!r}')
    run_data = load_run(args.bag, namespace=args.namespace, need_volts=True)
    for w in run_data.warnings:
        print(f'micro-platform sysid: warning: {w}', file=sys.stderr)
    result = sysid_run(run_data, discard_s=args.discard)
    for w in result.warnings:  # e.g. the log-time pairing fallback when the counts differ
        print(f'micro-platform sysid: warning: {w}', file=sys.stderr)
    if args.plot:
        from micro_platform_control.analysis.plots import plot_bode

        print(
            f'micro-platform sysid: wrote {plot_bode(result, out_path=args.plot)}', file=sys.stderr
        )
    if args.json:
        print(strict_json(result.as_dict()))
        return 0
    r = result

    def pm(
        value: float, fmt: str
    ) -> str:  # a standard error that could not be computed is n/a, not nan
        return format(value, fmt) if math.isfinite(value) else 'n/a'

    print(
        f'{r.bag}: {len(r.segments)} segments, {r.frequencies_hz.size} frequencies '
        f'({r.frequencies_hz.min():.3g}..{r.frequencies_hz.max():.3g} Hz), input delay '
        f'{r.delay_samples} sample(s), '
        f'voltages paired by {r.pairing or "log time"}'
    )
    print(
        f'  natural frequency {r.natural_frequency_rad_s:.3f} +- '
        f'{pm(r.natural_frequency_std, ".3f")} rad/s '
        f'({r.natural_frequency_rad_s / (2 * math.pi):.3f} Hz)'
    )
    print(f'  damping ratio     {r.damping_ratio:.5f} +- {pm(r.damping_ratio_std, ".5f")}')
    print(
        f'  denominator       s^2 + {2 * r.damping_ratio * r.natural_frequency_rad_s:.2f} s + '
        f'{r.natural_frequency_rad_s**2:.1f}'
    )
    print('  DC gain (rows x [m/V], y [m/V], alpha [rad/V]; columns V1 V2 V3):')
    for name, row, srow in zip(('x', 'y', 'alpha'), r.dc_gain, r.dc_gain_std):
        print(
            f'    {name:<5} ' + '  '.join(f'{v: .4e} +- {pm(s, ".1e")}' for v, s in zip(row, srow))
        )
    print(f'  rms relative residual {r.rms_relative_residual:.3g}')
    return 0
