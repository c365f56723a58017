"""Reproduce the gains of the ``robust`` law: worst-case search over the 18-plant grid.

Objective (``pidf``): the worst eq.-(12) Index over the 18 perturbed plants
(``control.uncertainty.perturbation_grid``), plus ``--sampled N`` plants drawn from the same box
(``control.uncertainty.sampled_plants``), simulated at the loop rate with one sample of computation
delay, plus a penalty unless the loop is stable with a margin (spectral radius < 0.995) on all 128
per-leg corner plants with one and two samples of delay (and, with ``--min-disk-margin``, unless
the feedback keeps that disk margin on the nominal plant with one sample). Every evaluation
simulates all plants at once (``control.batch.batch_index``: the same closed loop as
``table2.run_law``, vectorised across plants). Two structures:

* ``pidf`` (the 10 kHz law): "minimum-jerk feedforward of duration T_r + decoupled PIDF feedback",
  searched over log(kp, ki, kd, tf, T_r);

      .venv/bin/python bench/tune_robust.py --evaluations 150 [--sampled 2000]

  gave ``control.pid.ROBUST_PIDF`` / ``ROBUST_RISE_TIME_S``.
* ``worst-case`` (the 1 kHz law, ``control.worst_case``): the fixed-order feedback ``C(z) = k
  N(z) / ((z - 1) D(z))`` with N three quadratic factors and D two quadratic factors and a real
  root (each factor ``z^2 + a z + b`` with ``b = tanh(u)``, ``a = (1 + b) tanh(v)``, inside the
  stability triangle; the real root ``tanh(w)``), searched over (log k, u, v, ..., w) by
  Nelder-Mead. The objective is the slack of the feedforward program of
  ``control.worst_case.grid_feedforward`` for that feedback (``--settle-samples``, ``--overshoot``,
  ``--taps``, ``--max-input``, ``--design-points``): the program picks the best feedforward for
  each candidate feedback, and a slack <= 0 means a worst Index of at most ``(o/10 % + K/20 ms)/2``
  on the design plants. Penalty unless the 8 corners with alike legs (the largest radius of the
  128) are below 0.995 with one and two samples of delay and the 18 grid plants with one;

      .venv/bin/python bench/tune_robust.py --structure worst-case --loop-rate-hz 1000 \
          --settle-samples 22 --overshoot 0.01 --taps 45 --max-input 10 --design-points 3 \
          --evaluations 4000

  (from its default start, the registered point) gave ``control.worst_case.ROBUST_1KHZ_FEEDBACK``;
  the registered law then solves its feedforward program with ``--max-input 20
  --design-points 7`` (docs/beyond_the_paper.md has the whole chain).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from pathlib import Path

# one BLAS thread: the small matrix products here run hundreds of times slower when BLAS threads
# compete for the 2 shared cores (measured: a 9x9 expm 13.6 ms instead of 0.06 ms at load average
# 9)
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402
from scipy.optimize import differential_evolution, minimize  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'src' / 'micro_platform_control'))

from micro_platform_control.control.feedforward import smooth_step_feedforward  # noqa: E402
from micro_platform_control.control.pid import ROBUST_PIDF, ROBUST_RISE_TIME_S, pidf_controller  # noqa: E402
from micro_platform_control.control.runtime import DiscreteLaw, discretise  # noqa: E402
from micro_platform_control.control.batch import PlantBatch, batch_index  # noqa: E402
from micro_platform_control.control.two_dof import two_dof_law  # noqa: E402
from micro_platform_control.control.robustness import (  # noqa: E402
    closed_loop_matrix,
    loop_margins,
    spectral_radius,
)
from micro_platform_control.control.uncertainty import (  # noqa: E402
    closed_loop_radius,
    per_leg_corners,
    perturbation_grid,
    sampled_plants,
)
from micro_platform_control.control.worst_case import (  # noqa: E402
    AxisFeedback,
    feedback_law,
    grid_feedforward,
    worst_case_law,
)
from micro_platform_control.errors import SynthesisError  # noqa: E402
from micro_platform_control.experiments import paper_steps  # noqa: E402
from micro_platform_control.plant import PlantParameters  # noqa: E402
from micro_platform_control.simulation import zoh_discretise  # noqa: E402

#: The registered point of ``worst-case`` (log k, then (u, v) of the three numerator factors, of
#: the two denominator factors, and w of the real denominator root): module docstring.
WORST_CASE_START = (
    3.6754,
    0.0284,
    -0.137,
    0.7914,
    -1.6596,
    0.0298,
    -0.0205,
    0.5908,
    1.0295,
    0.0203,
    0.0507,
    -0.0518,
)
#: Number of values of a point of each structure (``--start``).
STRUCTURE_SIZE = {'pidf': 5, 'worst-case': len(WORST_CASE_START)}
#: Spectral radius below which a loop counts as stable with a margin.
RADIUS_LIMIT = 0.995


def _legs_alike(label: str) -> bool:
    """True for a corner label (``per_leg_corners``) whose three legs have the same factors."""
    match = re.match(r'k x\((.*?)\), c x\((.*?)\)', label)
    return match is not None and all(len(set(g.split(', '))) == 1 for g in match.groups())


def _quadratic(u: float, v: float) -> np.ndarray:
    """``z^2 + a z + b`` with ``b = tanh(u)``, ``a = (1 + b) tanh(v)``: roots inside |z| < 1."""
    b = float(np.tanh(u))
    return np.array([1.0, (1.0 + b) * float(np.tanh(v)), b])


def worst_case_feedback(values: np.ndarray, args: argparse.Namespace) -> AxisFeedback:
    """The ``worst-case`` feedback at a point (module docstring)."""
    num = np.array([np.exp(values[0])])
    den = np.array([1.0, -1.0])
    for i in range(3):
        num = np.polymul(num, _quadratic(values[1 + 2 * i], values[2 + 2 * i]))
    for i in range(2):
        den = np.polymul(den, _quadratic(values[7 + 2 * i], values[8 + 2 * i]))
    den = np.polymul(den, [1.0, -float(np.tanh(values[11]))])
    return AxisFeedback(
        numerator=tuple(float(v) for v in num),
        denominator=tuple(float(v) for v in den),
        settle_samples=args.settle_samples,
        overshoot=args.overshoot,
        taps=args.taps,
        max_input=args.max_input,
        design_points=args.design_points,
    )


def build_law(
    structure: str, values: np.ndarray, *, nominal: PlantParameters, dt_s: float
) -> tuple[DiscreteLaw, DiscreteLaw]:
    """(feedback part, whole law) of the ``pidf`` structure at the point ``values``."""
    kp, ki, kd, tf, rise = (float(v) for v in values)
    fb = discretise(pidf_controller(nominal, kp=kp, ki=ki, kd=kd, tf_s=tf), name='fb', dt_s=dt_s)
    ff = smooth_step_feedforward(dt_s=dt_s, rise_time_s=rise, delay_samples=1, params=nominal)
    return fb, two_dof_law(feedback=fb, feedforward=ff, name='robust')


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument('--loop-rate-hz', type=float, default=10000.0)
    parser.add_argument('--evaluations', type=int, default=150)
    parser.add_argument(
        '--start',
        type=float,
        nargs='+',
        default=None,
        help='start point: KP KI KD TF_S RISE_S (pidf), the 12 values of the module docstring '
        '(worst-case); default: the registered law',
    )
    parser.add_argument(
        '--method',
        choices=('nelder-mead', 'differential-evolution'),
        default='nelder-mead',
        help='local search from --start, or a global search (seeded) within 1/30..30x of '
        '--start (pidf only)',
    )
    parser.add_argument(
        '--structure',
        choices=tuple(STRUCTURE_SIZE),
        default='pidf',
        help='decoupled PIDF with smooth feedforward (the 10 kHz robust law), or the fixed-order '
        'feedback with the worst-case feedforward program (the 1 kHz robust law)',
    )
    parser.add_argument(
        '--objective',
        choices=('sampled', 'interpolated'),
        default='sampled',
        help='pidf: worst Index with settling times at the sample (the reported one; it moves in '
        'steps of one sample, which stalls a local search) or at the interpolated band crossing '
        '(continuous: for Nelder-Mead); the result is reported with both',
    )
    parser.add_argument(
        '--min-disk-margin',
        type=float,
        default=0.0,
        metavar='ALPHA',
        help='pidf: also penalise a feedback whose balanced disk margin on the nominal plant with '
        'one sample of delay is below ALPHA (200 frequencies in the search, 800 at the end; '
        'default 0: no margin asked)',
    )
    parser.add_argument(
        '--sampled',
        type=int,
        default=0,
        metavar='N',
        help='also take the worst case over N plants sampled from the grid box (seed 0); '
        'worst-case: reported at the end only',
    )
    defaults = AxisFeedback(numerator=(1.0, 0.0), denominator=(1.0, -1.0))
    parser.add_argument(
        '--settle-samples',
        type=int,
        default=defaults.settle_samples,
        metavar='K',
        help='worst-case: the sample from which every design plant must stay in the band',
    )
    parser.add_argument(
        '--overshoot',
        type=float,
        default=defaults.overshoot,
        metavar='O',
        help='worst-case: the largest overshoot, fraction of the step',
    )
    parser.add_argument(
        '--taps',
        type=int,
        default=defaults.taps,
        metavar='M',
        help='worst-case: free samples of the feedforward',
    )
    parser.add_argument(
        '--max-input',
        type=float,
        default=defaults.max_input,
        metavar='U',
        help='worst-case: bound of the feedforward in units of its steady value',
    )
    parser.add_argument(
        '--design-points',
        type=int,
        default=defaults.design_points,
        metavar='P',
        help='worst-case: factors per parameter of the design plants (3: the 18-plant grid)',
    )
    args = parser.parse_args()
    if args.start is None:
        args.start = {
            'pidf': [*ROBUST_PIDF, ROBUST_RISE_TIME_S],
            'worst-case': list(WORST_CASE_START),
        }[args.structure]
    expected = STRUCTURE_SIZE[args.structure]
    if len(args.start) != expected:
        parser.error(
            f'--start takes {expected} values for --structure {args.structure}, got '
            f'{len(args.start)}'
        )
    if args.structure == 'worst-case':
        tune_worst_case(args)
    else:
        tune_pidf(args)


def _report(fb: DiscreteLaw, law: DiscreteLaw, nominal: PlantParameters, sampled: int) -> None:
    """The grid Index of the whole law and the feedback's radii on all 128 corners and margin."""
    grid = perturbation_grid(nominal)
    plants = PlantBatch.from_params([g.params for g in grid], dt_s=law.dt_s)
    schedule = paper_steps(hold_s=0.06)
    result = batch_index(law, plants, schedule, extra_delay_samples=1)
    nominal_row = [g.label for g in grid].index('wn x1, zeta x1, numerator')
    print(
        'grid indices',
        [round(float(v), 3) for v in result.index],
        'worst',
        round(result.worst, 4),
        'nominal',
        round(float(result.index[nominal_row]), 4),
    )
    if sampled > 0:
        more = batch_index(
            law,
            PlantBatch.from_params(sampled_plants(sampled, seed=0), dt_s=law.dt_s),
            schedule,
            extra_delay_samples=1,
        )
        print(f'{sampled} sampled plants: worst Index {more.worst:.4f}')
    for d in (1, 2):
        worst_radius = max(
            closed_loop_radius(fb, c, delay_samples=d) for c in per_leg_corners(nominal)
        )
        print(f'128 corners, {d} sample(s) of delay: largest spectral radius {worst_radius:.5f}')
    margins = loop_margins(fb, nominal, delay_samples=1, n_points=800)
    print(f'nominal plant, one sample of delay: disk margin {margins.disk_margin:.4f}')


