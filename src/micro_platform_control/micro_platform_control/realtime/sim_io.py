"""A simulated device for the inner loop: the sampled plant on its own wall-clock grid, like a
DAC/encoder board.

The plant (:class:`~micro_platform_control.simulation.PlantSimulator`) advances one period per tick
of its own grid ``t_p + j T`` (time from the clock the loop uses). A voltage written during a
period is applied from the next tick on (the newest one written before that tick), and held
(zero-order hold) until another one is applied; a read returns the scales of the plant state at the
last tick. Put the ticks half a period before the loop's sample times (``start_ns = t_0 - T/2``),
as :class:`~.runner.InnerLoopThread` does, so that jitter of up to half a period changes nothing.
So a loop that reads at tick k and writes before tick k + 1 has exactly one sample of computation
delay, the delay the ``*_d1`` laws are designed for, and a late loop adds whole samples, as a board
would. With every tick served in time the run equals ``closed_loop.simulate(...,
extra_delay_samples=1)`` sample for sample (tested).
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.kinematics import ScaleGeometry, scales_from_pose
from micro_platform_control.realtime.timing import Clock
from micro_platform_control.simulation import PlantSimulator

__all__ = ['SimulatedDevice']


class SimulatedDevice:
    """See the module docstring.

    Parameters
    ----------
    simulator : PlantSimulator
        Its ``dt_s`` is the device period.
    clock : Clock
        Shared with the loop (real or scripted).
    start_ns : int, keyword-only
        Time of the plant's first tick (default: now).
    """

    def __init__(
        self,
        simulator: PlantSimulator,
        clock: Clock,
        *,
        start_ns: int | None = None,
        scale_geometry: ScaleGeometry | None = None,
    ) -> None:
        self.sim = simulator
        self.clock = clock
        self.period_ns = int(round(simulator.dt_s * 1e9))
        self.tick_ns = clock.now_ns() if start_ns is None else int(start_ns)
        self.applied = np.full(3, simulator.voltage_bias)
        self._writes: deque[tuple[int, NDArray[np.float64]]] = deque(maxlen=64)
        self.geometry = scale_geometry if scale_geometry is not None else ScaleGeometry()
        self.ticks = 0

    def _catch_up(self, now_ns: int) -> None:
        """Advance the plant over every period that ended by ``now_ns``; a voltage written before a
        period began is applied over it."""
        while self.tick_ns + self.period_ns <= now_ns:
            while self._writes and self._writes[0][0] < self.tick_ns:
                self.applied[:] = self._writes.popleft()[1]
            self.sim.advance(self.applied)
            self.tick_ns += self.period_ns
            self.ticks += 1

    def read(self) -> NDArray[np.float64]:
        """Scales (m) of the plant at the last tick."""
        self._catch_up(self.clock.now_ns())
        return scales_from_pose(self.sim.output(), self.geometry)

    def write(self, volts: NDArray[np.float64]) -> None:
        """Voltage to apply from the next tick."""
        now = self.clock.now_ns()
        self._catch_up(now)
        self._writes.append((now, np.array(volts, dtype=float)))
