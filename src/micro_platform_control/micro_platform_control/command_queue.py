"""Bounded handling of pose commands (ROS-free): a rate limit, a bounded queue ordered by stamp,
throttles.

A controller node must not let its command input cost unbounded time or memory: a flood of
``pose_cmd`` (thousands per second), or commands stamped far in the future that never come due,
would otherwise starve the loop and grow the queue without end. :class:`PoseCommandQueue` bounds
both:

- **rate limit**: a token bucket, ``burst`` commands at once (a whole schedule published at start),
  refilled at ``rate_hz``; a command beyond it is rejected with reason ``rate``;
- **horizon**: a command stamped more than ``max_future_s`` after the newest sample time seen is
  rejected (``future``): it could not come due within the run;
- **capacity**: at most ``capacity`` queued commands; a new one beyond it is rejected (``full``),
  so what was queued first (the schedule) keeps its place;
- ``pop_due(t_ns)`` removes every command due at ``t_ns`` and returns the latest of them (the
  reference from then on): O(k log n) for k due commands.

Every rejection is counted by reason. :class:`EventThrottle` lets a caller log or publish
diagnostics at most once per period and say how many events it folded in.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from micro_platform_control.errors import InvalidInputError

__all__ = ['PoseCommandQueue', 'QueueLimits', 'EventThrottle']

T = TypeVar('T')


@dataclass(frozen=True)
class QueueLimits:
    """Bounds of :class:`PoseCommandQueue` (see the module docstring).

    Parameters
    ----------
    capacity : int
        Queued commands at most (>= 1).
    rate_hz : float
        Sustained accepted commands per second (> 0).
    burst : int
        Commands accepted at once before the rate applies (>= 1).
    max_future_s : float
        Largest stamp lead over the newest sample time (> 0).
    """

    capacity: int = 4096
    rate_hz: float = 1000.0
    burst: int = 4096
    max_future_s: float = 3600.0

    def __post_init__(self) -> None:
        """Check every bound, naming it."""
        if int(self.capacity) < 1:
            raise InvalidInputError(f'capacity must be >= 1, got {self.capacity!r}')
        if int(self.burst) < 1:
            raise InvalidInputError(f'burst must be >= 1, got {self.burst!r}')
        for name in ('rate_hz', 'max_future_s'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidInputError(f'{name} must be finite and > 0, got {v!r}')


@dataclass
class PoseCommandQueue(Generic[T]):
    """Stamp-ordered, bounded, rate-limited command queue; time is passed in (steady seconds,
    stamps in ns)."""

    limits: QueueLimits = field(default_factory=QueueLimits)
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {'rate': 0, 'future': 0, 'full': 0})

    def __post_init__(self) -> None:
        self._heap: list[tuple[int, int, T]] = []
        self._arrivals = 0
        self._tokens = float(self.limits.burst)
        self._refill_s: float | None = None
        self._newest_sample_ns: int | None = None

    def __len__(self) -> int:
        return len(self._heap)

    def _take_token(self, now_s: float) -> bool:
        if self._refill_s is not None:
            self._tokens = min(
                float(self.limits.burst),
                self._tokens + max(0.0, now_s - self._refill_s) * self.limits.rate_hz,
            )
        self._refill_s = now_s
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False

    def admit(self, *, stamp_ns: int, now_s: float) -> str:
        """The cheap checks, before any parsing: rate (takes a token), horizon, capacity.

        Returns ``''`` (then :meth:`push` the command) or the reason it is refused (counted).
        """
        reason = ''
        if not self._take_token(now_s):
            reason = 'rate'
        elif (
            self._newest_sample_ns is not None
            and stamp_ns - self._newest_sample_ns > self.limits.max_future_s * 1e9
        ):
            reason = 'future'
        elif len(self._heap) >= self.limits.capacity:
            reason = 'full'
        if reason:
            self.rejected[reason] += 1
        return reason

    def push(self, item: T, *, stamp_ns: int) -> None:
        """Queue an admitted command (a later validation failure simply does not push)."""
        if len(self._heap) >= self.limits.capacity:  # never beyond capacity, even without admit
            self.rejected['full'] += 1
            return
        heapq.heappush(self._heap, (int(stamp_ns), self._arrivals, item))
        self._arrivals += 1
        self.accepted += 1

    def offer(self, item: T, *, stamp_ns: int, now_s: float) -> str:
        """:meth:`admit` then :meth:`push`; returns ``''`` if queued, else the reason
        (rate/future/full)."""
        reason = self.admit(stamp_ns=stamp_ns, now_s=now_s)
        if not reason:
            self.push(item, stamp_ns=stamp_ns)
        return reason

    def pop_due(self, t_ns: int) -> T | None:
        """Remove every command with stamp <= ``t_ns``; return the latest (by stamp, then arrival)
        or None."""
        self._newest_sample_ns = (
            t_ns if self._newest_sample_ns is None else max(self._newest_sample_ns, t_ns)
        )
        latest = None
        while self._heap and self._heap[0][0] <= t_ns:
            latest = heapq.heappop(self._heap)[2]
        return latest

    @property
    def rejected_total(self) -> int:
        """Rejections of every reason."""
        return sum(self.rejected.values())


class EventThrottle:
    """At most one report per ``period_s``: ``ready(now_s)`` is True when one may be made now, and
    ``folded`` then says how many events since the previous report were not reported."""

    def __init__(self, period_s: float) -> None:
        if not (math.isfinite(period_s) and period_s >= 0):
            raise InvalidInputError(f'throttle period must be finite and >= 0, got {period_s!r}')
        self.period_s = period_s
        self._last_s: float | None = None
        self._pending = 0
        self.folded = 0

    def ready(self, now_s: float) -> bool:
        """Register one event; True if it should be reported now."""
        self._pending += 1
        if self._last_s is None or now_s - self._last_s >= self.period_s:
            self.folded = self._pending - 1
            self._pending = 0
            self._last_s = now_s
            return True
        return False
