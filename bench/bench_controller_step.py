"""Microseconds per RuntimeController.step() for each law, against a plain numpy A@x + B@e
baseline.

Both are measured in the same run, interleaved, so the ratio is meaningful on a shared machine. The
baseline is the bare law arithmetic with fresh arrays (``x = a @ x + b @ e; u = c @ x + d @ e``);
the controller adds input validation, the error, bias, saturation, anti-windup and bookkeeping but
allocates no arrays.

usage: python bench/bench_controller_step.py [--steps 20000] [--repeats 5] [--rate-hz 1000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'src' / 'micro_platform_control'))

from micro_platform_control.control.laws import design_laws  # noqa: E402
from micro_platform_control.control.runtime import RuntimeController  # noqa: E402


def _baseline(law, errors: np.ndarray) -> float:
    a, b, c, d = law.a, law.b, law.c, law.d
    x = np.zeros(law.n_states)
    t0 = time.perf_counter()
    for e in errors:
        u = c @ x + d @ e
        x = a @ x + b @ e
    elapsed = time.perf_counter() - t0
    assert np.all(np.isfinite(u))
    return elapsed / len(errors) * 1e6


def _controller(laws, name: str, refs: np.ndarray, meas: np.ndarray) -> float:
    ctl = RuntimeController(laws, active=name)
    step = ctl.step
    t0 = time.perf_counter()
    for r, y in zip(refs, meas):
        step(r, y)
    elapsed = time.perf_counter() - t0
    return elapsed / len(refs) * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument('--steps', type=int, default=20000)
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--rate-hz', type=float, default=1000.0)
    args = parser.parse_args()
    laws = design_laws(loop_rate_hz=args.rate_hz)
    rng = np.random.default_rng(0)
    refs = rng.normal(0.0, 1e-8, (args.steps, 3))
    meas = rng.normal(0.0, 1e-8, (args.steps, 3))
    errors = refs - meas
    print(
        f'{len(laws)} laws at {args.rate_hz:g} Hz, {args.steps} steps x {args.repeats} repeats '
        '(best of)'
    )
    print(f"{'law':<10} {'states':>6} {'step() us':>10} {'numpy us':>9} {'ratio':>6}")
    for name, law in laws.items():
        ours, base = [], []
        for _ in range(args.repeats):
            base.append(_baseline(law, errors))
            ours.append(_controller(laws, name, refs, meas))
        b, o = min(base), min(ours)
        print(f'{name:<10} {law.n_states:>6} {o:>10.2f} {b:>9.2f} {o / b:>6.2f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
