"""The inner loop in its own thread, with telemetry handed out off the hot path.

:class:`InnerLoopThread` runs :func:`~.inner_loop.run_periodic` in one dedicated thread (applying
the optional :class:`~.timing.RealtimeSettings` to that thread), and records every sample (time,
scales, pose, volts) in a preallocated ring (:class:`TelemetryRing`) that a node drains at its own
pace to publish ``scales``, ``pose`` and ``fine/voltage_cmd`` as telemetry. Nothing the loop thread
does waits for the consumer.

CPython runs one thread at a time; a thread that does not block keeps the interpreter for the
switch interval (5 ms by default), longer than a 1 kHz period. :meth:`InnerLoopThread.start`
therefore lowers the process's switch interval to a quarter of the period (at most), so that the
loop thread gets the interpreter back within that time when it wakes.
"""

from __future__ import annotations

import sys
import threading
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.realtime.inner_loop import InnerLoop, run_periodic
from micro_platform_control.realtime.timing import (
    Clock,
    MonotonicClock,
    RealtimeSettings,
    TimingStats,
    apply_realtime_settings,
)

__all__ = ['TelemetryRing', 'InnerLoopThread']


class TelemetryRing:
    """Single-producer ring of samples: ``stamp_ns`` (int64) and ``scales``, ``pose``, ``volts``,
    ``reference`` (3 floats each).

    The producer (the loop thread) writes slot ``n % capacity`` and then advances ``n``; the
    consumer reads every slot from its last position up to the ``n`` it saw. A consumer that falls
    behind by more than the capacity loses the oldest samples, counted in ``dropped``.
    """

    def __init__(self, capacity: int = 1 << 14) -> None:
        self.capacity = int(capacity)
        self.stamp_ns = np.zeros(self.capacity, dtype=np.int64)
        self.scales = np.zeros((self.capacity, 3))
        self.pose = np.zeros((self.capacity, 3))
        self.volts = np.zeros((self.capacity, 3))
        self.reference = np.zeros((self.capacity, 3))
        self.n = 0
        self._read = 0
        self.dropped = 0

    def put(
        self,
        stamp_ns: int,
        scales: Sequence[float] | NDArray[np.float64],
        pose: NDArray[np.float64],
        volts: NDArray[np.float64],
        reference: Sequence[float] | NDArray[np.float64],
    ) -> None:
        """Record one sample (loop thread)."""
        i = self.n % self.capacity
        self.stamp_ns[i] = stamp_ns
        self.reference[i] = reference
        self.scales[i] = scales
        self.pose[i] = pose
        self.volts[i] = volts
        self.n += 1

    def drain(self) -> dict[str, NDArray]:
        """Every sample recorded since the last drain (copies), oldest first."""
        end = self.n
        start = self._read
        if end - start > self.capacity:
            self.dropped += end - start - self.capacity
            start = end - self.capacity
        idx = np.arange(start, end) % self.capacity
        self._read = end
        return {
            'stamp_ns': self.stamp_ns[idx],
            'scales': self.scales[idx],
            'pose': self.pose[idx],
            'volts': self.volts[idx],
            'reference': self.reference[idx],
        }


class InnerLoopThread:
    """One dedicated thread: ``read -> loop.step -> write`` every ``period_s`` (module docstring).

    Parameters
    ----------
    loop : InnerLoop
    period_s : float, keyword-only
    read : callable, keyword-only
        Returns the scales (m) of this sample, or None if the device did not answer.
    write : callable, keyword-only
        Takes the DAC volts (3,).
    settings : RealtimeSettings, optional, keyword-only
    clock : Clock, optional, keyword-only
    start_ns : int, optional, keyword-only
        First sample time (default: one period after :meth:`start`).
    """

    def __init__(
        self,
        loop: InnerLoop,
        *,
        period_s: float,
        read: Callable[[], Sequence[float] | NDArray[np.float64] | None],
        write: Callable[[NDArray[np.float64]], None],
        settings: RealtimeSettings | None = None,
        clock: Clock | None = None,
        start_ns: int | None = None,
        telemetry_capacity: int = 1 << 14,
    ) -> None:
        self.loop = loop
        self.period_s = float(period_s)
        self._read_fn = read
        self._write = write
        self.settings = settings if settings is not None else RealtimeSettings()
        self.clock = clock if clock is not None else MonotonicClock()
        self.start_ns = start_ns
        self.stats = TimingStats(int(round(self.period_s * 1e9)))
        self.telemetry = TelemetryRing(telemetry_capacity)
        self.notes: list[str] = []
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._scales = np.full(3, np.nan)
        self._read_ns = 0

    def _read(self) -> Sequence[float] | NDArray[np.float64] | None:
        self._read_ns = self.clock.now_ns()
        scales = self._read_fn()
        if scales is None:
            self._scales.fill(np.nan)
        else:
            self._scales[:] = scales
        return scales

    def _record(self, volts: NDArray[np.float64]) -> None:
        self._write(volts)
        self.telemetry.put(self._read_ns, self._scales, self.loop.pose, volts, self.loop.reference)

    def _run(self) -> None:
        try:
            self.notes = apply_realtime_settings(self.settings)
            run_periodic(
                self.loop,
                period_s=self.period_s,
                read=self._read,
                write=self._record,
                should_stop=self._stop.is_set,
                clock=self.clock,
                stats=self.stats,
                start_ns=self.start_ns,
            )
        except BaseException as exc:  # noqa: BLE001 - reported to the owner, which goes to its safe state
            self.error = exc

    def start(self) -> None:
        """Start the thread (and lower the interpreter's switch interval, module docstring)."""
        if self._thread is not None:
            return
        sys.setswitchinterval(min(sys.getswitchinterval(), self.period_s / 4.0))
        self._thread = threading.Thread(target=self._run, name='inner-loop', daemon=True)
        self._thread.start()

    @property
    def running(self) -> bool:
        """True while the loop thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def join(self, timeout_s: float) -> None:
        """Wait (blocking, the interpreter released) up to ``timeout_s`` for the thread to end."""
        if self._thread is not None:
            self._thread.join(timeout_s)

    def stop(self, timeout_s: float = 2.0) -> None:
        """Ask the loop to end after its present sample and wait for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
