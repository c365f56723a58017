"""The inner loop beside the I/O: scales -> pose -> active law -> safety -> DAC volts, one function
call per sample.

At real-time rates nothing in the sample path crosses DDS (SPEC section 8): the hardware bridge (or
the simulator in real-time mode) calls :meth:`InnerLoop.step` from one dedicated thread, between
reading the scales and writing the DAC. ROS only sets the reference, switches the law, and takes
telemetry, all outside the hot path (:meth:`InnerLoop.set_reference`,
:meth:`InnerLoop.request_switch`, :meth:`InnerLoop.telemetry`).

One sample (:meth:`InnerLoop.step`)::

    pose  = pose_from_scales(scales)                   the core's kinematics (x = s1, y = s2, alpha = asin((s3-s2)/r))
    volts = controller.step(reference, pose)           the active law: bias, 0..10 V, anti-windup, bumpless switch
    volts = safety(volts)                              non-finite -> held; clamp to [voltage_min, voltage_max];
                                                       after an overrun fault: ramp to the safe voltage

Bad scales (non-finite, or |sin(alpha)| > 1) give ``controller.hold()`` (last output, no
integration) and are counted. Overrun supervision (:class:`OverrunSupervisor`):
``max_consecutive_misses`` deadline misses in a row, or more than ``max_miss_rate`` of the last
``rate_window`` samples, latch the fault OVERRUN; from then on the output ramps to the safe voltage
at ``slew_v_per_s`` and stays there until :meth:`InnerLoop.reset_fault`.

:func:`run_periodic` is the loop: absolute deadlines (:mod:`.timing`), one read -> step -> write
per period, lateness counted in :class:`~.timing.TimingStats` and fed to the supervisor.
"""  # noqa: E501

from __future__ import annotations

import heapq
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.control.runtime import RuntimeController
from micro_platform_control.errors import ControllerError, InvalidInputError, KinematicsError
from micro_platform_control.kinematics import ScaleGeometry, pose_from_scales
from micro_platform_control.realtime.timing import Clock, MonotonicClock, TimingStats

__all__ = ['SupervisorLimits', 'OverrunSupervisor', 'InnerLoop', 'run_periodic', 'MAX_SCHEDULED']

#: Pending scheduled references at most: the capacity of the fine_controller's pose_cmd queue
#: (:class:`micro_platform_control.command_queue.QueueLimits`), so that whatever it accepted fits.
MAX_SCHEDULED = 4096


@dataclass(frozen=True)
class SupervisorLimits:
    """When lateness latches the OVERRUN fault.

    Attributes
    ----------
    max_consecutive_misses : int
        This many deadline misses in a row latch the fault (default 10: 10 ms without control at 1
        kHz; a bare SCHED_FIFO Python loop on the project's VM sees hypervisor stalls of up to 4.4
        ms, i.e. 5 misses in a row, docs/benchmarks.md).
    max_miss_rate : float
        Or more than this fraction of the last ``rate_window`` samples missed (default 0.05).
    rate_window : int
        Samples in the rate window (default 1000); the rate is judged only once the window is full.
    """

    max_consecutive_misses: int = 10
    max_miss_rate: float = 0.05
    rate_window: int = 1000

    def __post_init__(self) -> None:
        """Reject limits that can never or always trip."""
        if int(self.max_consecutive_misses) < 1:
            raise InvalidInputError(
                f'max_consecutive_misses must be >= 1, got {self.max_consecutive_misses!r}'
            )
        if not (math.isfinite(self.max_miss_rate) and 0.0 < self.max_miss_rate < 1.0):
            raise InvalidInputError(f'max_miss_rate must be in (0, 1), got {self.max_miss_rate!r}')
        if int(self.rate_window) < 1:
            raise InvalidInputError(f'rate_window must be >= 1, got {self.rate_window!r}')


