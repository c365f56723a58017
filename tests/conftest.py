"""Shared test configuration: tests import the project's source tree (not a stale install)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# One BLAS thread per test process (and its children): the project's matrices are small, and on the shared 2-core
# machine competing BLAS threads made a 9x9 matrix exponential 200x slower and a margin test time out
# (docs/benchmarks.md). Effective only before numpy is first imported, which is why it is here.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

ROOT = Path(__file__).resolve().parents[1]
SRC_PACKAGES = [ROOT / 'src' / name for name in ('micro_platform_control', 'micro_platform_sim', 'micro_platform_hw',
                                                   'micro_platform_bringup')]
for path in reversed(SRC_PACKAGES):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))
# child processes started by tests see the same source tree
os.environ['PYTHONPATH'] = os.pathsep.join([str(p) for p in SRC_PACKAGES] + [os.environ.get('PYTHONPATH', '')])
