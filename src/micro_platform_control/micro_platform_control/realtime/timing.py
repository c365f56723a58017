"""Timing of the inner loop: absolute-deadline clock, lateness statistics, optional real-time OS
settings.

Period scheduling by absolute deadlines: sample ``k`` is due at ``t_0 + k T``; the loop sleeps
until that instant (``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` where libc offers it, else
a relative sleep to the same absolute target), so a late wake-up never shifts the later samples (no
drift).

A sample **misses its deadline** when its output is written after ``t_k + T`` (it had one period:
the law is designed for one sample of computation delay, so the output is due before the next
sample). A loop that overran by more than one period skips the samples whose time has passed (it
does not run them in a burst) and counts each skipped sample as a miss. **Period jitter** is
``(wake_k - wake_(k-1)) - T`` between consecutive samples that ran; its p99 is over the absolute
values.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from micro_platform_control.errors import InvalidInputError

__all__ = [
    'Clock',
    'MonotonicClock',
    'TimingStats',
    'RealtimeSettings',
    'apply_realtime_settings',
    'TIMING_TOPIC',
    'TIMING_FIELDS',
    'LOOP_DELAY_SAMPLES',
]

#: Computation delay every law sees in the inner loop (samples): the output answering sample k is
#: written before k + 1 and applied there (module docstring).
LOOP_DELAY_SAMPLES = 1

#: The loop's timing record as its host publishes it (``realtime/timing``, relative to the
#: namespace; std_msgs/Float64MultiArray, once a second) and as ``analyze`` reads it from a bag:
#: the order of its values.
TIMING_TOPIC = 'realtime/timing'
TIMING_FIELDS = (
    'rate_hz',
    'samples',
    'deadline_misses',
    'skipped_samples',
    'period_jitter_p99_s',
    'max_late_s',
)


class Clock(Protocol):
    """What the loop needs of a clock (tests inject a scripted one)."""

    def now_ns(self) -> int:
        """Monotonic time (ns)."""

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """Return at (or after) the absolute monotonic time ``deadline_ns``."""


class _Timespec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1


def _libc_clock_nanosleep():  # pragma: no cover - platform probe
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or None, use_errno=True)
        fn = libc.clock_nanosleep
    except (OSError, AttributeError):
        return None
    fn.argtypes = [
        ctypes.c_int,
        ctypes.c_int,
        ctypes.POINTER(_Timespec),
        ctypes.POINTER(_Timespec),
    ]
    fn.restype = ctypes.c_int
    return fn


class MonotonicClock:
    """``time.monotonic_ns`` with absolute sleeps (module docstring)."""

    def __init__(self) -> None:
        self._nanosleep = _libc_clock_nanosleep()
        self._ts = _Timespec()

    def now_ns(self) -> int:
        """CLOCK_MONOTONIC in ns."""
        return time.monotonic_ns()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """Absolute sleep; retried after a signal (EINTR)."""
        if self._nanosleep is not None:
            self._ts.tv_sec, self._ts.tv_nsec = divmod(int(deadline_ns), 1_000_000_000)
            while (
                self._nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ctypes.byref(self._ts), None)
                == 4
            ):  # EINTR
                pass
            return
        remaining = deadline_ns - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining * 1e-9)


class TimingStats:
    """Deadline misses and period jitter of a periodic loop (module docstring).

    Parameters
    ----------
    period_ns : int
        Nominal period.
    capacity : int, keyword-only
        Jitter values kept for the percentiles (the most recent ones; a ring buffer, no allocation
        per sample).
    """

    def __init__(self, period_ns: int, *, capacity: int = 1 << 17) -> None:
        if period_ns <= 0:
            raise InvalidInputError(f'period_ns must be > 0, got {period_ns}')
        self.period_ns = int(period_ns)
        self._jitter = np.zeros(int(capacity), dtype=np.int64)
        self._n_jitter = 0
        self.samples = 0
        self.deadline_misses = 0
        self.skipped_samples = 0
        self.max_late_ns = 0
        self._last_wake_ns: int | None = None

    def on_wake(self, wake_ns: int) -> None:
        """A sample starts at ``wake_ns``: record the period jitter against the previous one."""
        if self._last_wake_ns is not None:
            self._jitter[self._n_jitter % self._jitter.size] = (
                wake_ns - self._last_wake_ns - self.period_ns
            )
            self._n_jitter += 1
        self._last_wake_ns = wake_ns

    def on_done(self, *, late_ns: int, skipped: int) -> None:
        """A sample ended ``late_ns`` after its deadline (<= 0: in time); ``skipped`` later samples
        were lost."""
        self.samples += 1
        if late_ns > 0:
            self.deadline_misses += 1
            self.max_late_ns = max(self.max_late_ns, int(late_ns))
        self.deadline_misses += skipped
        self.skipped_samples += skipped

    def jitter_values_ns(self) -> np.ndarray:
        """The recorded period jitters (ns), oldest first (a copy)."""
        n = min(self._n_jitter, self._jitter.size)
        if self._n_jitter <= self._jitter.size:
            return self._jitter[:n].copy()
        start = self._n_jitter % self._jitter.size
        return np.concatenate([self._jitter[start:], self._jitter[:start]])

    def jitter_p99_s(self) -> float:
        """99th percentile of |period jitter| (s); 0.0 before two samples."""
        values = self.jitter_values_ns()
        return float(np.percentile(np.abs(values), 99)) * 1e-9 if values.size else 0.0

    def as_dict(self) -> dict[str, float | int]:
        """The SPEC ``realtime`` block fields plus the details."""
        return {
            'rate_hz': 1e9 / self.period_ns,
            'samples': int(self.samples),
            'deadline_misses': int(self.deadline_misses),
            'skipped_samples': int(self.skipped_samples),
            'period_jitter_p99_s': self.jitter_p99_s(),
            'max_late_s': self.max_late_ns * 1e-9,
        }


@dataclass(frozen=True)
class RealtimeSettings:
    """Optional OS settings for the loop thread (all off by default).

    Attributes
    ----------
    fifo_priority : int or None
        SCHED_FIFO priority (1..99) for the calling thread; None: normal scheduling.
    cpus : tuple of int or None
        CPU affinity of the calling thread.
    lock_memory : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page faults in the loop.
    """

    fifo_priority: int | None = None
    cpus: tuple[int, ...] | None = None
    lock_memory: bool = False

    def __post_init__(self) -> None:
        """Reject a priority outside 1..99 or an empty CPU set."""
        if self.fifo_priority is not None and not (1 <= int(self.fifo_priority) <= 99):
            raise InvalidInputError(f'fifo_priority must be in 1..99, got {self.fifo_priority!r}')
        if self.cpus is not None and not self.cpus:
            raise InvalidInputError('cpus must name at least one CPU')


def apply_realtime_settings(settings: RealtimeSettings) -> list[str]:
    """Apply ``settings`` to the calling thread; one line per setting saying what was done or why
    not.

    Never raises for a setting the OS refuses: the loop then runs with normal scheduling and the
    message says what to change (``CAP_SYS_NICE`` / an ``rtprio`` limit, ``CAP_IPC_LOCK`` /
    ``memlock``).
    """
    notes: list[str] = []
    if settings.fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(settings.fifo_priority)))
            notes.append(f'SCHED_FIFO priority {settings.fifo_priority}: applied')
        except (PermissionError, OSError, AttributeError) as exc:
            notes.append(
                f'SCHED_FIFO priority {settings.fifo_priority} refused ({exc}); running with '
                'normal '
                'scheduling: grant CAP_SYS_NICE or an rtprio limit (/etc/security/limits.conf)'
            )
    if settings.cpus is not None:
        try:
            os.sched_setaffinity(0, set(settings.cpus))
            notes.append(f'CPU affinity {sorted(settings.cpus)}: applied')
        except (OSError, ValueError, AttributeError) as exc:
            notes.append(
                f'CPU affinity {sorted(settings.cpus)} refused ({exc}); the loop may run on any '
                'CPU'
            )
    if settings.lock_memory:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library('c') or None, use_errno=True)
            if libc.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
                err = ctypes.get_errno()
                raise OSError(err, os.strerror(err))
            notes.append('mlockall: applied')
        except (OSError, AttributeError) as exc:
            notes.append(
                f'mlockall refused ({exc}); pages may fault in the loop: raise the memlock limit '
                'or grant '
                'CAP_IPC_LOCK'
            )
    return notes


def ns_from_s(seconds: float) -> int:
    """Seconds to integer nanoseconds (rounded)."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise InvalidInputError(f'a period must be finite and > 0 s, got {seconds!r}')
    return int(round(seconds * 1e9))