class OverrunSupervisor:
    """Latches OVERRUN on too many deadline misses (:class:`SupervisorLimits`)."""

    def __init__(self, limits: SupervisorLimits | None = None) -> None:
        self.limits = limits if limits is not None else SupervisorLimits()
        self._window: deque[bool] = deque(maxlen=int(self.limits.rate_window))
        self._misses_in_window = 0
        self.consecutive = 0
        self.fault: str | None = None

    def record(self, missed: bool) -> str | None:
        """Record one sample (missed or not); returns the fault text once latched (and after)."""
        if len(self._window) == self._window.maxlen and self._window[0]:
            self._misses_in_window -= 1
        self._window.append(missed)
        self._misses_in_window += int(missed)
        self.consecutive = self.consecutive + 1 if missed else 0
        if self.fault is None:
            lim = self.limits
            if self.consecutive >= lim.max_consecutive_misses:
                self.fault = (
                    f'OVERRUN: {self.consecutive} deadline misses in a row (limit '
                    f'{lim.max_consecutive_misses})'
                )
            elif (
                len(self._window) == self._window.maxlen
                and self._misses_in_window > lim.max_miss_rate * lim.rate_window
            ):
                self.fault = (
                    f'OVERRUN: {self._misses_in_window} of the last {lim.rate_window} samples '
                    'missed their '
                    f'deadline (limit {lim.max_miss_rate:.1%})'
                )
        return self.fault

    def reset(self) -> None:
        """Clear the latch and the history."""
        self._window.clear()
        self._misses_in_window = 0
        self.consecutive = 0
        self.fault = None


