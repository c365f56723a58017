"""Exception hierarchy of the micro platform control packages.

Every error the project raises on purpose derives from :class:`MicroPlatformError`, so a command
line or a node can catch the whole family and print one clear line. Subclasses also derive from the
closest builtin (``ValueError``, ``RuntimeError``) so that callers that only know the builtins
still behave sensibly.
"""

from __future__ import annotations

__all__ = [
    'MicroPlatformError',
    'ModelError',
    'KinematicsError',
    'UnreachablePoseError',
    'ConvergenceError',
    'SynthesisError',
    'ControllerError',
    'InvalidInputError',
    'BagError',
    'HardwareError',
]


class MicroPlatformError(Exception):
    """Base class of every error raised on purpose by this project."""


class ModelError(MicroPlatformError, ValueError):
    """A plant model was asked for with inconsistent or non-physical parameters."""


class KinematicsError(MicroPlatformError, ValueError):
    """A kinematics computation cannot be carried out."""


class UnreachablePoseError(KinematicsError):
    """A pose lies outside the reachable set of the mechanism (a leg cannot close)."""


class ConvergenceError(KinematicsError):
    """An iterative kinematics solve did not converge."""


class SynthesisError(MicroPlatformError, RuntimeError):
    """A controller synthesis failed or produced an unusable law."""


class ControllerError(MicroPlatformError, ValueError):
    """A runtime controller was configured or driven incorrectly."""


class InvalidInputError(MicroPlatformError, ValueError):
    """A command, parameter or measurement holds a value that is not accepted (NaN, Inf, out of
    range)."""


class BagError(MicroPlatformError, RuntimeError):
    """A bag cannot be read or written as asked."""


class HardwareError(MicroPlatformError, RuntimeError):
    """A hardware driver or link failed."""
