"""``micro-platform table2``: the paper's Table II beside ours, with every assumption listed."""

from __future__ import annotations

import argparse
import math

from micro_platform_control.cli._json import strict_json
from micro_platform_control.cli._design import (
    COMMON_SHORTCUTS,
    add_design_arguments,
    design_options,
)
from micro_platform_control.cli._types import positive
from micro_platform_control.cli.synth import _clean
from micro_platform_control.control.laws import LAW_REGISTRY
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.control.table2 import (
    DEFAULT_TABLE_RATE_HZ,
    grid_table,
    robustness_table,
    table2,
)

COMMAND = 'table2'
HELP = "the paper's Table II (overshoot, settling time, Index) beside our simulated laws"
DESCRIPTION = """\
Simulate the paper's step experiment (1 um x, 1 um y, 0.002 deg alpha; one axis at a time unless
--simultaneous) for every law through the runtime controller and the sampled plant, measure overshoot and
settling time (SPEC section 5) and the Index, and print them beside Table II. Assumptions (loop rate,
derivative filter, band, discretisation, ...) are printed with the table and are in the JSON.

JSON (--json): {"assumptions": {...}, "rows": [{"controller", "source", "variant", "overshoot_pct",
"settling_time_s", "index", "stable", "order"}]} (+ "robustness" with --robustness, "grid" with --grid).

Rows: the paper's three laws as printed; ours for every registered law (pid, h2, hinf, their full-order MIMO
variants; pid_d1, h2_d1, hinf_d1, the paper's laws re-designed for one sample of computation delay, as in
real time; the two-degree-of-freedom laws fast and robust), each run with the computation delay it is
designed for (or --delay-samples N for all), with its disk margin at that delay; and two "limit" rows, the
minimum-time bound of the plant under the 0..10 V
input range (no causal law can settle sooner; their Index is a lower bound).

examples:
  micro-platform table2
  micro-platform table2 --loop-rate-hz 1000 --json
  micro-platform table2 --loop-rate-hz 1000 --delay-samples 1     # every law with real time's one sample
  micro-platform table2 --plots reports/ --robustness
  micro-platform table2 --grid --controllers robust hinf       # worst case over the 18-plant grid
"""  # noqa: E501


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``table2``."""
    parser.add_argument(
        '--json', action='store_true', help='print one JSON object (SPEC section 5)'
    )
    parser.add_argument(
        '--loop-rate-hz',
        type=positive,
        default=DEFAULT_TABLE_RATE_HZ,
        help=f'loop rate of the simulation (default {DEFAULT_TABLE_RATE_HZ:g})',
    )
    parser.add_argument(
        '--band', type=positive, default=0.02, help='settling band, fraction of the step (0.02)'
    )
    parser.add_argument('--simultaneous', action='store_true', help='step all three axes at once')
    parser.add_argument(
        '--controllers', nargs='+', choices=sorted(LAW_REGISTRY), help='subset of laws'
    )
    add_design_arguments(parser, shortcuts=COMMON_SHORTCUTS)
    parser.add_argument(
        '--delay-samples',
        type=int,
        default=None,
        metavar='N',
        help='run every law with N samples of computation delay (default: the delay each law is '
        'designed for: 0 for pid, h2, hinf and the MIMO laws, 1 for the *_d1 laws, fast, robust); '
        'disk margins are computed with the same delay',
    )
    parser.add_argument(
        '--robustness',
        action='store_true',
        help='also margins and +/-30 %% wn, zeta and +1 sample delay cases',
    )
    parser.add_argument(
        '--grid',
        action='store_true',
        help='also the Index on the 18 perturbed plants (wn, zeta x0.7/1/1.3, numerator or DC '
        'gain '
        'fixed) and stability on the 128 per-leg corners with 1 and 2 samples of delay',
    )
    parser.add_argument(
        '--plots',
        metavar='DIR',
        help='write weights.png, controllers_bode.png, step_responses.png',
    )


def _fmt(values: list, spec: str) -> str:
    return ' '.join('   n/a' if v is None else format(v, spec) for v in values)


def run(args: argparse.Namespace) -> int:
    """Compute and print the table."""
    options = design_options(args)
    if args.delay_samples is not None and not 0 <= args.delay_samples <= 10:
        raise InvalidInputError(f'--delay-samples must be in 0..10, got {args.delay_samples}')
    table, runs = table2(
        loop_rate_hz=args.loop_rate_hz,
        simultaneous=args.simultaneous,
        band=args.band,
        names=args.controllers,
        delay_samples=args.delay_samples,
        **options,
    )
    if args.robustness:
        table['robustness'] = robustness_table(
            loop_rate_hz=args.loop_rate_hz, names=args.controllers, band=args.band, **options
        )
    if args.grid:
        table['grid'] = grid_table(
            loop_rate_hz=args.loop_rate_hz, names=args.controllers, band=args.band, **options
        )
    if args.plots:
        from micro_platform_control.control.plots import write_all

        write_all(args.plots, runs, title=f'Step responses at {args.loop_rate_hz:g} Hz', **options)
    if args.json:
        print(strict_json(_clean(table), indent=None))
        return 0
    print(
        'Table II: overshoot (%) and settling time (s) for x, y, alpha; Index (eq. 12 of Sec. V)'
    )
    print(
        f"{'controller':<10} {'source':<6} {'overshoot x y alpha':<26} {'settling x y alpha':<24} "
        f"{'index':>7} {'stable':>6} {'order':>5} {'delay':>5} {'disk':>6}  variant"
    )
    for row in table['rows']:
        index = row['index']
        stable = '' if row['stable'] is None else ('yes' if row['stable'] else 'NO')
        print(
            f"{row['controller']:<10} {row['source']:<6} {_fmt(row['overshoot_pct'], '8.3f'):<26} "
            f"{_fmt(row['settling_time_s'], '7.4f'):<24} "
            f"{'n/a' if index is None or not math.isfinite(index) else format(index, '.3f'):>7} "
            f"{stable:>6} {str(row['order'] or ''):>5} {str(row.get('delay_samples', '')):>5} "
            f"{'' if row.get('disk_margin') is None else format(row['disk_margin'], '.3f'):>6}  "
            f"{row['variant']}"
        )
    print('assumptions:')
    for key, value in table['assumptions'].items():
        print(f'  {key}: {value}')
    if args.robustness:
        print('robustness (designed on the nominal plant; Index per case, * = unstable):')
        cases = list(table['robustness'][0]['cases'])
        print(
            f"  {'law':<10} {'PM deg':>7} {'GM dB':>7} {'disk':>6}  "
            + ' '.join(f'{c:>15}' for c in cases)
        )
        for entry in table['robustness']:
            m = entry['margins']
            pm = m['phase_margin_deg']
            gm = m['gain_margin_db']
            cells = []
            for c in cases:
                res = entry['cases'][c]
                idx = res['index']
                text = ('*' if not res['stable'] else '') + (
                    'inf' if idx is None else format(idx, '.3f')
                )
                cells.append(f'{text:>15}')
            print(
                f"  {entry['controller']:<10} {'n/a' if pm is None else format(pm, '7.1f'):>7} "
                f"{'inf' if gm is None else format(gm, '7.1f'):>7} {m['disk_margin']:6.3f}  "
                + ' '.join(cells)
            )
    if args.grid:
        print(
            'perturbed plants (designed on the nominal plant; worst Index over 18; '
            'stability over 128 per-leg corners):'
        )
        print(
            f"  {'law':<10} {'delay':>5} {'worst':>7} {'stable d=1':>10} {'stable d=2':>10}  max "
            "spectral radius"
        )
        for entry in table['grid']:
            worst = entry['worst_index']
            radii = entry['max_spectral_radius_128']
            print(
                f"  {entry['controller']:<10} {entry['evaluation_delay_samples']:>5} "
                f"{'inf' if worst is None else format(worst, '.3f'):>7} "
                f"{'yes' if entry['stable_128_delay_1'] else 'NO':>10} "
                f"{'yes' if entry['stable_128_delay_2'] else 'NO':>10}"
                f"  {radii['1']:.5f} / {radii['2']:.5f}"
            )
    if args.plots:
        print(f'plots written to {args.plots}')
    return 0