def tune_worst_case(args: argparse.Namespace) -> None:
    """Nelder-Mead on the feedforward program's slack (module docstring)."""
    dt = 1.0 / args.loop_rate_hz
    nominal = PlantParameters()
    alike = [c for c in per_leg_corners(nominal) if _legs_alike(c.label)]
    loops = [(*zoh_discretise(c.a, c.b, dt), c.c, d) for c in alike for d in (1, 2)]
    loops += [(*zoh_discretise(g.a, g.b, dt), g.c, 1) for g in perturbation_grid(nominal)]
    best = [np.inf]
    count = [0]

    def evaluate(x: np.ndarray) -> float:
        count[0] += 1
        try:
            axis = worst_case_feedback(x, args)
        except SynthesisError:
            return 1e3
        fb = feedback_law(nominal, axis, dt_s=dt)
        radius = max(
            spectral_radius(closed_loop_matrix(fb, ad, bd, c, delay_samples=d))
            for ad, bd, c, d in loops
        )
        if radius >= RADIUS_LIMIT:
            return 1.0 + 10.0 * (radius - RADIUS_LIMIT)
        try:
            slack = grid_feedforward(nominal, axis, dt_s=dt).slack
        except SynthesisError:
            return 1.0
        if slack < best[0]:
            best[0] = slack
            print(
                f'evaluation {count[0]}: slack {slack:.5f}, radius {radius:.4f} at '
                f'{np.round(x, 4).tolist()}',
                flush=True,
            )
        return slack

    x0 = np.array(args.start, dtype=float)
    t0 = time.perf_counter()
    step = 0.05
    simplex = np.vstack([x0] + [x0 + step * e for e in np.eye(x0.size)])
    res = minimize(
        evaluate,
        x0,
        method='Nelder-Mead',
        options={
            'maxfev': args.evaluations,
            'adaptive': True,
            'initial_simplex': simplex,
            'xatol': 1e-5,
            'fatol': 1e-7,
        },
    )
    print(
        f'best slack {res.fun:.5f} after {count[0]} evaluations, {time.perf_counter() - t0:.0f} s'
    )
    print('point', np.round(res.x, 4).tolist())
    axis = worst_case_feedback(np.round(res.x, 4), args)
    print(f'numerator={axis.numerator!r}')
    print(f'denominator={axis.denominator!r}')
    _report(
        feedback_law(nominal, axis, dt_s=dt),
        worst_case_law(nominal, axis, dt_s=dt),
        nominal,
        args.sampled,
    )


