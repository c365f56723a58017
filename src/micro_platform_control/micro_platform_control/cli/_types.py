"""argparse ``type=`` checkers shared by the subcommands: a bad value ends the command with one
line naming it, before anything starts (argparse prints ``micro-platform CMD: error: argument --x:
must be ..., got 'nan'`` and exits with status 2)."""

from __future__ import annotations

import argparse
import math

__all__ = ['positive']


def positive(text: str) -> float:
    """A finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text!r}') from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text!r}')
    return value
