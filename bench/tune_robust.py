"""Reproduce the feedback gains of the ``robust`` law: worst-case search over the 18-plant grid.

Objective: the worst eq.-(12) Index over the 18 perturbed plants (``control.uncertainty.perturbation_grid``),
plus ``--sampled N`` plants drawn from the same box (``control.uncertainty.sampled_plants``), of the two-DOF law
"minimum-jerk feedforward of duration T_r + decoupled PIDF feedback", simulated at the
loop rate with one sample of computation delay, plus a penalty unless the loop is stable with a margin
(spectral radius < 0.995) on all 128 per-leg corner plants with one and two samples of delay. Nelder-Mead
over log(kp, ki, kd, tf, T_r) from the given start. Every evaluation simulates all plants at once
(``control.batch.batch_index``: the same closed loop as ``table2.run_law``, vectorised across plants).

    .venv/bin/python bench/tune_robust.py --evaluations 150 [--sampled 2000]

prints the best point; the defaults of ``control.pid.ROBUST_PIDF`` / ``ROBUST_RISE_TIME_S`` came from it.

    .venv/bin/python bench/tune_robust.py --structure smith --loop-rate-hz 1000 --start 3 1000 0.005 5e-4 0.015

the same search for a 1 kHz law with the PIDF inside a discrete Smith predictor for the one sample of delay
(``control.predictor``); it has found no law that meets the target yet (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

# one BLAS thread: the small matrix products here run hundreds of times slower when BLAS threads compete
# for the 2 shared cores (measured: a 9x9 expm 13.6 ms instead of 0.06 ms at load average 9)
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402
from scipy.optimize import differential_evolution, minimize  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'src' / 'micro_platform_control'))

from micro_platform_control.control.feedforward import smooth_step_feedforward  # noqa: E402
from micro_platform_control.control.pid import ROBUST_PIDF, ROBUST_RISE_TIME_S, pidf_controller  # noqa: E402
from micro_platform_control.control.predictor import smith_predictor_pidf  # noqa: E402
from micro_platform_control.control.runtime import discrete_law, discretise  # noqa: E402
from micro_platform_control.control.batch import PlantBatch, batch_index  # noqa: E402
from micro_platform_control.control.two_dof import two_dof_law  # noqa: E402
from micro_platform_control.control.uncertainty import (closed_loop_radius, per_leg_corners,  # noqa: E402
                                                         perturbation_grid, sampled_plants)
from micro_platform_control.experiments import paper_steps  # noqa: E402
from micro_platform_control.plant import PlantParameters  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--loop-rate-hz', type=float, default=10000.0)
    parser.add_argument('--evaluations', type=int, default=150)
    parser.add_argument('--start', type=float, nargs=5, default=[*ROBUST_PIDF, ROBUST_RISE_TIME_S],
                        metavar=('KP', 'KI', 'KD', 'TF_S', 'RISE_S'))
    parser.add_argument('--method', choices=('nelder-mead', 'differential-evolution'), default='nelder-mead',
                        help='local search from --start, or a global search within 1/30..30x of --start (seeded)')
    parser.add_argument('--structure', choices=('pidf', 'smith'), default='pidf',
                        help='feedback: decoupled PIDF (the 10 kHz robust law) or PIDF in a Smith predictor (1 kHz)')
    parser.add_argument('--sampled', type=int, default=0, metavar='N',
                        help='also take the worst case over N plants sampled from the grid box (seed 0)')
    args = parser.parse_args()
    dt = 1.0 / args.loop_rate_hz
    nominal = PlantParameters()
    grid = perturbation_grid(nominal)
    plant_params = [g.params for g in grid] + (sampled_plants(args.sampled, seed=0) if args.sampled > 0 else [])
    plants = PlantBatch.from_params(plant_params, dt_s=dt)
    corners = per_leg_corners(nominal)
    schedule = paper_steps(hold_s=0.06)
    count = [0]

    def evaluate(x: np.ndarray, verbose: bool = False) -> float:
        kp, ki, kd, tf, rise = np.exp(x)
        try:
            if args.structure == 'smith':
                fb = discrete_law(smith_predictor_pidf(nominal, dt_s=dt, delay_samples=1, kp=kp, ki=ki, kd=kd, tf_s=tf),
                                  name='fb')
            else:
                fb = discretise(pidf_controller(nominal, kp=kp, ki=ki, kd=kd, tf_s=tf), name='fb', dt_s=dt)
            ff = smooth_step_feedforward(dt_s=dt, rise_time_s=rise, delay_samples=1, params=nominal)
        except Exception:  # noqa: BLE001 - an infeasible point of the search
            return 1e3
        radius = max(closed_loop_radius(fb, c, delay_samples=d) for c in corners for d in (1, 2))
        penalty = 0.0 if radius < 0.995 else 10.0 + 100.0 * (radius - 0.995)
        law = two_dof_law(feedback=fb, feedforward=ff, name='robust')
        result = batch_index(law, plants, schedule, extra_delay_samples=1)
        indices = np.where(np.isfinite(result.index), result.index, 50.0)
        worst = float(indices.max())
        count[0] += 1
        if verbose:
            print('grid indices', [round(float(v), 3) for v in indices[:len(grid)]],
                  f'worst of {indices.size} plants', round(worst, 4), 'radius', round(radius, 5))
        return worst + penalty

    x0 = np.log(np.array(args.start, dtype=float))
    t0 = time.perf_counter()
    print('start', evaluate(x0, verbose=True), flush=True)
    if args.method == 'nelder-mead':
        res = minimize(evaluate, x0, method='Nelder-Mead',
                       options={'maxfev': args.evaluations, 'xatol': 1e-3, 'fatol': 1e-4})
    else:
        width = np.log(30.0)
        res = differential_evolution(evaluate, [(v - width, v + width) for v in x0], seed=0, polish=False,
                                     maxiter=max(1, args.evaluations // 75), popsize=15, x0=x0, tol=1e-4)
    best = np.exp(res.x)
    print(f'best worst-case Index {res.fun:.4f} after {count[0]} evaluations, {time.perf_counter() - t0:.0f} s')
    print('ROBUST_PIDF =', tuple(float(v) for v in best[:4]))
    print('ROBUST_RISE_TIME_S =', float(best[4]))
    evaluate(res.x, verbose=True)


if __name__ == '__main__':
    main()
