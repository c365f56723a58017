"""Closed-loop simulation of a runtime controller with the sampled plant (the node graph's
lockstep, offline).

Per sample k (zero computation delay, exactly what the lockstep graph does: scales_k -> pose_k ->
voltage_k -> plant advances)::

    y_k = simulator.output();   u_k = controller.step(ref_k, y_k);   simulator.advance(u_{k - delay})

``extra_delay_samples`` inserts whole samples of delay between the controller and the plant (the
first outputs of the delay line are the bias voltage).
"""  # noqa: E501

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.control.runtime import RuntimeController
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.experiments import StepSchedule

__all__ = ['ClosedLoopResult', 'SampledPlant', 'simulate']


class SampledPlant(Protocol):
    """What :func:`simulate` needs of a plant: a
    :class:`~micro_platform_control.simulation.PlantSimulator`, or anything that samples like
    it."""

    @property
    def dt_s(self) -> float:
        """Sample time (s)."""
        ...

    def output(self) -> NDArray[np.float64]:
        """The measurement at the current sample (SI)."""
        ...

    def advance(self, volts: NDArray[np.float64]) -> None:
        """Hold ``volts`` over one sample."""
        ...

    def reset(self) -> None:
        """Back to rest at the start."""
        ...


@dataclass(frozen=True)
class ClosedLoopResult:
    """Sampled closed-loop run: ``times_s`` (N,), ``reference``, ``outputs`` and ``volts`` (N, 3),
    SI / V."""

    times_s: NDArray[np.float64]
    reference: NDArray[np.float64]
    outputs: NDArray[np.float64]
    volts: NDArray[np.float64]
    controller: str
    saturation_count: int
    rejected_count: int


def simulate(
    schedule: StepSchedule,
    *,
    controller: RuntimeController,
    simulator: SampledPlant,
    dt_s: float,
    extra_delay_samples: int = 0,
    reset: bool = True,
) -> ClosedLoopResult:
    """Run ``schedule`` through ``controller`` and ``simulator`` at ``dt_s``.

    Parameters
    ----------
    schedule : StepSchedule
    controller : RuntimeController, keyword-only
    simulator : SampledPlant, keyword-only
        A :class:`~micro_platform_control.simulation.PlantSimulator`, or anything that samples
        like it.
    dt_s : float, keyword-only
        Loop period; must equal the controller's and the simulator's.
    extra_delay_samples : int, keyword-only
        Whole samples of delay between controller output and plant input.
    reset : bool, keyword-only
        Reset controller and simulator first (default).

    Returns
    -------
    ClosedLoopResult
    """
    if not np.isclose(dt_s, controller.dt_s, rtol=1e-12) or not np.isclose(
        dt_s, simulator.dt_s, rtol=1e-12
    ):
        raise InvalidInputError(
            f'dt_s={dt_s} must match the controller ({controller.dt_s}) and the simulator '
            f'({simulator.dt_s})'
        )
    if extra_delay_samples < 0:
        raise InvalidInputError(f'extra_delay_samples must be >= 0, got {extra_delay_samples}')
    if reset:
        controller.reset()
        simulator.reset()
    sat0, rej0 = controller.saturation_count, controller.rejected_count
    ref = schedule.reference_at_samples(dt_s)
    n = ref.shape[0]
    outputs = np.empty((n, 3))
    volts = np.empty((n, 3))
    line = [np.full(3, controller.voltage_bias) for _ in range(extra_delay_samples)]
    for k in range(n):
        y = simulator.output()
        outputs[k] = y
        u = controller.step(ref[k], y)
        volts[k] = u
        if line:
            line.append(u.copy())
            simulator.advance(line.pop(0))
        else:
            simulator.advance(u)
    return ClosedLoopResult(
        times_s=np.arange(n, dtype=np.float64) * dt_s,
        reference=ref,
        outputs=outputs,
        volts=volts,
        controller=controller.active,
        saturation_count=controller.saturation_count - sat0,
        rejected_count=controller.rejected_count - rej0,
    )
