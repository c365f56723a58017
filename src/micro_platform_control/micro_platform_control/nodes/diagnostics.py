"""Loop statistics and ``/diagnostics`` messages shared by the nodes.

:class:`WindowStats` keeps the last ``window`` samples of a quantity (loop period, latency) and
reports p50/p99/max, the same percentile definition as ``numpy.percentile`` (linear interpolation).
The message builder makes one ``diagnostic_msgs/DiagnosticStatus`` per node (name ``<node fqn>``,
values as strings, diagnostic_updater's convention), so a pip-only install needs no
diagnostic_updater.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

__all__ = ['WindowStats', 'status', 'array', 'OK', 'WARN', 'ERROR', 'STALE']

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE


class WindowStats:
    """Rolling window of float samples (e.g. seconds) with count, p50, p99 and max.

    Parameters
    ----------
    window : int
        Number of most recent samples kept (> 0).
    """

    def __init__(self, window: int = 2000) -> None:
        if window <= 0:
            raise ValueError(f'window must be > 0, got {window}')
        self._buf = np.zeros(int(window))
        self._n = 0
        self.count = 0

    def add(self, value: float) -> None:
        """Append one sample (overwrites the oldest when the window is full)."""
        self._buf[self._n % self._buf.size] = value
        self._n += 1
        self.count += 1

    def values(self) -> np.ndarray:
        """The samples in the window (unordered)."""
        return self._buf[: min(self._n, self._buf.size)]

    def summary(self) -> dict[str, float]:
        """``{'p50', 'p99', 'max'}`` over the window (NaN when empty)."""
        v = self.values()
        if v.size == 0:
            return {'p50': float('nan'), 'p99': float('nan'), 'max': float('nan')}
        p50, p99 = np.percentile(v, [50.0, 99.0])
        return {'p50': float(p50), 'p99': float(p99), 'max': float(np.max(v))}


def status(
    name: str,
    level: bytes | int,
    message: str,
    values: Mapping[str, object],
    *,
    hardware_id: str = 'micro_platform',
) -> DiagnosticStatus:
    """One DiagnosticStatus; values are rendered with ``str`` (floats with repr precision)."""
    st = DiagnosticStatus()
    st.level = level if isinstance(level, bytes) else bytes([int(level)])
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [
        KeyValue(key=str(k), value=(repr(v) if isinstance(v, float) else str(v)))
        for k, v in values.items()
    ]
    return st


def array(stamp, statuses: list[DiagnosticStatus]) -> DiagnosticArray:  # noqa: ANN001 (builtin Time)
    """A DiagnosticArray stamped ``stamp`` holding ``statuses``."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = statuses
    return msg
