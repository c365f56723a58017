"""argparse ``type=`` checkers: a bad value ends the command with one line naming it, before anything starts.

``finite(lo, hi)`` and ``integer(lo, hi)`` build checkers for closed ranges (``None``: unbounded);
``positive`` is a finite number > 0. argparse turns the ``ArgumentTypeError`` into
``micro-platform CMD: error: argument --x: must be ..., got 'nan'`` and exit status 2.
"""

from __future__ import annotations

import argparse
import math
from typing import Callable

__all__ = ['finite', 'integer', 'positive']


def _describe(lo: float | None, hi: float | None, what: str) -> str:
    fmt = (lambda v: str(v)) if what == 'an integer' else (lambda v: f'{v:g}')  # noqa: E731
    if lo is not None and hi is not None:
        return f'{what} in [{fmt(lo)}, {fmt(hi)}]'
    if lo is not None:
        return f'{what} >= {fmt(lo)}'
    if hi is not None:
        return f'{what} <= {fmt(hi)}'
    return what


def finite(lo: float | None = None, hi: float | None = None) -> Callable[[str], float]:
    """Checker for a finite float in [lo, hi]."""
    want = _describe(lo, hi, 'a finite number')

    def check(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'must be {want}, got {text!r}') from None
        if not math.isfinite(value) or (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f'must be {want}, got {text!r}')
        return value

    check.__name__ = 'number'
    return check


def integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """Checker for an integer in [lo, hi]."""
    want = _describe(lo, hi, 'an integer')

    def check(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'must be {want}, got {text!r}') from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f'must be {want}, got {text!r}')
        return value

    check.__name__ = 'integer'
    return check


def positive(text: str) -> float:
    """A finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text!r}') from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text!r}')
    return value
