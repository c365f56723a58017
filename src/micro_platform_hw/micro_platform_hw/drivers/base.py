"""The one small interface every hardware driver implements.

A driver moves DAC codes out and encoder counts in; it knows nothing about volts limits, slew or
faults beyond reporting what the device says (the safety logic lives in
:mod:`micro_platform_hw.safety`). Time is passed in (``now_s``, host monotonic seconds) so that
drivers stay testable.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

from micro_platform_hw.protocol import DeviceFault, Status

__all__ = ['DeviceReading', 'DeviceConfig', 'Driver']


@dataclass(frozen=True)
class DeviceReading:
    """One device reply.

    ``counts`` are the raw int32 encoder counters; ``dev_time_us`` the device time (u32, us) at
    which they were latched; ``sent_s`` the host time the answered command left; ``received_s``
    when the reply came.
    """

    echo_seq: int
    dev_time_us: int
    counts: tuple[int, int, int]
    dac_applied: tuple[int, int, int]
    status: Status
    fault_latched: DeviceFault
    sent_s: float
    received_s: float
    sent_codes: tuple[int, int, int] | None = (
        None  # the codes of the answered CMD_SET (None: not a set-point)
    )
    sent_enable: bool = False  # its ENABLE flag

    @property
    def rtt_s(self) -> float:
        """Round trip of the answered command (s)."""
        return self.received_s - self.sent_s


@dataclass(frozen=True)
class DeviceConfig:
    """What the host tells the device at start-up: its own watchdog, slew limit and safe codes."""

    watchdog_ms: int
    slew_codes_per_ms: int
    safe_code: tuple[int, int, int]


class Driver(ABC):
    """open / configure / exchange / clear_fault / close.

    ``exchange`` sends one set-point and returns the newest reply that arrived within the driver's
    per-cycle wait (or None: the link monitor decides when missing replies become a fault).
    """

    name: str = 'driver'
    #: True if the driver also offers ``send_set(codes, *, enable, now_s, keepalive=False) -> seq``
    #: and ``poll_answer(wait_s) -> DeviceReading | None``: one exchange split in two, so that the
    #: answer can be collected one period later
    #: (:meth:`micro_platform_hw.core.BridgeCore.send_cycle`).
    split_phase: bool = False

    @abstractmethod
    def open(self) -> None:
        """Acquire the device; raise HardwareError with a message saying what to check."""

    @abstractmethod
    def configure(self, config: DeviceConfig, *, now_s: float, timeout_s: float) -> DeviceReading:
        """Send the configuration and wait for the device's answer (HardwareError if none)."""

    @abstractmethod
    def exchange(
        self, codes: tuple[int, int, int], *, enable: bool, now_s: float, keepalive: bool = False
    ) -> DeviceReading | None:
        """Send a set-point; return the newest reply received so far (None if none arrived).

        ``keepalive``: not a sample (lockstep devices do not advance); drivers without the notion
        ignore it.
        """

    @abstractmethod
    def clear_fault(self, *, now_s: float, timeout_s: float) -> DeviceReading | None:
        """Ask the device to clear its latched faults; return its answer (None if none in time)."""

    def resync(
        self, config: DeviceConfig, *, now_s: float, timeout_s: float
    ) -> DeviceReading | None:
        """Re-establish the device's session and configuration at a fault reset (drivers without a
        session: nothing to do, None)."""
        return None

    @property
    def device_restarted(self) -> bool:
        """True if the device restarted since the previous configure (drivers that cannot tell:
        False)."""
        return False

    @abstractmethod
    def close(self) -> None:
        """Release the device (idempotent)."""

    def describe(self) -> str:
        """Human-readable address for logs and diagnostics."""
        return self.name

    def stats(self) -> dict[str, float]:
        """Link statistics for diagnostics (frames sent, replies, bad frames, rtt)."""
        return {}
