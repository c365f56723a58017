"""Strict JSON on stdout for every ``--json``: no NaN or Infinity, which JSON does not have.

A non-finite float (a standard error that could not be computed, a settling time that never came)
is printed as ``null``; numpy scalars and arrays become plain numbers and lists. ``json.dumps``
then runs with ``allow_nan=False``, so anything non-finite that slipped through is an error, never
invalid output.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

__all__ = ['strict_json', 'finite_or_null']


def finite_or_null(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None, recursively (dicts, lists, tuples,
    numpy)."""
    if isinstance(value, dict):
        return {k: finite_or_null(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_null(v) for v in value]
    if isinstance(value, np.ndarray):
        return finite_or_null(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def strict_json(value: Any, *, indent: int | None = 2) -> str:
    """One strict JSON text of ``value`` (module docstring)."""
    return json.dumps(finite_or_null(value), indent=indent, allow_nan=False)
