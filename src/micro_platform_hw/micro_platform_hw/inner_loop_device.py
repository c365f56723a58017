"""The hardware bridge's device as the inner loop sees it: one exchange per sample, in the loop's
own process.

:func:`bridge_device` is the ``device_factory`` of
:class:`micro_platform_control.realtime.process.LoopProcess` for hardware: it validates the bridge
parameters (:func:`micro_platform_hw.config.validate_params`), builds the same
:class:`~micro_platform_hw.core.BridgeCore` the node uses (driver, safety supervisor, link
monitor), opens and configures the device, and arms the supervisor. Per sample of the loop::

    read():   core.cycle()            send the set-point the loop wrote last period (through the supervisor:
                                      validate, clamp, slew, watchdog), receive the scales the device latched
    write(v): core.command(v)         the loop's DAC volts, sent at the next cycle

so a voltage computed from the scales of sample k reaches the device at sample k + 1: one sample of
computation delay, the delay the ``*_d1`` laws are designed for. Every safety rule of the bridge
applies unchanged (the loop's own clamp is inside the same limits). A cycle without an answer gives
``None`` (the loop holds its output); a fault the supervisor latches ramps the outputs to the safe
voltage whatever the loop writes. :meth:`BridgeDevice.park` ramps to safe at the end;
:meth:`BridgeDevice.close` closes the device.

With a driver that can split an exchange (the link driver: ``split_phase``) the exchange is
pipelined::

    read():   core.finish_cycle()     the answer to the frame sent last period (waits at most reply_wait_s
                                      more if it is not in yet)
    write(v): core.command(v); core.send_cycle()     the new set-point leaves at once, right after the law

The device latches its counters when a frame arrives and applies the frame's codes from then on, so
the delay from a latched sample to the output computed from it is still one period: the ``*_d1``
laws' design delay. What changes is the time the round trip may take: a period minus the loop's own
work (read, law, send: about 0.1 ms in Python), instead of ``reply_wait_s`` out of the period in
which the loop also waits. With link protocol v2 the emulator answers in 0.4-0.6 ms (p50-p99, idle
machine), too late for a blocking 0.4 ms wait but well inside a period.

:meth:`BridgeDevice.start` measures the round trip (:data:`RTT_PROBES` frames one period apart,
outputs safe) and checks it against that budget; :attr:`BridgeDevice.notes` says what it found, and
a round trip whose p99 leaves less than :data:`LOOP_WORK_BUDGET_S` of the period is reported as a
delay the laws are not designed for.
"""  # noqa: E501

from __future__ import annotations

import time
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.errors import MicroPlatformError
from micro_platform_hw.config import validate_params
from micro_platform_hw.core import BridgeCore
from micro_platform_hw import protocol as P
from micro_platform_hw.drivers import make_driver
from micro_platform_hw.safety import Fault

__all__ = [
    'BridgeDevice',
    'bridge_device',
    'RTT_PROBES',
    'LOOP_WORK_BUDGET_S',
    'LOOP_SEND_OFFSET_S',
    'PHASE_STEPS',
    'grid_aligned_start_ns',
]

#: Frames sent at start to measure the link round trip (one period apart, outputs at the safe
#: codes).
RTT_PROBES = 100
#: The probes' send phase sweeps the period in this many steps
#: (:meth:`BridgeDevice.aligned_start_ns`).
PHASE_STEPS = 20
#: When, after its sample starts, the loop sends its frame (read, law, telemetry: 0.25 ms p50
#: measured here at load 20): the offset :meth:`BridgeDevice.aligned_start_ns` aligns.
LOOP_SEND_OFFSET_S = 0.25e-3
#: What the loop needs of each period besides the round trip (read, law, telemetry, send; measured
#: about 0.1 ms p99 in Python on the project machine, docs/benchmarks.md), with margin.
LOOP_WORK_BUDGET_S = 0.25e-3


def grid_aligned_start_ns(
    start_ns: int,
    offsets_s: Sequence[float],
    *,
    period_ns: int,
    send_offset_s: float = LOOP_SEND_OFFSET_S,
) -> int:
    """The first time at or after ``start_ns`` (ns) at which a loop whose frames leave
    ``send_offset_s`` after each sample start sends them at the median of ``offsets_s``, modulo
    the period: the send phase that reaches the device half-way between two of its samples
    (:meth:`BridgeDevice.aligned_start_ns`)."""
    target_ns = int(round((float(np.median(np.asarray(offsets_s))) - send_offset_s) * 1e9))
    return start_ns + (target_ns - start_ns) % period_ns