class InnerLoop:
    """One sample of the fine loop as one call (module docstring).

    Parameters
    ----------
    controller : RuntimeController
        The law set; its active law runs here. Its limits are the output limits.
    reference : sequence of 3 floats, keyword-only
        Initial target pose (m, m, rad).
    safe_voltage : float or sequence of 3 floats, keyword-only
        Where the output ramps after a fault (V, inside the limits).
    slew_v_per_s : float, keyword-only
        Ramp rate to the safe voltage (V/s).
    limits : SupervisorLimits, optional, keyword-only
    scale_geometry : ScaleGeometry, optional, keyword-only
    max_scheduled : int, keyword-only
        Bound of the reference queue (:meth:`schedule_references`; default :data:`MAX_SCHEDULED`).
    """

    def __init__(
        self,
        controller: RuntimeController,
        *,
        reference: Sequence[float] = (0.0, 0.0, 0.0),
        safe_voltage: float | Sequence[float] = 0.0,
        slew_v_per_s: float = 1000.0,
        limits: SupervisorLimits | None = None,
        scale_geometry: ScaleGeometry | None = None,
        max_scheduled: int = MAX_SCHEDULED,
    ) -> None:
        self.controller = controller
        safe = np.broadcast_to(np.asarray(safe_voltage, dtype=float), (3,)).copy()
        if (
            not np.all(np.isfinite(safe))
            or np.any(safe < controller.voltage_min)
            or np.any(safe > controller.voltage_max)
        ):
            raise InvalidInputError(
                f'safe_voltage {safe.tolist()} V must be finite and inside '
                f'[{controller.voltage_min}, {controller.voltage_max}] V'
            )
        if not (math.isfinite(slew_v_per_s) and slew_v_per_s > 0):
            raise InvalidInputError(f'slew_v_per_s must be finite and > 0, got {slew_v_per_s!r}')
        self.safe_voltage = safe
        self.slew_step_v = float(slew_v_per_s) * controller.dt_s
        self.supervisor = OverrunSupervisor(limits)
        self.scale_geometry = scale_geometry if scale_geometry is not None else ScaleGeometry()
        self._reference = self._checked_reference(reference)
        self._pending_switch: str | None = None
        if int(max_scheduled) < 1:
            raise InvalidInputError(f'max_scheduled must be >= 1, got {max_scheduled!r}')
        self.max_scheduled = int(max_scheduled)
        self._scheduled: list[
            tuple[int, int, tuple[float, float, float]]
        ] = []  # heap by (sample, arrival)
        self._n_scheduled = 0
        self._lock = threading.Lock()
        self.out = np.array(controller.last_output)
        self.pose = np.full(3, np.nan)
        self.bad_scales = 0
        self.steps = 0

    # -- called from other threads (ROS callbacks): cheap, lock-protected hand-over ---------------
    @staticmethod
    def _checked_reference(reference: Sequence[float]) -> tuple[float, float, float]:
        if len(reference) != 3:
            raise InvalidInputError(
                f'reference needs 3 entries (x, y, alpha), got {len(reference)}'
            )
        values = (float(reference[0]), float(reference[1]), float(reference[2]))
        for name, v in zip(('x', 'y', 'alpha'), values):
            if not math.isfinite(v):
                raise InvalidInputError(
                    f'reference {name} is not finite ({v!r}); reference unchanged'
                )
        return values

    def set_reference(self, reference: Sequence[float]) -> None:
        """New target pose, used from the next sample (raises InvalidInputError on a non-finite
        field)."""
        checked = self._checked_reference(reference)
        with self._lock:
            self._reference = checked

    def schedule_references(self, commands: Sequence[tuple[int, Sequence[float]]]) -> None:
        """Targets to take effect at given sample numbers (``steps``: 1 at the first sample;
        :func:`run_periodic` counts skipped samples too, so that the number is the sample's place
        on the time grid): a step experiment timed by the loop itself, with no other thread waking
        per command.

        The queue is ordered by sample number (commands may come in any order; of several due at
        one sample the one scheduled last wins) and bounded: at most ``max_scheduled`` pending.

        Raises
        ------
        InvalidInputError
            A non-finite pose, or more commands than the queue has room for (none of them is
            queued).
        """
        checked = [(int(k), self._checked_reference(pose)) for k, pose in commands]
        with self._lock:
            room = self.max_scheduled - len(self._scheduled)
            if len(checked) > room:
                raise InvalidInputError(
                    f'reference queue full: {len(self._scheduled)} of {self.max_scheduled} '
                    f'scheduled, {len(checked)} more refused'
                )
            for sample, pose in checked:
                self._n_scheduled += 1
                heapq.heappush(self._scheduled, (sample, self._n_scheduled, pose))

    @property
    def reference(self) -> tuple[float, float, float]:
        """The target pose in force."""
        return self._reference

    def request_switch(self, name: str) -> None:
        """Switch the active law at the next sample (bumpless; raises ControllerError for an
        unknown law)."""
        if name not in self.controller.laws:
            raise ControllerError(
                f'unknown control law {name!r}; known: {sorted(self.controller.laws)}'
            )
        with self._lock:
            self._pending_switch = name

    @property
    def fault(self) -> str | None:
        """The latched fault, or None."""
        return self.supervisor.fault

    def reset_fault(self) -> None:
        """Clear the OVERRUN latch; the law restarts bumplessly from the present output."""
        self.supervisor.reset()
        self.controller.switch(self.controller.active)

    # -- the hot path -----------------------------------------------------------------------------
    def step(self, scales_m: Sequence[float] | NDArray[np.float64]) -> NDArray[np.float64]:
        """One sample: scales (m) -> DAC volts (3,), always finite and inside the limits.

        Returns the loop's own buffer ``out`` (overwritten by the next call).
        """
        self.steps += 1
        ctl = self.controller
        with self._lock:
            while self._scheduled and self._scheduled[0][0] <= self.steps:
                self._reference = heapq.heappop(self._scheduled)[2]
            reference = self._reference
            switch, self._pending_switch = self._pending_switch, None
        if self.supervisor.fault is not None:
            return self._ramp_to_safe()
        if switch is not None:
            ctl.switch(switch)
        try:
            self.pose[:] = pose_from_scales(scales_m, self.scale_geometry)
        except (KinematicsError, ValueError, TypeError):
            self.bad_scales += 1
            self.pose.fill(np.nan)
            self.out[:] = ctl.hold()
            return self.out
        volts = ctl.step(reference, self.pose)
        np.clip(volts, ctl.voltage_min, ctl.voltage_max, out=self.out)
        return self.out

    def hold_sample(self) -> NDArray[np.float64]:
        """A sample without a reading (link timeout): the held output (or the ramp after a fault),
        counted."""
        self.steps += 1
        self.bad_scales += 1
        if self.supervisor.fault is not None:
            return self._ramp_to_safe()
        self.out[:] = self.controller.hold()
        return self.out

    def _ramp_to_safe(self) -> NDArray[np.float64]:
        step = self.slew_step_v
        np.clip(self.safe_voltage, self.out - step, self.out + step, out=self.out)
        return self.out

    def record_timing(self, missed: bool) -> None:
        """Feed one sample's lateness to the supervisor (called by :func:`run_periodic`)."""
        self.supervisor.record(missed)

    def telemetry(self) -> dict[str, object]:
        """A snapshot for diagnostics (copies)."""
        return {
            'active': self.controller.active,
            'fault': self.fault,
            'bad_scales': self.bad_scales,
            'steps': self.steps,
            'volts': self.out.tolist(),
            'pose': self.pose.tolist(),
            'reference': list(self._reference),
            'saturation_count': self.controller.saturation_count,
        }


