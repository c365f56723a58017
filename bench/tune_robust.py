"""Reproduce the gains of the ``robust`` law: worst-case search over the 18-plant grid.

Objective: the worst eq.-(12) Index over the 18 perturbed plants
(``control.uncertainty.perturbation_grid``), plus ``--sampled N`` plants drawn from the same box
(``control.uncertainty.sampled_plants``), simulated at the loop rate with one sample of computation
delay, plus a penalty unless the loop is stable with a margin (spectral radius < 0.995) on all 128
per-leg corner plants with one and two samples of delay (and, with ``--min-disk-margin``, unless
the feedback keeps that disk margin on the nominal plant with one sample). Every evaluation
simulates all plants at once (``control.batch.batch_index``: the same closed loop as
``table2.run_law``, vectorised across plants). Three structures:

* ``pidf`` (the 10 kHz law): "minimum-jerk feedforward of duration T_r + decoupled PIDF feedback",
  searched over log(kp, ki, kd, tf, T_r);

      .venv/bin/python bench/tune_robust.py --evaluations 150 [--sampled 2000]

  gave ``control.pid.ROBUST_PIDF`` / ``ROBUST_RISE_TIME_S``.
* ``observer`` (the 1 kHz law, ``control.observer``): state feedback on the delay-augmented model
  with an input-disturbance observer, searched over log(w_c, zeta_c, w_3, w_o1, w_o2, w_o3) (its
  poles, rad/s);

      .venv/bin/python bench/tune_robust.py --structure observer --loop-rate-hz 1000 \
          --method differential-evolution --evaluations 6000

  gave the feedback of ``control.observer.ROBUST_1KHZ_POLES`` before it had a reference model.
* ``observer-reference`` (the 1 kHz law, two degrees of freedom): the same feedback plus the
  reference model of ``control.observer.ReferencePoles``, searched over the six feedback poles and
  log(w_r, zeta_r, w_r3);

      .venv/bin/python bench/tune_robust.py --structure observer-reference --loop-rate-hz 1000 \
          --method differential-evolution --evaluations 6000

  gave ``control.observer.ROBUST_1KHZ_POLES``. The reference model does not enter the loop, so the
  corners are checked on the feedback alone (``observer_law`` without the reference model).
"""

from __future__ import annotations

import argparse
import dataclasses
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
from micro_platform_control.control.observer import (  # noqa: E402
    ROBUST_1KHZ_POLES,
    ObserverPoles,
    ReferencePoles,
    observer_law,
)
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
from micro_platform_control.experiments import paper_steps  # noqa: E402
from micro_platform_control.plant import PlantParameters  # noqa: E402
from micro_platform_control.simulation import zoh_discretise  # noqa: E402


#: Search box of the global search for each structure (log-uniform between the bounds).
OBSERVER_BOX = (
    (100.0, 3000.0),
    (0.3, 0.99),
    (50.0, 3000.0),
    (50.0, 5000.0),
    (50.0, 5000.0),
    (50.0, 5000.0),
)
#: The reference model's (w_r, zeta_r, w_r3) box of the ``observer-reference`` search, after the
#: feedback's six.
REFERENCE_BOX = (
    (100.0, 4000.0),
    (0.3, 1.5),
    (50.0, 4000.0),
)
#: Number of values of a point of each structure (``--start``).
STRUCTURE_SIZE = {'pidf': 5, 'observer': 6, 'observer-reference': 9}


def _legs_alike(label: str) -> bool:
    """True for a corner label (``per_leg_corners``) whose three legs have the same factors."""
    match = re.match(r'k x\((.*?)\), c x\((.*?)\)', label)
    return match is not None and all(len(set(g.split(', '))) == 1 for g in match.groups())


