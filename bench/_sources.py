"""Puts this repository's package sources first on ``sys.path`` and ``PYTHONPATH`` (the node
processes a benchmark starts import them too) and keeps discovery on this host.

Imported first by the bench scripts that start node processes from the source tree (``python
bench/<script>.py``; bench/ is then ``sys.path[0]``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = [
    str(ROOT / 'src' / p)
    for p in (
        'micro_platform_control',
        'micro_platform_sim',
        'micro_platform_hw',
        'micro_platform_bringup',
    )
]
sys.path[:0] = SOURCES
os.environ['PYTHONPATH'] = os.pathsep.join(SOURCES + [os.environ.get('PYTHONPATH', '')])
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
