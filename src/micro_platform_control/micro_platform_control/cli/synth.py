"""``micro-platform synth``: one synthesised law, its order, gamma / H2 norm, margins and
closed-loop poles."""

from __future__ import annotations

import argparse
import math
from typing import Any, Mapping, cast

import numpy as np

from micro_platform_control.cli._json import strict_json
from micro_platform_control.cli._design import (
    COMMON_SHORTCUTS,
    add_design_arguments,
    design_options,
)
from micro_platform_control.cli._types import positive
from micro_platform_control.control.laws import (
    DEFAULT_OPTIONS,
    LAW_REGISTRY,
    continuous_design,
    design_laws,
)
from micro_platform_control.control.robustness import (
    discrete_closed_loop_matrix,
    loop_margins,
    spectral_radius,
)
from micro_platform_control.plant import PlantParameters

COMMAND = 'synth'
HELP = 'synthesise a control law and print its order, gamma, margins and closed-loop poles'
DESCRIPTION = """\
Synthesise one law of the registry (default options reproduce the paper: PID with tau_c = 0.6 ms; H2 and
H-infinity with the weights of eq. 13, per axis on G G(0)^-1) and print what it is.

JSON (--json): {"controller", "order", "gamma", "h2_norm", "closed_loop_poles" (continuous design loop,
rad/s, [[re, im], ...]), "margins" (sampled loop, loop-at-a-time at the plant input), "loop_rate_hz",
plus "discrete_spectral_radius", "variant", "details", "assumptions"}.

examples:
  micro-platform synth --controller hinf
  micro-platform synth --controller pid --loop-rate-hz 1000 --json
"""  # noqa: E501


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``synth``."""
    parser.add_argument(
        '--controller', required=True, choices=sorted(LAW_REGISTRY), help='law to synthesise'
    )
    parser.add_argument(
        '--json', action='store_true', help='print one JSON object (SPEC section 5)'
    )
    parser.add_argument(
        '--loop-rate-hz',
        type=positive,
        default=10000.0,
        help='loop rate for discretisation and margins (default 10000)',
    )
    add_design_arguments(parser, shortcuts=COMMON_SHORTCUTS)
    parser.add_argument(
        '--plots', metavar='DIR', help='write weights.png, controllers_bode.png into DIR'
    )


def _clean(value: object) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (np.floating, np.integer)):
        return _clean(value.item())
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def report(name: str, *, loop_rate_hz: float, **options: object) -> dict[str, Any]:
    """The ``synth --json`` object for one law (a JSON object: its values are JSON values)."""
    params = PlantParameters()
    design = continuous_design(
        name, params=params, loop_rate_hz=loop_rate_hz, **cast('dict[str, Any]', options)
    )
    law = design_laws(loop_rate_hz=loop_rate_hz, params=params, names=(name,), **options)[name]
    merged = dict(DEFAULT_OPTIONS)
    merged.update(options)
    delay = LAW_REGISTRY[name].design_delay_samples(merged)
    loop = discrete_closed_loop_matrix(law, params, delay_samples=delay)
    radius = spectral_radius(loop)
    margins = (
        loop_margins(law, params, delay_samples=delay).as_dict()
        if radius < 1.0
        else {'note': 'sampled loop unstable'}
    )
    replaced = law.info.get('feedback_variant') not in (None, design.variant)
    if replaced:
        # the two-DOF law chose another feedback than the registered design (fast at low rates):
        # report the law
        z = np.linalg.eigvals(loop)
        z = z[np.abs(z) > 1e-9]  # the reference register and the delay line sit at z = 0
        poles = sorted(np.log(z.astype(complex)) / law.dt_s, key=lambda p: (p.real, p.imag))
        order, gamma, h2_norm, variant = (
            law.info.get('order'),
            law.info.get('gamma'),
            None,
            str(law.info['variant']),
        )
        details = dict(cast('Mapping[str, object]', law.info.get('details', {})))
    else:
        poles = sorted(design.closed_loop_poles, key=lambda p: (p.real, p.imag))
        order, gamma, h2_norm, variant = design.order, design.gamma, design.h2_norm, design.variant
        details = dict(design.details)
    result: dict[str, Any] = _clean(
        {
            'controller': name,
            'order': order,
            'gamma': gamma,
            'h2_norm': h2_norm,
            'closed_loop_poles': [[float(p.real), float(p.imag)] for p in poles],
            'margins': margins,
            'loop_rate_hz': float(loop_rate_hz),
            'discrete_spectral_radius': radius,
            'discrete_stable': bool(radius < 1.0),
            'computation_delay_samples': delay,
            'variant': variant,
            'law_states': int(law.n_states),
            'details': details,
            'assumptions': {
                'discretisation': 'zoh',
                'description': LAW_REGISTRY[name].description,
                **{k: options[k] for k in sorted(options)},
            },
        }
    )
    return result


def _fmt(value: float | None, unit: str) -> str:
    """A margin with its unit, 'inf' for an infinite one (None)."""
    return 'inf' if value is None else f'{value:.2f} {unit}'


def run(args: argparse.Namespace) -> int:
    """Print the report (text or JSON); write plots if asked."""
    options = design_options(args)
    rep = report(args.controller, loop_rate_hz=args.loop_rate_hz, **options)
    if args.plots:
        from micro_platform_control.control.plots import plot_controller_bode, plot_weights

        plot_weights(args.plots)
        plot_controller_bode(args.plots, **options)
    if args.json:
        print(strict_json(rep, indent=None))
        return 0
    print(
        f"controller {rep['controller']} ({rep['variant']}): "
        f"{LAW_REGISTRY[args.controller].description}"
    )
    print(
        f"  order {rep['order']} per synthesised controller, {rep['law_states']} states in the "
        "3x3 law"
    )
    if rep['gamma'] is not None:
        print(f"  gamma (H-infinity norm of N) {rep['gamma']:.4f}")
    if rep['h2_norm'] is not None:
        print(f"  H2 norm of N - N(inf) {rep['h2_norm']:.4f}")
    poles = rep['closed_loop_poles']
    slow = sorted(poles, key=lambda p: abs(complex(p[0], p[1])))[:8]
    print(
        '  slowest continuous closed-loop poles (rad/s): '
        + ', '.join(f'{p[0]:.4g}{p[1]:+.4g}j' for p in slow)
    )
    print(
        f"  sampled loop at {rep['loop_rate_hz']:g} Hz: spectral radius "
        f"{rep['discrete_spectral_radius']:.6f} "
        f"({'stable' if rep['discrete_stable'] else 'UNSTABLE'})"
    )
    margins = rep['margins']
    if 'note' not in margins:
        m = margins
        print(
            f"  margins (loop-at-a-time, plant input): GM {_fmt(m['gain_margin_db'], 'dB')}, "
            f"PM {_fmt(m['phase_margin_deg'], 'deg')} at {_fmt(m['crossover_rad_s'], 'rad/s')}, "
            f"disk {m['disk_margin']:.3f} ({m['disk_gain_margin_db']:.2f} dB, "
            f"{m['disk_phase_margin_deg']:.1f} deg)"
        )
    for key, value in rep['details'].items():
        print(f'  {key}: {value}')
    if args.plots:
        print(f'  plots written to {args.plots}')
    return 0