def build_law(
    structure: str, values: np.ndarray, *, nominal: PlantParameters, dt_s: float
) -> tuple[DiscreteLaw, DiscreteLaw]:
    """(feedback part, whole law) of ``structure`` at the point ``values`` (module docstring)."""
    if structure in ('observer', 'observer-reference'):
        wc, zc, w3, wo1, wo2, wo3 = (float(v) for v in values[:6])
        feedback = ObserverPoles(wc, zc, w3, (wo1, wo2, wo3))
        fb = observer_law(nominal, feedback, dt_s=dt_s)
        if structure == 'observer':
            return fb, fb
        wr, zr, wr3 = (float(v) for v in values[6:])
        poles = dataclasses.replace(feedback, reference=ReferencePoles(wr, zr, wr3))
        return fb, observer_law(nominal, poles, dt_s=dt_s)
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
        help='start point: KP KI KD TF_S RISE_S (pidf), W_C ZETA_C W_3 W_O1 W_O2 W_O3 '
        '(observer), the same and W_R ZETA_R W_R3 (observer-reference); default: the '
        'registered law',
    )
    parser.add_argument(
        '--method',
        choices=('nelder-mead', 'differential-evolution'),
        default='nelder-mead',
        help='local search from --start, or a global search (seeded): within 1/30..30x of '
        '--start (pidf), or over OBSERVER_BOX (observer; and REFERENCE_BOX: '
        'observer-reference)',
    )
    parser.add_argument(
        '--structure',
        choices=tuple(STRUCTURE_SIZE),
        default='pidf',
        help='decoupled PIDF with smooth feedforward (the 10 kHz robust law), the '
        'observer-based law, or the observer-based law with a reference model (1 kHz)',
    )
    parser.add_argument(
        '--objective',
        choices=('sampled', 'interpolated'),
        default='sampled',
        help='worst Index with settling times at the sample (the reported one; it moves in steps '
        'of one sample, which stalls a local search) or at the interpolated band crossing '
        '(continuous: for Nelder-Mead); the result is reported with both',
    )
    parser.add_argument(
        '--min-disk-margin',
        type=float,
        default=0.0,
        metavar='ALPHA',
        help='also penalise a feedback whose balanced disk margin on the nominal plant with one '
        'sample of delay is below ALPHA (200 frequencies in the search, 800 as table2 at the '
        'end; default 0: no margin asked)',
    )
    parser.add_argument(
        '--sampled',
        type=int,
        default=0,
        metavar='N',
        help='also take the worst case over N plants sampled from the grid box (seed 0)',
    )
    args = parser.parse_args()
    if args.start is None:
        p = ROBUST_1KHZ_POLES
        observer = [p.control_rad_s, p.control_damping, p.control_real_rad_s, *p.observer_rad_s]
        ref = p.reference
        args.start = {
            'pidf': [*ROBUST_PIDF, ROBUST_RISE_TIME_S],
            'observer': observer,
            # without a registered reference model: the controller's own poles
            'observer-reference': observer
            + (
                [ref.rad_s, ref.damping, ref.real_rad_s]
                if ref is not None
                else [p.control_rad_s, p.control_damping, p.control_real_rad_s]
            ),
        }[args.structure]
    expected = STRUCTURE_SIZE[args.structure]
    if len(args.start) != expected:
        parser.error(
            f'--start takes {expected} values for --structure {args.structure}, got '
            f'{len(args.start)}'
        )
    dt = 1.0 / args.loop_rate_hz
    nominal = PlantParameters()
    grid = perturbation_grid(nominal)
    nominal_row = [g.label for g in grid].index('wn x1, zeta x1, numerator')
    plant_params = [g.params for g in grid] + (
        sampled_plants(args.sampled, seed=0) if args.sampled > 0 else []
    )
    plants = PlantBatch.from_params(plant_params, dt_s=dt)
    all_corners = per_leg_corners(nominal)
    if args.structure != 'pidf':
        # the observer laws are one scalar law per axis through G(0)^-1, and the legs are
        # independent: in leg coordinates each corner's loop is three scalar loops, one per leg, so
        # the largest radius over the 128 is the largest over the 8 corners whose legs are all
        # alike (checked on all 128 at the end; tests/test_control_observer.py)
        all_corners = [c for c in all_corners if _legs_alike(c.label)]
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
            # adaptive coefficients (Gao and Han) for the nine values of observer-reference, where
            # the standard ones stall; the five- and six-value searches keep the standard ones
            # they were run with
            options={
                'maxfev': args.evaluations,
                'xatol': 1e-3,
                'fatol': 1e-4,
                'adaptive': len(x0) > 6,
            },
        )
    else:
        if args.structure in ('observer', 'observer-reference'):
            box = OBSERVER_BOX + (REFERENCE_BOX if args.structure == 'observer-reference' else ())
            bounds = [(float(np.log(lo)), float(np.log(hi))) for lo, hi in box]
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
    if args.structure in ('observer', 'observer-reference'):
        reference = (
            f', reference=ReferencePoles(rad_s={best[6]:.1f}, damping={best[7]:.3f}, '
            f'real_rad_s={best[8]:.1f})'
            if args.structure == 'observer-reference'
            else ''
        )
        print(
            f'ROBUST_1KHZ_POLES = ObserverPoles(control_rad_s={best[0]:.1f}, '
            f'control_damping={best[1]:.3f}, '
            f'control_real_rad_s={best[2]:.1f}, observer_rad_s=({best[3]:.1f}, {best[4]:.1f}, '
            f'{best[5]:.1f}){reference})'
        )
    else:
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
