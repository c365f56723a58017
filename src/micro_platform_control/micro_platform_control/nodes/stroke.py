"""The fine stroke: the set of poses the fine stage can hold in steady state (no rclpy; SPEC
section 7).

With the plant linear about the operating point (``simulation.PlantSimulator``: the model acts on
``V - voltage_bias``), a constant input ``V`` settles at the pose ``p = G(0) (V - V_bias)``
(relative to the nominal pose), with ``G(0) = N / 49750`` the DC gain of eq. (9) (SI: m/V, m/V,
rad/V). The amplifier accepts ``voltage_min <= V_i <= voltage_max``, so a target pose ``p`` is
inside the fine stroke exactly when

.. math::
    V_{min} \\le V_{bias} + G(0)^{-1} p \\le V_{max} \\quad \\text{(component-wise)}.

That is a parallelepiped in pose space; for 0..10 V around 5 V one axis alone reaches x: +/-125 um
(x = 12.5 um/V (V1 - V2)), y: +/-113 um, alpha: +/-5.56 mrad (0.318 deg). Targets outside it are
rejected by the fine controller with a warning. There is no margin for transients: a step inside
the stroke may still saturate briefly (counted in diagnostics).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control.experiments import AXES
from micro_platform_control.plant import PlantParameters

__all__ = ['FineStroke']


@dataclass(frozen=True)
class FineStroke:
    """Steady-state reachability check for a pose target (see module docstring).

    Attributes
    ----------
    dc_gain : ndarray, shape (3, 3)
        G(0) in SI (pose units per volt).
    voltage_bias, voltage_min, voltage_max : float
        Operating point and amplifier range (V).
    pose_offset : ndarray, shape (3,)
        Pose at the operating point (m, m, rad).
    """

    dc_gain: NDArray[np.float64]
    voltage_bias: float = 5.0
    voltage_min: float = 0.0
    voltage_max: float = 10.0
    pose_offset: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def nominal(
        cls, *, voltage_bias: float = 5.0, voltage_min: float = 0.0, voltage_max: float = 10.0
    ) -> FineStroke:
        """Stroke of the nominal plant (eq. 9 DC gain)."""
        return cls(
            dc_gain=np.asarray(PlantParameters().dc_gain, dtype=float),
            voltage_bias=voltage_bias,
            voltage_min=voltage_min,
            voltage_max=voltage_max,
        )

    def steady_volts(self, pose: ArrayLike) -> NDArray[np.float64]:
        """Absolute voltages that hold ``pose`` in steady state: V_bias + G(0)^-1 (p - offset)."""
        p = np.asarray(pose, dtype=float).reshape(3) - np.asarray(self.pose_offset, dtype=float)
        return self.voltage_bias + np.linalg.solve(self.dc_gain, p)

    def violation(self, pose: ArrayLike) -> str | None:
        """None if ``pose`` is inside the stroke, else a message naming the pose and the first leg
        out of range."""
        v = self.steady_volts(pose)
        p = np.asarray(pose, dtype=float).reshape(3)
        for i, vi in enumerate(v):
            if not (self.voltage_min - 1e-12 <= vi <= self.voltage_max + 1e-12):
                text = ', '.join(f'{a}={val:.6g}' for a, val in zip(AXES, p))
                return (
                    f'pose ({text}) (m, m, rad) is outside the fine stroke: it needs V{i + 1} = '
                    f'{vi:.3f} V '
                    f'in steady state, outside [{self.voltage_min}, {self.voltage_max}] V'
                )
        return None
