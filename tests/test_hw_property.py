"""Property: whatever command stream arrives (garbage included), the device never sees a voltage
outside the limits or a step above the slew limit.

The host side is the real pipeline (BridgeCore -> SafetySupervisor -> LinkDriver -> protocol
bytes); the device is the real DeviceEmulator, reached through an in-process transport with a
test-driven clock, so hypothesis can run hundreds of streams quickly. The assertions are on what
the emulator decoded.

Tolerances: the DAC quantises to 10 V / 65535 = 153 uV (round to nearest: 1/2 code each side, so 1
code between two frames), and host_time_us is rounded to 1 us on each of two frames (slew * 2 us).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from micro_platform_hw import protocol as P
from micro_platform_hw.core import BridgeCore, ScaleConversion
from micro_platform_hw.drivers.link import LinkDriver
from micro_platform_hw.emulator import DeviceEmulator, EmulatorConfig, LoopbackTransport

from hw_session_helpers import TEST_KEY
from micro_platform_hw.safety import LinkLimits, SafetyLimits

CODE_V = 10.0 / P.CODE_MAX


class Clock:
    """Test-driven monotonic clock."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
anyfloat = st.one_of(
    finite,
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([-1.0, 0.0, 5.0, 10.0, 11.0]),
)
command = st.one_of(
    st.lists(anyfloat, min_size=3, max_size=3),
    st.lists(finite, min_size=3, max_size=3),
    st.lists(anyfloat, min_size=0, max_size=6),
    st.just('garbage'),
    st.none(),
    st.lists(st.text(max_size=3), min_size=3, max_size=3),
)
op = st.tuples(
    st.floats(min_value=0.0, max_value=0.03), st.one_of(st.none(), command), st.booleans()
)


@st.composite
def limits(draw: st.DrawFn) -> SafetyLimits:
    lo = [draw(st.floats(0.0, 5.0)) for _ in range(3)]
    hi = [draw(st.floats(low + 0.5, 10.0)) for low in lo]
    safe = [draw(st.floats(low, high)) for low, high in zip(lo, hi)]
    return SafetyLimits(
        voltage_min=tuple(lo),
        voltage_max=tuple(hi),
        safe_voltage=tuple(safe),
        slew_rate_v_per_s=draw(st.floats(10.0, 5000.0)),
        watchdog_s=draw(st.floats(0.02, 0.2)),
        max_consecutive_rejects=draw(st.integers(1, 20)),
    )


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lim=limits(), ops=st.lists(op, min_size=1, max_size=150))
def test_device_never_sees_unsafe_voltage(lim: SafetyLimits, ops: list) -> None:
    """Random streams: limits and slew hold on every frame the device decoded."""
    clock = Clock()
    emu = DeviceEmulator(
        EmulatorConfig(stepping='wall', settle_steps=0),
        key=TEST_KEY,
        check_slew_v_per_s=lim.slew_rate_v_per_s,
        now_s=clock.t,
    )
    driver = LinkDriver(
        'loopback://',
        key=TEST_KEY,
        transport=LoopbackTransport(emu, clock),
        reply_wait_s=0.0,
        clock=clock,
    )
    core = BridgeCore(driver, limits=lim, link=LinkLimits(), scale=ScaleConversion(), clock=clock)
    core.open(timeout_s=0.1)
    core.enable()
    for dt, cmd, try_reset in ops:
        clock.t += dt
        if cmd is not None:
            core.command(cmd)
        core.cycle()
        if try_reset:
            core.reset_fault(timeout_s=0.0)
    assert emu.trace, 'the device received no set-point'
    codes = np.array([c for _, c, _ in emu.trace], dtype=float)
    volts = codes * CODE_V
    assert np.all(volts >= np.asarray(lim.voltage_min) - CODE_V), volts.min(axis=0)
    assert np.all(volts <= np.asarray(lim.voltage_max) + CODE_V), volts.max(axis=0)
    assert np.all(np.isfinite(volts))
    tol = CODE_V + lim.slew_rate_v_per_s * 2e-6
    assert emu.stats.max_step_excess_v <= tol, (emu.stats.max_step_excess_v, tol)
    # the first frame is the safe voltage (start disabled at safe)
    assert np.all(np.abs(volts[0] - np.asarray(lim.safe_voltage)) <= CODE_V)
    core.close()


