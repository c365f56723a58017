"""A step experiment through the real-time inner loop on the wall clock, and its offline
prediction.

:func:`run_realtime_steps` runs a :class:`~micro_platform_control.experiments.StepSchedule` through
:class:`~.runner.InnerLoopThread` against a device (:class:`~.sim_io.SimulatedDevice` by default,
or any ``read``/``write`` pair such as the hardware bridge's), switching the reference when the
loop reaches each command's sample, and measures the recorded response with the bag analysis
(:mod:`analysis.steps`) exactly as ``micro-platform analyze`` would. :func:`predicted_index` is the
same experiment offline (:func:`control.closed_loop.simulate` with the law's design delay), the
number a real-time run should reach.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.analysis.run import RunData
from micro_platform_control.analysis.steps import measure_steps, run_index
from micro_platform_control.control.closed_loop import SampledPlant
from micro_platform_control.control.laws import DEFAULT_OPTIONS, LAW_REGISTRY, design_laws
from micro_platform_control.control.runtime import RuntimeController
from micro_platform_control.control.table2 import run_law
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.experiments import StepSchedule
from micro_platform_control.kinematics import pose_from_scales, scales_from_pose
from micro_platform_control.plant import PlantParameters
from micro_platform_control.realtime.inner_loop import InnerLoop, SupervisorLimits
from micro_platform_control.realtime.runner import InnerLoopThread
from micro_platform_control.realtime.sim_io import SimulatedDevice
from micro_platform_control.realtime.timing import MonotonicClock, RealtimeSettings
from micro_platform_control.simulation import PlantSimulator

__all__ = [
    'QuantisedScales',
    'RealtimeRun',
    'predicted_index',
    'run_realtime_steps',
    'telemetry_as_run',
]


class QuantisedScales:
    """A sampled plant read as a device reads it: through its scales, in whole counts.

    ``output()`` is ``pose_from_scales(resolution_m * round(scales_from_pose(y) / resolution_m))``
    of the wrapped plant's pose ``y``: the device emulator's counters (``round(s /
    resolution_m)``, 5 nm per count by default) and the inner loop's kinematics, so that the
    offline closed loop sees the same measurement as a loop through the bridge. A 1 um step's
    2 % band is 20 nm, four counts: a response that settles just inside it offline can sit on
    its edge in counts.
    """

    def __init__(self, plant: SampledPlant, *, resolution_m: float) -> None:
        if not (np.isfinite(resolution_m) and resolution_m > 0):
            raise InvalidInputError(f'resolution_m must be finite and > 0, got {resolution_m!r}')
        self.plant = plant
        self.resolution_m = float(resolution_m)

    @property
    def dt_s(self) -> float:
        """Sample time (s) of the wrapped plant."""
        return self.plant.dt_s

    def output(self) -> NDArray[np.float64]:
        """The pose from the quantised scales (m, m, rad)."""
        counts = np.rint(scales_from_pose(self.plant.output()) / self.resolution_m)
        return pose_from_scales(counts * self.resolution_m)

    def advance(self, volts: NDArray[np.float64]) -> None:
        """Hold ``volts`` over one sample."""
        self.plant.advance(volts)

    def reset(self) -> None:
        """Back to rest at the start."""
        self.plant.reset()


@dataclass
class RealtimeRun:
    """What a real-time run recorded and measured."""

    law: str
    rate_hz: float
    index: float | None
    note: str | None
    timing: dict[str, float | int]
    fault: str | None
    notes: list[str]
    run: RunData


def telemetry_as_run(
    telemetry: dict[str, np.ndarray], *, label: str, controller: str | None
) -> RunData:
    """Telemetry arrays as the analysis's :class:`RunData`: pose at the sample times, a command at
    every change of the reference (the sample from which the loop used it)."""
    stamp = telemetry['stamp_ns']
    t0 = int(stamp[0]) if stamp.size else 0
    t = (stamp - t0) * 1e-9
    ref = telemetry['reference']
    changed = np.ones(ref.shape[0], dtype=bool)
    changed[1:] = np.any(ref[1:] != ref[:-1], axis=1)
    ok = np.all(np.isfinite(telemetry['pose']), axis=1)
    return RunData(
        bag=label,
        path=Path(label),
        controller=controller,
        namespace='/platform',
        t0_ns=t0,
        pose_t_s=t[ok],
        pose=telemetry['pose'][ok],
        cmd_t_s=t[changed],
        cmd=ref[changed],
        volts_t_s=t,
        volts=telemetry['volts'],
    )


def predicted_index(
    law: str,
    *,
    rate_hz: float,
    schedule: StepSchedule,
    delay_samples: int | None = None,
    params: PlantParameters | None = None,
    scale_resolution_m: float | None = None,
    **design_options: object,
) -> float:
    """The offline Index of ``law`` (designed with ``design_options``) on ``schedule`` with its
    design delay (or ``delay_samples``); with ``scale_resolution_m``, measured through scales
    quantised to that resolution (:class:`QuantisedScales`: what a loop through a device
    reads)."""
    p = params if params is not None else PlantParameters()
    laws = design_laws(loop_rate_hz=rate_hz, params=p, names=(law,), **design_options)
    delay = (
        LAW_REGISTRY[law].design_delay_samples({**DEFAULT_OPTIONS, **design_options})
        if delay_samples is None
        else delay_samples
    )
    measure = (
        None
        if scale_resolution_m is None
        else functools.partial(QuantisedScales, resolution_m=scale_resolution_m)
    )
    return run_law(
        law, laws, schedule=schedule, params=p, extra_delay_samples=delay, measure=measure
    ).index


def run_realtime_steps(
    law: str,
    *,
    rate_hz: float,
    schedule: StepSchedule,
    settings: RealtimeSettings | None = None,
    limits: SupervisorLimits | None = None,
    params: PlantParameters | None = None,
) -> RealtimeRun:
    """Run ``schedule`` in real time through the inner loop and a simulated device (module
    docstring).

    The device's ticks sit half a period before the loop's samples (:mod:`.sim_io`), the output
    starts at the bias, and the safe voltage is the bias (a fault then parks the simulated stage
    where it started).
    """
    p = params if params is not None else PlantParameters()
    laws = design_laws(loop_rate_hz=rate_hz, params=p, names=(law,))
    controller = RuntimeController(laws, active=law)
    period_s = 1.0 / rate_hz
    period_ns = int(round(period_s * 1e9))
    loop = InnerLoop(
        controller,
        reference=schedule.initial_pose,
        safe_voltage=controller.voltage_bias,
        slew_v_per_s=1000.0,
        limits=limits,
    )
    clock = MonotonicClock()
    t0 = clock.now_ns() + 50 * period_ns
    device = SimulatedDevice(
        PlantSimulator(dt_s=period_s, params=p), clock, start_ns=t0 - period_ns // 2
    )
    n_total = int(round(schedule.duration_s * rate_hz))
    thread = InnerLoopThread(
        loop,
        period_s=period_s,
        read=device.read,
        write=device.write,
        settings=settings,
        clock=clock,
        start_ns=t0,
        telemetry_capacity=n_total + 1000,
    )
    # sample k (1-based step count) runs at t0 + (k - 1) T: the command at t_s takes effect at k =
    # t_s rate + 1
    loop.schedule_references(
        [(int(round(cmd.t_s * rate_hz)) + 1, cmd.pose) for cmd in schedule.commands]
    )
    thread.start()
    try:
        thread.join(max(0.0, (t0 + n_total * period_ns - clock.now_ns()) * 1e-9))
    finally:
        thread.stop()
    run = telemetry_as_run(
        thread.telemetry.drain(), label=f'{law} realtime {rate_hz:g} Hz', controller=law
    )
    index, note = run_index(measure_steps(run))
    if thread.error is not None:
        note = f'loop thread failed: {thread.error!r}'
    return RealtimeRun(
        law=law,
        rate_hz=rate_hz,
        index=index,
        note=note,
        timing=thread.stats.as_dict(),
        fault=loop.fault,
        notes=thread.notes,
        run=run,
    )
