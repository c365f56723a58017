"""Mixed-sensitivity weights of the paper (eq. 13, Fig. 8).

Per axis (x, y, alpha), first-order weights

.. math::
    W_p(s) = \\frac{b_1 s + b_0}{s + a_0}, \\qquad
    W_T(s) = \\frac{s + 285}{0.0316 s + 219}, \\qquad W_u = 10^{-3},

with ``(b1, b0, a0) = (0.667, 157, 0.01)`` for x and y and ``(0.4, 157, 0.01)`` for alpha.

Notes on eq. (13):

* ``W_p`` has its pole at ``s = -0.01`` (almost an integrator): a DC gain of 157/0.01 = 83.9 dB
  (|S(0)| must be below -84 dB); it is stable, so the synthesis needs no shift. We keep the pole
  where the paper puts it and check the Riccati solutions' conditioning instead (see
  :mod:`mixsyn`).
* ``W_T`` is biproper: ``W_T(0) = 285/219 = 1.30`` (+2.3 dB), ``W_T(inf) = 1/0.0316 = 31.6`` (+30
  dB), corner near 219/0.0316 rad/s; it forces ``|T|`` down at high frequency.
* The H2 problem needs a strictly proper ``r -> z`` path: ``W_p(inf) = b1`` is a feedthrough that
  no strictly proper controller can change, so :func:`mixsyn.generalised_plant` can drop it
  (``h2_feedthrough='drop'``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import control
import numpy as np
from numpy.typing import NDArray

from micro_platform_control.errors import SynthesisError

__all__ = ['FirstOrderWeight', 'PaperWeights', 'ScalarWeight', 'paper_weights']


class ScalarWeight(Protocol):
    """Anything with a scalar state-space realisation (a, b, c, d): a continuous or a discretised
    weight."""

    def state_space(self) -> tuple[float, float, float, float]:
        """Scalar realisation ``(a, b, c, d)``."""
        ...


@dataclass(frozen=True)
class FirstOrderWeight:
    """A first-order weight ``(n1 s + n0) / (d1 s + d0)`` (biproper if n1 != 0, d1 must be > 0)."""

    n1: float
    n0: float
    d1: float
    d0: float

    def __post_init__(self) -> None:
        """Reject non-finite coefficients and an improper or unstable weight."""
        for name in ('n1', 'n0', 'd1', 'd0'):
            if not np.isfinite(getattr(self, name)):
                raise SynthesisError(
                    f'weight coefficient {name} must be finite, got {getattr(self, name)!r}'
                )
        if self.d1 <= 0 or self.d0 <= 0:
            raise SynthesisError(
                f'weight denominator must be {self.d1} s + {self.d0} with both > 0 (stable, '
                'proper)'
            )

    @property
    def pole(self) -> float:
        """The weight's pole, ``-d0/d1`` (rad/s)."""
        return -self.d0 / self.d1

    def state_space(self) -> tuple[float, float, float, float]:
        """Scalar realisation (a, b, c, d): ``x' = a x + b e``, ``w = c x + d e``."""
        a = -self.d0 / self.d1
        d = self.n1 / self.d1
        # (n1 s + n0)/(d1 s + d0) = d + (n0 - d d0)/(d1 s + d0)
        c = (self.n0 - d * self.d0) / self.d1
        return a, 1.0, c, d

    def tf(self) -> control.TransferFunction:
        """The weight as a python-control transfer function."""
        return control.tf([self.n1, self.n0], [self.d1, self.d0])

    def magnitude(self, omega_rad_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """|W(j omega)|."""
        s = 1j * np.asarray(omega_rad_s, dtype=float)
        return np.abs((self.n1 * s + self.n0) / (self.d1 * s + self.d0))


@dataclass(frozen=True)
class PaperWeights:
    """The weights of eq. (13), one entry per axis (x, y, alpha)."""

    performance: tuple[FirstOrderWeight, FirstOrderWeight, FirstOrderWeight]
    complementary: tuple[FirstOrderWeight, FirstOrderWeight, FirstOrderWeight]
    control_effort: tuple[float, float, float]


def paper_weights() -> PaperWeights:
    """W_p, W_T and W_u exactly as printed in eq. (13)."""
    wp_xy = FirstOrderWeight(0.667, 157.0, 1.0, 0.01)
    wp_a = FirstOrderWeight(0.4, 157.0, 1.0, 0.01)
    wt = FirstOrderWeight(1.0, 285.0, 0.0316, 219.0)
    return PaperWeights(
        performance=(wp_xy, wp_xy, wp_a),
        complementary=(wt, wt, wt),
        control_effort=(1e-3, 1e-3, 1e-3),
    )