def test_known_garbage_stream_exact() -> None:
    """A fixed stream (NaN burst, out-of-range, huge steps, silence) with the slew at 100 V/s, dt =
    10 ms: the device sees a ramp of exactly 1 V per frame, never above voltage_max = 8 V."""
    clock = Clock()
    lim = SafetyLimits(
        voltage_max=(8.0, 8.0, 8.0),
        slew_rate_v_per_s=100.0,
        watchdog_s=0.5,
        max_consecutive_rejects=5,
    )
    emu = DeviceEmulator(
        EmulatorConfig(settle_steps=0), key=TEST_KEY, check_slew_v_per_s=100.0, now_s=clock.t
    )
    driver = LinkDriver(
        'loopback://',
        key=TEST_KEY,
        transport=LoopbackTransport(emu, clock),
        reply_wait_s=0.0,
        clock=clock,
    )
    core = BridgeCore(
        driver,
        limits=lim,
        link=LinkLimits(reply_timeout_s=1.0, stale_s=1.0),
        scale=ScaleConversion(),
        clock=clock,
    )
    core.open(timeout_s=0.1)
    core.enable()
    stream = [[1e9, math.inf, -5.0], [math.nan] * 3, [20.0, 20.0, 20.0]] + [[20.0] * 3] * 12
    for cmd in stream:
        clock.t += 0.01
        core.command(cmd)
        core.cycle()
    v = np.array([c for _, c, _ in emu.trace], dtype=float) * CODE_V
    # frames 0 and 1: only rejected commands so far (Inf, NaN) -> ARMED at the safe 0 V;
    # from frame 2 on: goal 20 V clamped to 8 V, reached at 1 V per 10 ms frame
    expected = np.minimum(np.maximum(np.arange(len(stream)) - 1.0, 0.0), 8.0)
    assert len(v) == len(stream)
    for ch in range(3):
        assert np.allclose(v[:, ch], expected, atol=CODE_V), v[:, ch]
    assert core.supervisor.counters.rejected == 2 and core.supervisor.counters.clamped == [
        13,
        13,
        13,
    ]


def test_split_cycle_sends_now_and_collects_the_answer_later() -> None:
    """BridgeCore.send_cycle / finish_cycle (the inner loop's pipelined exchange) over the real
    driver and emulator: the set-point leaves at send_cycle (the device has it before finish_cycle
    is called), finish_cycle returns the answer to that frame (``answered``) with the safety chain
    applied (a command above voltage_max is clamped to it), and the calls out of order are refused
    with a message; a driver that cannot split refuses."""
    import pytest

    from micro_platform_control.errors import HardwareError
    from micro_platform_hw.drivers.base import Driver

    clock = Clock()
    lim = SafetyLimits(voltage_max=(8.0, 8.0, 8.0), slew_rate_v_per_s=1e6)
    emu = DeviceEmulator(
        EmulatorConfig(stepping='wall', settle_steps=0), key=TEST_KEY, now_s=clock.t
    )
    driver = LinkDriver(
        'loopback://',
        key=TEST_KEY,
        transport=LoopbackTransport(emu, clock),
        reply_wait_s=0.0,
        clock=clock,
    )
    core = BridgeCore(driver, limits=lim, link=LinkLimits(), scale=ScaleConversion(), clock=clock)
    core.open(timeout_s=0.1)
    core.enable()
    with pytest.raises(HardwareError, match=r'finish_cycle\(\) without send_cycle\(\)'):
        core.finish_cycle(wait_s=0.0)
    sent = []
    for k, volts in enumerate([(1.0, 2.0, 3.0), (1.0, 2.0, 3.0), (9.0, 9.0, 9.0)]):
        clock.t += 1e-3
        core.command(volts)
        core.send_cycle()
        sent.append(list(emu.stats.last_code))  # the device has the frame before finish_cycle
        clock.t += 1e-3
        sample = core.finish_cycle(wait_s=0.0)
        assert sample.answered and sample.positions_m is not None, k
        assert sent[-1] == list(sample.codes), k
    # the first frame after enable is the safe voltage (the supervisor starts there), then the
    # commands, the last one clamped to voltage_max
    assert sent[1] == [int(c) for c in P.volts_to_codes([1.0, 2.0, 3.0])]
    assert sent[2] == [int(c) for c in P.volts_to_codes([8.0, 8.0, 8.0])]
    assert Driver.split_phase is False
    core.driver.split_phase = False  # as a driver without send_set/poll_answer
    with pytest.raises(HardwareError, match='cannot split an exchange; use cycle'):
        core.send_cycle()
    core.close()