def run_periodic(
    loop: InnerLoop,
    *,
    period_s: float,
    read: Callable[[], Sequence[float] | NDArray[np.float64] | None],
    write: Callable[[NDArray[np.float64]], None],
    should_stop: Callable[[], bool],
    clock: Clock | None = None,
    stats: TimingStats | None = None,
    on_sample: Callable[[int, NDArray[np.float64]], None] | None = None,
    start_ns: int | None = None,
    on_timing: Callable[[int, int], None] | None = None,
) -> TimingStats:
    """Run ``read -> loop.step -> write`` every ``period_s`` on absolute deadlines until
    ``should_stop()``.

        Sample k is due at ``t_0 + k T`` (``t_0 = start_ns``, default: the first call + one
        period). After the write, the sample is late by ``t_done - (t_k + T)``; a positive value is
        a deadline miss; later samples whose own deadlines passed meanwhile (``late // T`` of them)
        are skipped (counted as misses) and the loop waits for the next grid point, never running a
        burst. Every miss is fed to the loop's :class:`OverrunSupervisor`. A sample that starts
        late but can still finish before its own
    deadline runs at once (counted in the jitter, not as a miss). ``read`` returning None (no
    reading this period: a link
        timeout) makes the loop hold the last output, counted as a bad sample. ``on_timing(late_ns,
        skipped)`` is called after each sample.

        Returns
        -------
        TimingStats
            The statistics (``stats`` if given).
    """
    clk = clock if clock is not None else MonotonicClock()
    period_ns = int(round(period_s * 1e9))
    if period_ns <= 0:
        raise InvalidInputError(f'period_s must be > 0, got {period_s!r}')
    st = stats if stats is not None else TimingStats(period_ns)
    k = 0
    t0 = clk.now_ns() + period_ns if start_ns is None else int(start_ns)
    while not should_stop():
        due = t0 + k * period_ns
        clk.sleep_until_ns(due)
        st.on_wake(clk.now_ns())
        scales = read()
        volts = loop.step(scales) if scales is not None else loop.hold_sample()
        write(volts)
        if on_sample is not None:
            on_sample(k, volts)
        done = clk.now_ns()
        late = done - (due + period_ns)
        skipped = (
            late // period_ns if late > 0 else 0
        )  # later samples whose own deadline has passed too
        st.on_done(late_ns=late, skipped=int(skipped))
        if on_timing is not None:
            on_timing(int(late), int(skipped))
        for _ in range(1 + int(skipped)):
            loop.record_timing(late > 0)
        loop.steps += int(
            skipped
        )  # ``steps`` numbers the samples of the grid: references are scheduled on it
        k += 1 + int(skipped)
    return st
