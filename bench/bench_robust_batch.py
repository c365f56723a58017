"""Benchmark: worst-case Index of one law over many sampled plants, batched vs the per-plant loop,
one run.

* **batch**: ``control.batch.batch_index`` on N plants drawn by
  ``control.uncertainty.sampled_plants`` (wn, zeta within +/-30 %, numerator or DC gain kept),
  including building the N discrete plants;
* **per-plant loop**: ``control.table2.run_law`` (runtime controller + plant simulator + step
  metrics, what Table II and the robustness report use) on the first K of the same plants; its time
  for N plants is K's time scaled by N / K (running it on all N would take an hour for the 10 kHz
  robust law).

The loop's Index values are compared with the batch's on those K plants (equal to 1e-9 relative).

Usage: ``.venv/bin/python bench/bench_robust_batch.py [--plants 10000] [--loop-plants 40] [--law
robust]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault(
    'OPENBLAS_NUM_THREADS', '1'
)  # see tune_robust.py: small products, shared cores

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'src' / 'micro_platform_control'))

from micro_platform_control.control.batch import PlantBatch, batch_index  # noqa: E402
from micro_platform_control.control.laws import DEFAULT_OPTIONS, LAW_REGISTRY, design_laws  # noqa: E402
from micro_platform_control.control.table2 import run_law  # noqa: E402
from micro_platform_control.control.uncertainty import sampled_plants  # noqa: E402
from micro_platform_control.experiments import paper_steps  # noqa: E402
from micro_platform_control.plant import PlantParameters  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        '--plants', type=int, default=10000, help='plants in the batch (default 10000)'
    )
    parser.add_argument(
        '--loop-plants', type=int, default=40, help='plants run one by one (default 40)'
    )
    parser.add_argument('--law', default='robust', help='law of the registry (default robust)')
    parser.add_argument('--loop-rate-hz', type=float, default=10000.0)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    nominal = PlantParameters()
    laws = design_laws(loop_rate_hz=args.loop_rate_hz, params=nominal, names=(args.law,))
    law = laws[args.law]
    delay = LAW_REGISTRY[args.law].design_delay_samples(dict(DEFAULT_OPTIONS))
    schedule = paper_steps(hold_s=0.06)
    plants = sampled_plants(args.plants, seed=args.seed)
    n_samples = schedule.reference_at_samples(law.dt_s).shape[0]
    print(
        f'law {args.law} ({law.n_states} states) at {args.loop_rate_hz:g} Hz, computation delay '
        f'{delay}, '
        f'{n_samples} samples per plant (paper steps, hold 0.06 s), {args.plants} plants (seed '
        f'{args.seed})'
    )

    t = time.perf_counter()
    batch = batch_index(
        law, PlantBatch.from_params(plants, dt_s=law.dt_s), schedule, extra_delay_samples=delay
    )
    t_batch = time.perf_counter() - t
    worst = int(np.argmax(batch.index))
    p = plants[worst]
    print(
        f'batch      {t_batch:8.2f} s for {args.plants} plants ({t_batch / args.plants * 1e3:.3f} '
        'ms per plant); '
        f'worst-case Index {batch.worst:.4f} at wn {p.natural_frequency_rad_s:.1f} rad/s, '
        f'zeta {p.damping_ratio:.4f}; not settled: {int(np.sum(~np.isfinite(batch.index)))}'
    )

    k = min(args.loop_plants, args.plants)
    t = time.perf_counter()
    ref = np.array(
        [
            run_law(
                args.law,
                laws,
                schedule=schedule,
                params=nominal,
                sim_params=q,
                extra_delay_samples=delay,
            ).index
            for q in plants[:k]
        ]
    )
    t_loop = time.perf_counter() - t
    per_plant = t_loop / k
    finite = np.isfinite(ref)
    rel = (
        float(np.max(np.abs(batch.index[:k][finite] - ref[finite]) / np.abs(ref[finite])))
        if finite.any()
        else 0.0
    )
    print(
        f'loop       {t_loop:8.2f} s for {k} plants ({per_plant * 1e3:.1f} ms per plant); for '
        f'{args.plants}: '
        f'{per_plant * args.plants:.0f} s (scaled)'
    )
    print(
        f'ratio per plant: batch {per_plant * args.plants / t_batch:.0f}x faster; Index on the '
        f'{k} common '
        f'plants equal to {rel:.1e} relative (inf at the same plants: '
        f'{bool(np.array_equal(np.isinf(ref), np.isinf(batch.index[:k])))})'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