class BridgeDevice:
    """See the module docstring."""

    def __init__(self, params: Mapping[str, Any]) -> None:
        self.cfg = validate_params(dict(params))
        cfg = self.cfg
        driver = make_driver(
            cfg.driver,
            cfg.device_address,
            sample_rate_hz=cfg.sample_rate_hz,
            v_lo=cfg.v_lo,
            v_hi=cfg.v_hi,
            reply_wait_s=cfg.reply_wait_s,
            key_file=cfg.link_key_file,
        )
        self.core = BridgeCore(
            driver,
            limits=cfg.limits,
            link=cfg.link,
            scale=cfg.scale,
            v_lo=cfg.v_lo,
            v_hi=cfg.v_hi,
            device_watchdog_ms=cfg.device_watchdog_ms,
        )
        self.last_fault: str | None = None
        self.late_answers = (
            0  # samples whose answer was not in by the read (reply_wait_s included)
        )
        self.split = False
        self.rtt_probe_s: list[float] = []
        self.grid_offsets_s: list[float] = []
        self.notes: list[str] = []
        #: answers whose device sample did not advance by the host's samples since the last one
        #: (the law then saw another delay than its design's): :meth:`aligned_start_ns`
        self.grid_slips = 0
        self._last_grid: tuple[float, float] | None = None  # (host send s, device time s)

    def start(self) -> None:
        """Open and configure the device (raises HardwareError naming the device), then measure the
        round trip and the device's sample grid (:meth:`measure_round_trip`). The supervisor is
        armed at the loop's first sample (:meth:`read`): until then no frames flow, and the link
        and device watchdogs must not count that wait."""
        self.core.open(timeout_s=self.cfg.configure_timeout_s)
        self._armed = False
        self.split = bool(self.core.driver.split_phase)
        self.rtt_probe_s = self.measure_round_trip() if self.split else []
        self.notes = self._round_trip_notes()

    def measure_round_trip(self, n: int = RTT_PROBES) -> list[float]:
        """Round trips (s) of ``n`` CMD_SET frames at the safe codes with outputs disabled, each
        awaited for up to one period (the loop's budget); unanswered ones are left out.

        The probes are spaced ``T (1 + 1/PHASE_STEPS)`` apart, so that their send phase sweeps the
        period evenly; each answer's ``sent_s - dev_time`` (host send time minus the device time of
        the latched sample) goes to :attr:`grid_offsets_s` for :meth:`aligned_start_ns`.
        """
        driver = self.core.driver
        period = 1.0 / self.cfg.sample_rate_hz
        safe = self.core.safe_codes()
        rtts: list[float] = []
        offsets: list[float] = []
        dev0: int | None = None
        t_next = time.monotonic()
        for _ in range(n):
            seq = driver.send_set(safe, enable=False, now_s=self.core.clock())  # type: ignore[attr-defined]
            reading = driver.poll_answer(period)  # type: ignore[attr-defined]
            if reading is not None and reading.echo_seq == seq:
                rtts.append(reading.rtt_s)
                if dev0 is None:
                    dev0 = reading.dev_time_us
                offsets.append(reading.sent_s - P.u32_delta(reading.dev_time_us, dev0) * 1e-6)
            t_next += period * (1.0 + 1.0 / PHASE_STEPS)
            time.sleep(max(0.0, t_next - time.monotonic()))
        self.grid_offsets_s = offsets
        return rtts

    def aligned_start_ns(self, start_ns: int) -> int:
        """The first loop start at or after ``start_ns`` whose frames reach the device in the
        middle of its sample period.

        The device samples on its own grid ``c + j T`` and latches, for a frame arriving at ``a``,
        the sample ``j = floor((a - c)/T)``; the codes it applies are those in force at each grid
        instant. A frame sent at host time ``s`` arrives at ``s + delta``; the probes of
        :meth:`measure_round_trip` give ``w = s - j T = c - delta + f T`` with the arrival phase
        ``f`` in [0, 1) swept evenly, so the median of ``w`` is the send phase that arrives at
        ``f = 1/2``. A loop whose frames leave at ``t_0 + k T + LOOP_SEND_OFFSET_S`` then keeps
        half a period of margin on both sides for the link's jitter: every frame's codes act at
        the next grid instant and every answer holds the next sample, exactly the one sample of
        delay the ``*_d1`` laws are designed for. Unaligned, a frame whose arrival jitters across a
        grid instant has its codes held for two samples or never applied, and its answer repeats
        or skips a sample (counted as :attr:`grid_slips`).

        Without grid measurements (a blocking driver, or too few answers) ``start_ns`` is
        returned unchanged. The device and the host must share the clock rate: the emulator on
        this host does; a board with its own oscillator drifts by its ppm off the host's, which
        the slips then show.
        """
        offsets = self.grid_offsets_s
        if len(offsets) < RTT_PROBES // 2:
            return start_ns
        period_ns = int(round(1e9 / self.cfg.sample_rate_hz))
        aligned = grid_aligned_start_ns(start_ns, offsets, period_ns=period_ns)
        self.notes.append(
            f'device sample grid: loop start moved by {(aligned - start_ns) / 1e3:.0f} us so '
            'that frames reach the device in the middle of its sample period (the law sees '
            'exactly one sample of delay)'
        )
        return aligned

    def _round_trip_notes(self) -> list[str]:
        if not self.split:
            return [
                f'device link: {self.core.driver.name} exchanges block for their answer '
                f'(reply_wait_s {self.cfg.reply_wait_s * 1e3:g} ms of each period)'
            ]
        period = 1.0 / self.cfg.sample_rate_hz
        rtts = np.asarray(self.rtt_probe_s)
        if rtts.size < RTT_PROBES // 2:
            return [
                f'device link: only {rtts.size} of {RTT_PROBES} probe frames answered within a '
                'period; '
                'answers will come a sample late or not at all (check the device and the link)'
            ]
        p50, p99 = (float(np.percentile(rtts, q)) for q in (50, 99))
        budget = period - LOOP_WORK_BUDGET_S
        text = (
            f'device link round trip p50 {p50 * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms ({rtts.size} '
            'probes), '
            f'budget {budget * 1e3:.2f} ms (a period minus {LOOP_WORK_BUDGET_S * 1e3:g} ms for '
            'the loop)'
        )
        if p99 > budget:
            text += (
                '; ABOVE the budget: answers will often come a sample late and the law will see '
                'two samples '
                'of delay instead of its design\'s one (lower the rate, or a faster link)'
            )
        else:
            text += (
                '; answers arrive within the period: the law sees its design delay of one sample'
            )
        return [text]

    def _arm(self) -> None:
        """Clear a device latch left from the wait (its watchdog ran), restart the link
        supervision, arm."""
        self.core.driver.clear_fault(now_s=self.core.clock(), timeout_s=0.2)
        self.core.monitor.start(self.core.clock())
        self.core.enable()
        self._armed = True
        if self.split:
            self.core.send_cycle()  # the first frame: the loop's first read collects its answer

    def read(self) -> NDArray[np.float64] | None:
        """One exchange (pipelined: the answer to last period's frame); the positions (m) the
        device latched, or None without an answer."""
        if not getattr(self, '_armed', False):
            self._arm()
        try:
            if self.split:
                sample = self.core.finish_cycle(wait_s=self.cfg.reply_wait_s)
            else:
                sample = self.core.cycle()
        except MicroPlatformError as exc:
            self.core.supervisor.latch(Fault.LINK_TIMEOUT, self.core.clock(), str(exc))
            return None
        if not sample.answered:
            self.late_answers += 1
        elif sample.reading is not None and sample.device_time_s is not None:
            self._count_slip(sample.reading.sent_s, sample.device_time_s)
        if sample.new_faults:
            self.last_fault = f'{sample.new_faults.name}: {self.core.supervisor.fault_detail}'
        return sample.positions_m

    def _count_slip(self, sent_s: float, device_time_s: float) -> None:
        if self._last_grid is not None:
            period = 1.0 / self.cfg.sample_rate_hz
            host_steps = round((sent_s - self._last_grid[0]) / period)
            device_steps = round((device_time_s - self._last_grid[1]) / period)
            if host_steps != device_steps:
                self.grid_slips += 1
        self._last_grid = (sent_s, device_time_s)

    def write(self, volts: NDArray[np.float64]) -> None:
        """The loop's volts: sent at once (pipelined), else with the next exchange."""
        self.core.command([float(v) for v in volts])
        if self.split:
            try:
                self.core.send_cycle()
            except MicroPlatformError as exc:
                self.core.supervisor.latch(Fault.LINK_TIMEOUT, self.core.clock(), str(exc))

    def park(self) -> bool:
        """Ramp the outputs to the safe voltage (bounded); True if reached."""
        return self.core.ramp_to_safe(period_s=1.0 / self.cfg.sample_rate_hz)

    def close(self) -> None:
        """Close the device."""
        self.core.close()

    def status(self) -> dict[str, Any]:
        """Supervisor state and counters (for the final report)."""
        sup = self.core.supervisor
        return {
            'state': sup.state.value,
            'faults': sup.faults.name or 'NONE',
            'fault_detail': sup.fault_detail,
            'cycles': self.core.stats.cycles,
            'replies': self.core.stats.replies,
            'missed_replies': self.core.stats.missed,
            'late_answers': self.late_answers,
            'grid_slips': self.grid_slips,
            'round_trip': self.notes,
        }


def bridge_device(**params: Any) -> BridgeDevice:
    """``device_factory`` for the loop process: the bridge parameters as keyword arguments."""
    return BridgeDevice(params)