def tune_pidf(args: argparse.Namespace) -> None:
    """The worst-case search of the ``pidf`` structure (module docstring)."""
    dt = 1.0 / args.loop_rate_hz
    nominal = PlantParameters()
    grid = perturbation_grid(nominal)
    nominal_row = [g.label for g in grid].index('wn x1, zeta x1, numerator')
    plant_params = [g.params for g in grid] + (
        sampled_plants(args.sampled, seed=0) if args.sampled > 0 else []
    )
    plants = PlantBatch.from_params(plant_params, dt_s=dt)
    all_corners = per_leg_corners(nominal)
    # the corners' ZOH models once (closed_loop_radius would discretise them at every evaluation)
    corners = [(*zoh_discretise(c.a, c.b, dt), c.c) for c in all_corners]
    best_value = [np.inf]
    schedule = paper_steps(hold_s=0.06)
    count = [0]

    def evaluate(x: np.ndarray, verbose: bool = False) -> float:
        try:
            fb, law = build_law(args.structure, np.exp(x), nominal=nominal, dt_s=dt)
        except Exception:  # noqa: BLE001 - an infeasible point of the search
            return 1e3
        radius = max(
            spectral_radius(closed_loop_matrix(fb, ad, bd, c, delay_samples=d))
            for ad, bd, c in corners
            for d in (1, 2)
        )
        penalty = 0.0 if radius < 0.995 else 10.0 + 100.0 * (radius - 0.995)
        if args.min_disk_margin > 0.0 and penalty == 0.0:
            disk = loop_margins(fb, nominal, delay_samples=1, n_points=200).disk_margin
            if disk < args.min_disk_margin:
                penalty = 10.0 + 100.0 * (args.min_disk_margin - disk)
        result = batch_index(law, plants, schedule, extra_delay_samples=1)
        indices = np.where(np.isfinite(result.index), result.index, 50.0)
        searched = result.index if args.objective == 'sampled' else result.index_interpolated
        worst = float(np.where(np.isfinite(searched), searched, 50.0).max())
        count[0] += 1
        if worst + penalty < best_value[0]:
            best_value[0] = worst + penalty
            print(
                f'evaluation {count[0]}: {best_value[0]:.4f} at {np.round(np.exp(x), 4).tolist()}',
                flush=True,
            )
        if verbose:
            print(
                'grid indices',
                [round(float(v), 3) for v in indices[: len(grid)]],
                f'worst of {indices.size} plants',
                round(float(indices.max()), 4),
                f'(interpolated {float(result.index_interpolated.max()):.4f})',
                'nominal',
                round(float(indices[nominal_row]), 4),
                'radius',
                round(radius, 5),
            )
        return worst + penalty

    x0 = np.log(np.array(args.start, dtype=float))
    t0 = time.perf_counter()
    print('start', evaluate(x0, verbose=True), flush=True)
    if args.method == 'nelder-mead':
        res = minimize(
            evaluate,
            x0,
            method='Nelder-Mead',
            options={'maxfev': args.evaluations, 'xatol': 1e-3, 'fatol': 1e-4},
        )
    else:
        width = np.log(30.0)
        bounds = [(v - width, v + width) for v in x0]
        popsize = 15
        res = differential_evolution(
            evaluate,
            bounds,
            seed=0,
            polish=False,
            popsize=popsize,
            maxiter=max(1, args.evaluations // (popsize * len(x0))),
            x0=np.clip(x0, [b[0] for b in bounds], [b[1] for b in bounds]),
            tol=1e-6,
        )
    best = np.exp(res.x)
    print(
        f'best objective ({args.objective}) {res.fun:.4f} after {count[0]} evaluations, '
        f'{time.perf_counter() - t0:.0f} s'
    )
    print('ROBUST_PIDF =', tuple(float(v) for v in best[:4]))
    print('ROBUST_RISE_TIME_S =', float(best[4]))
    evaluate(res.x, verbose=True)
    fb, _ = build_law(args.structure, best, nominal=nominal, dt_s=dt)
    for d in (1, 2):
        worst_radius = max(
            closed_loop_radius(fb, c, delay_samples=d) for c in per_leg_corners(nominal)
        )
        print(f'128 corners, {d} sample(s) of delay: largest spectral radius {worst_radius:.5f}')
    margins = loop_margins(fb, nominal, delay_samples=1, n_points=800)
    print(f'nominal plant, one sample of delay: disk margin {margins.disk_margin:.4f}')


if __name__ == '__main__':
    main()
