"""The bridge without ROS: supervisor + link monitor + driver + unit conversions, one ``cycle`` per
sample.

The ROS node (:mod:`micro_platform_hw.hardware_bridge`) only calls these methods from its timer,
its subscription and its services. Per cycle, at host time ``now_s``:

1. ``volts = supervisor.step(now_s)`` (watchdog, slew toward the goal or the safe voltage);
2. ``codes = volts_to_codes(volts)``; ``driver.exchange(codes, enable=state is RUNNING)``;
3. a reply updates the link monitor, unwraps the int32 counters to int64 and converts them to
   metres, ``position_m = sign * counts * resolution_m``; its ``fault_latched``/encoder bits latch
   faults;
4. the link monitor's timeout/stale checks latch faults.

The sample time of a reply is estimated as the midpoint of its round trip, ``sent + rtt / 2``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.errors import HardwareError, InvalidInputError
from micro_platform_hw import protocol as P
from micro_platform_hw.drivers.base import DeviceConfig, DeviceReading, Driver
from micro_platform_hw.safety import (
    BridgeState,
    CommandVerdict,
    DacReadbackCheck,
    Fault,
    LinkLimits,
    LinkMonitor,
    SafetyLimits,
    SafetySupervisor,
)

__all__ = ['ScaleConversion', 'Sample', 'BridgeCore']


#: The device's own slew limit is this many times the host's (``slew_rate_v_per_s``): a backstop
#: for a host that misbehaves, not a second shaping of every ramp. At 1x the device, which slews in
#: wall time from each frame's arrival (mid-period in the real-time loop), lagged every step the
#: host had already slew-limited, and the fast law's 1 um step overshot (docs/benchmarks.md).
DEVICE_SLEW_MARGIN = 2.0


@dataclass(frozen=True)
class ScaleConversion:
    """Counts -> metres: ``sign * counts * resolution_m`` per channel."""

    resolution_m: float = 5e-9
    sign: tuple[int, int, int] = (1, 1, 1)

    def __post_init__(self) -> None:
        """Validate."""
        if not (math.isfinite(self.resolution_m) and 0 < self.resolution_m < 1e-3):
            raise InvalidInputError(
                f'scale resolution must be in (0, 1e-3) m per count, got {self.resolution_m!r}'
            )
        if len(self.sign) != 3 or any(s not in (-1, 1) for s in self.sign):
            raise InvalidInputError(
                f'scale sign must be 3 entries of +1/-1, got {list(self.sign)}'
            )


@dataclass(frozen=True)
class Sample:
    """What one cycle produced: applied volts and, if a reply came, positions (m) and the sample
    time."""

    volts: NDArray[np.float64]
    codes: tuple[int, int, int]
    positions_m: NDArray[np.float64] | None
    sample_time_s: float | None
    reading: DeviceReading | None
    new_faults: Fault = Fault.NONE
    device_time_s: float | None = None
    answered: bool = False  # the reading answers this cycle's own frame


@dataclass
class _LinkStats:
    cycles: int = 0
    replies: int = 0
    missed: int = 0
    rtt_s: list[float] = field(default_factory=list)


class BridgeCore:
    """See the module docstring. ``clock`` gives host monotonic seconds (``time.monotonic`` by
    default)."""

    def __init__(
        self,
        driver: Driver,
        *,
        limits: SafetyLimits,
        link: LinkLimits,
        scale: ScaleConversion,
        v_lo: float = 0.0,
        v_hi: float = 10.0,
        device_watchdog_ms: int = 50,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (math.isfinite(v_lo) and math.isfinite(v_hi) and v_lo < v_hi):
            raise InvalidInputError(
                f'DAC range must be finite with v_lo < v_hi, got [{v_lo}, {v_hi}] V'
            )
        if not (
            limits.voltage_min[0] >= v_lo - 1e-12
            and max(limits.voltage_max) <= v_hi + 1e-12
            and min(limits.voltage_min) >= v_lo - 1e-12
        ):
            raise InvalidInputError(
                f'voltage limits {limits.voltage_min}..{limits.voltage_max} V exceed the '
                f'DAC range [{v_lo}, {v_hi}] V'
            )
        self.driver = driver
        self.limits = limits
        self.scale = scale
        self.v_lo, self.v_hi = v_lo, v_hi
        self.device_watchdog_ms = int(device_watchdog_ms)
        self.clock = clock
        self.supervisor = SafetySupervisor(limits)
        self.monitor = LinkMonitor(link, resolution_m=scale.resolution_m)
        self.stats = _LinkStats()
        self._unwrapped: NDArray[np.int64] | None = None
        self._raw_prev: tuple[int, int, int] | None = None
        self._last_dev_time_us: int | None = None
        self.device_time_s = 0.0  # device latch time, unwrapped, from the first reply (s)
        self.last_reading: DeviceReading | None = None
        self.is_open = False
        self._device_config: DeviceConfig | None = None
        self.readback: DacReadbackCheck | None = None
        #: time base of the read-back's slewing bound: False = host time; True = device time (a
        #: lockstep device slews per sample, however long the host takes per sample: hardware in
        #: the loop)
        self.readback_on_device_time = False
        self._in_flight: tuple[NDArray[np.float64], tuple[int, int, int], Fault] | None = None

    # ------------------------------------------------------------------ lifecycle
    def safe_codes(self) -> tuple[int, int, int]:
        """The safe voltage as DAC codes."""
        c = P.volts_to_codes(self.limits.safe_voltage, v_lo=self.v_lo, v_hi=self.v_hi)
        return (int(c[0]), int(c[1]), int(c[2]))

    def open(self, *, timeout_s: float = 2.0) -> DeviceReading:
        """Open the driver and configure the device (its watchdog, slew limit and safe codes)."""
        self.driver.open()
        try:
            slew_codes_per_ms = max(
                1,
                int(
                    min(
                        0xFFFF,
                        math.floor(
                            self.limits.slew_rate_v_per_s
                            * DEVICE_SLEW_MARGIN
                            * 1e-3
                            / (self.v_hi - self.v_lo)
                            * P.CODE_MAX
                        ),
                    )
                ),
            )
            self._device_config = DeviceConfig(
                self.device_watchdog_ms, slew_codes_per_ms, self.safe_codes()
            )
            self.readback = DacReadbackCheck(
                safe_codes=self.safe_codes(), slew_codes_per_ms=slew_codes_per_ms
            )
            reading = self.driver.configure(
                self._device_config, now_s=self.clock(), timeout_s=timeout_s
            )
        except Exception:
            self.driver.close()
            raise
        self.is_open = True
        now = self.clock()
        self.monitor.start(now)
        self._absorb(reading, now)
        return reading

    def enable(self) -> None:
        """Arm the supervisor (commands apply from the first valid one)."""
        self.supervisor.enable(self.clock())

    def disable(self) -> None:
        """Disarm (outputs ramp to safe in the following cycles)."""
        self.supervisor.disable(self.clock())

    def command(self, volts: object) -> CommandVerdict:
        """Offer a voltage command (validated, clamped; applied only when armed/running)."""
        return self.supervisor.command(volts, self.clock())

    # ------------------------------------------------------------------ cycle
    def _absorb(
        self, reading: DeviceReading, now_s: float, *, sampled: bool = True
    ) -> tuple[NDArray[np.float64], Fault, str]:
        raw = reading.counts
        if self._unwrapped is None or self._raw_prev is None:
            self._unwrapped = np.asarray(raw, dtype=np.int64)
        else:
            self._unwrapped = self._unwrapped + np.asarray(
                [P.i32_delta(raw[i], self._raw_prev[i]) for i in range(3)], dtype=np.int64
            )
        self._raw_prev = raw
        pos = (
            np.asarray(self.scale.sign, dtype=float)
            * self._unwrapped.astype(float)
            * self.scale.resolution_m
        )
        dev_dt = (
            0.0
            if self._last_dev_time_us is None
            else P.u32_delta(reading.dev_time_us, self._last_dev_time_us) * 1e-6
        )
        if self._last_dev_time_us is None:
            self.device_time_s = reading.dev_time_us * 1e-6
        else:
            self.device_time_s += dev_dt
        self._last_dev_time_us = reading.dev_time_us
        fault, detail = self.monitor.on_reply(
            now_s,
            dev_time_us=reading.dev_time_us,
            dev_dt_s=dev_dt,
            positions_m=pos,
            sampled=sampled,
        )
        if reading.fault_latched:
            fault |= Fault.DEVICE_FAULT
            detail = (
                detail + '; ' if detail else ''
            ) + f'device latched {reading.fault_latched!r}'
        if reading.status & P.ENCODER_ERRORS:
            fault |= Fault.ENCODER
            detail = (
                detail + '; ' if detail else ''
            ) + f'encoder error bits {int(reading.status & P.ENCODER_ERRORS):#x}'
        more, more_detail = self._check_device_state(reading, now_s)
        if more:
            fault |= more
            detail = (detail + '; ' if detail else '') + more_detail
        self.last_reading = reading
        return pos, fault, detail

    def _check_device_state(self, reading: DeviceReading, now_s: float) -> tuple[Fault, str]:
        """DEVICE_UNCONFIGURED (reply without CONFIGURED) and DAC_MISMATCH (read-back of the
        applied codes)."""
        if not reading.status & P.Status.CONFIGURED:
            return Fault.DEVICE_UNCONFIGURED, (
                'device reports it is not configured (restarted, or configured '
                'by another host); reset_fault re-configures it'
            )
        if self.readback is None:
            return Fault.NONE, ''
        t = self.device_time_s if self.readback_on_device_time else now_s
        return self.readback.check(
            now_s=t,
            sent_codes=reading.sent_codes,
            sent_enable=reading.sent_enable,
            applied=reading.dac_applied,
            enabled=bool(reading.status & P.Status.ENABLED),
            slew_limited=bool(reading.status & P.Status.SLEW_LIMITED),
        )

    def cycle(self, *, keepalive: bool = False) -> Sample:
        """One sample: step the supervisor, exchange with the device, supervise the link.

        ``keepalive``: a frame that only keeps the device and the link supervision alive
        (hardware-in-the-loop with a lockstep device, where every ordinary frame is one plant
        sample); its set-point is the present output and the supervisor is not stepped.
        """
        self._in_flight = None
        volts, codes, enable, keepalive, now, before = self._begin_cycle(keepalive)
        reading = self.driver.exchange(codes, enable=enable, now_s=now, keepalive=keepalive)
        return self._end_cycle(reading, volts, codes, keepalive, before)

    def send_cycle(self) -> None:
        """First half of a split cycle (drivers with ``split_phase``): step the supervisor and send
        the set-point without waiting; :meth:`finish_cycle` collects the answer, typically one
        period later.

        The real-time inner loop sends right after its law and reads the answer at its next sample,
        so the round trip may take up to a period minus the loop's own work, where :meth:`cycle`
        allows only its ``reply_wait_s`` (``docs/benchmarks.md``, real time through the bridge).
        """
        if not self.driver.split_phase:
            raise HardwareError(
                f'bridge core: driver {self.driver.name!r} cannot split an exchange; use cycle()'
            )
        volts, codes, enable, keepalive, now, before = self._begin_cycle(False)
        self.driver.send_set(codes, enable=enable, now_s=now)  # type: ignore[attr-defined]
        self._in_flight = (volts, codes, before)

    def finish_cycle(self, *, wait_s: float) -> Sample:
        """Second half of a split cycle: the newest answer (waiting at most ``wait_s`` for the
        answer to the frame :meth:`send_cycle` sent), then the link supervision, as
        :meth:`cycle`."""
        if self._in_flight is None:
            raise HardwareError('bridge core: finish_cycle() without send_cycle()')
        volts, codes, before = self._in_flight
        self._in_flight = None
        reading = self.driver.poll_answer(wait_s)  # type: ignore[attr-defined]
        return self._end_cycle(reading, volts, codes, False, before)

    def _begin_cycle(
        self, keepalive: bool
    ) -> tuple[NDArray[np.float64], tuple[int, int, int], bool, bool, float, Fault]:
        if not self.is_open:
            raise HardwareError('bridge core: cycle() before open()')
        now = self.clock()
        before = self.supervisor.faults
        if keepalive:
            self.supervisor.check_watchdog(now)
            if self.supervisor.state is BridgeState.FAULT and not self.supervisor.at_safe():
                keepalive = False  # ramping to safe takes real samples
        volts = self.supervisor.output.copy() if keepalive else self.supervisor.step(now)
        codes_arr = P.volts_to_codes(volts, v_lo=self.v_lo, v_hi=self.v_hi)
        codes = (int(codes_arr[0]), int(codes_arr[1]), int(codes_arr[2]))
        enable = self.supervisor.state is BridgeState.RUNNING
        return volts, codes, enable, keepalive, now, before

    def _end_cycle(
        self,
        reading: DeviceReading | None,
        volts: NDArray[np.float64],
        codes: tuple[int, int, int],
        keepalive: bool,
        before: Fault,
    ) -> Sample:
        self.stats.cycles += 1
        pos = None
        t_sample = None
        after = self.clock()
        if reading is not None:
            self.stats.replies += 1
            if len(self.stats.rtt_s) < 100_000:
                self.stats.rtt_s.append(reading.rtt_s)
            pos, fault, detail = self._absorb(reading, after, sampled=not keepalive)
            t_sample = reading.sent_s + 0.5 * reading.rtt_s
            if fault:
                self.supervisor.latch(fault, after, detail)
        else:
            self.stats.missed += 1
        fault, detail = self.monitor.check(after)
        if fault:
            self.supervisor.latch(fault, after, detail)
        answered = (
            reading is not None
            and getattr(self.driver, 'last_sent_seq', reading.echo_seq) == reading.echo_seq
        )
        return Sample(
            volts,
            codes,
            pos,
            t_sample,
            reading,
            Fault(self.supervisor.faults & ~before),
            self.device_time_s if reading is not None else None,
            answered,
        )

    def causes_present(self) -> Fault:
        """Latched causes that are still there now (reset is refused while any is)."""
        now = self.clock()
        present = Fault.NONE
        link_fault, _ = self.monitor.check(now)
        present |= link_fault
        if self.monitor.last_reply_s is None:
            present |= Fault.LINK_TIMEOUT
        r = self.last_reading
        if r is not None and r.status & P.ENCODER_ERRORS:
            present |= Fault.ENCODER
        if r is not None and r.fault_latched:
            present |= Fault.DEVICE_FAULT
        if r is not None and not r.status & P.Status.CONFIGURED:
            present |= Fault.DEVICE_UNCONFIGURED
        return present

    def reset_fault(self, *, timeout_s: float = 0.5) -> tuple[bool, str]:
        """Re-open the device session and re-send its configuration (a restarted device is
        configured again), clear the device latch, then the host latch if every cause is gone."""
        if self.supervisor.state is not BridgeState.FAULT:
            return False, f'no fault latched (state {self.supervisor.state.value})'
        note = ''
        if self._device_config is not None:
            try:
                reading = self.driver.resync(
                    self._device_config, now_s=self.clock(), timeout_s=timeout_s
                )
            except HardwareError as exc:
                return False, f'device not reachable: {exc}; check the link, then reset again'
            if reading is not None:
                self._absorb(reading, self.clock())
                if self.driver.device_restarted:
                    note = 'the device restarted (new boot id) and was configured again; '
        if self.supervisor.faults & Fault.DEVICE_FAULT or (
            self.last_reading and self.last_reading.fault_latched
        ):
            reading = self.driver.clear_fault(now_s=self.clock(), timeout_s=timeout_s)
            if reading is None:
                return False, 'device did not answer CLEAR_FAULT; check the link, then reset again'
            self._absorb(reading, self.clock())
        if self.supervisor.faults & (Fault.COUNT_JUMP | Fault.DEVICE_UNCONFIGURED):
            self._unwrapped = (
                None  # re-reference the counters after a jump fault or a device restart
            )
        ok, message = self.supervisor.reset(self.clock(), causes_present=self.causes_present())
        return ok, note + message

    def ramp_to_safe(self, *, period_s: float, max_time_s: float = 2.0) -> bool:
        """Disable and run cycles at ``period_s`` until the outputs are at the safe voltage
        (bounded).

        Returns True if the safe voltage was reached within ``max_time_s``.
        """
        if not self.is_open:
            return True
        self.supervisor.disable(self.clock())
        deadline = self.clock() + max_time_s
        n_max = int(max_time_s / max(period_s, 1e-4)) + 10
        for _ in range(n_max):
            try:
                self.cycle()
            except HardwareError:
                return False
            if self.supervisor.at_safe():
                # one more frame so that the device has the final safe codes
                try:
                    self.cycle()
                except HardwareError:
                    return False
                return True
            if self.clock() >= deadline:
                break
            time.sleep(period_s)
        return self.supervisor.at_safe()

    def close(self) -> None:
        """Close the driver."""
        if self.is_open:
            self.driver.close()
            self.is_open = False
