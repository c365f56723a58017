"""Safety state machine of the hardware bridge as exact sequences (no ROS, time passed in).

Numbers are chosen exactly representable in binary (dt = 0.25 s, slew = 4 V/s -> 1 V per step) so
the expected outputs are exact and compared with ``==``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from micro_platform_control.errors import InvalidInputError
from micro_platform_hw.config import DEFAULTS, validate_params
from micro_platform_hw.safety import (
    BridgeState,
    Fault,
    LinkLimits,
    LinkMonitor,
    SafetyLimits,
    SafetySupervisor,
    clamp_volts,
    slew_limit,
    validate_command,
)


def _sup(**kw: object) -> SafetySupervisor:
    base = dict(
        voltage_min=0.0,
        voltage_max=10.0,
        safe_voltage=0.0,
        slew_rate_v_per_s=4.0,
        watchdog_s=1.0,
        max_consecutive_rejects=3,
    )
    base.update(kw)
    return SafetySupervisor(SafetyLimits(**base))  # type: ignore[arg-type]


def test_starts_disabled_at_safe_and_ignores_commands_until_enabled() -> None:
    """Start DISABLED at the safe voltage; a valid command is accepted but not applied."""
    s = _sup(safe_voltage=2.0)
    assert s.state is BridgeState.DISABLED
    assert s.step(0.0).tolist() == [2.0, 2.0, 2.0]
    v = s.command([5.0, 5.0, 5.0], 0.25)
    assert v.accepted and not v.applied and 'DISABLED' in v.reason
    assert s.step(0.25).tolist() == [2.0, 2.0, 2.0]
    s.enable(0.5)
    assert s.state is BridgeState.ARMED
    assert s.step(0.5).tolist() == [2.0, 2.0, 2.0]  # ARMED holds safe until a command
    assert s.step(10.0).tolist() == [2.0, 2.0, 2.0]  # and has no watchdog
    assert s.state is BridgeState.ARMED


@pytest.mark.parametrize(
    'bad',
    [
        [float('nan'), 1.0, 1.0],
        [1.0, float('inf'), 1.0],
        [1.0, 1.0, -float('inf')],
        [1.0, 2.0],
        [1.0, 2.0, 3.0, 4.0],
        ['a', 1.0, 2.0],
        None,
        'volts',
        [[1.0, 2.0, 3.0, 4.0]],
    ],
)
def test_invalid_commands_rejected_and_last_good_output_held(bad: object) -> None:
    """NaN/Inf/wrong size/non-numeric: rejected with a reason, never clamped, the goal is
    unchanged."""
    s = _sup()
    s.enable(0.0)
    s.step(0.0)
    assert s.command([3.0, 3.0, 3.0], 0.0).applied
    v = s.command(bad, 0.25)
    assert not v.accepted and not v.applied and v.reason
    assert s.step(0.25).tolist() == [1.0, 1.0, 1.0]  # still ramping toward the last good goal 3 V
    assert s.step(0.5).tolist() == [2.0, 2.0, 2.0]
    assert s.counters.rejected == 1
    assert s.state is BridgeState.RUNNING


def test_validate_command_names_the_channel() -> None:
    """The reason names the offending channel and value."""
    arr, reason = validate_command([1.0, float('nan'), 2.0])
    assert arr is None and 'V2=nan' in reason


def test_consecutive_rejects_latch_fault() -> None:
    """max_consecutive_rejects (3) rejects in a row latch REJECTS; a good one in between resets the
    count."""
    s = _sup()
    s.enable(0.0)
    s.command([1.0, 1.0, 1.0], 0.0)
    s.command([math.nan] * 3, 0.0)
    s.command([math.nan] * 3, 0.0)
    s.command([1.0, 1.0, 1.0], 0.0)
    s.command([math.nan] * 3, 0.0)
    s.command([math.nan] * 3, 0.0)
    assert s.state is BridgeState.RUNNING
    s.command([math.nan] * 3, 0.0)
    assert s.state is BridgeState.FAULT and s.faults == Fault.REJECTS


def test_clamp_hard_then_per_channel() -> None:
    """Clamp to 0..10 V first, then to the channel limits; the mask says which channels were
    clamped."""
    lim = SafetyLimits(
        voltage_min=(1.0, 0.0, 2.0), voltage_max=(8.0, 10.0, 9.0), safe_voltage=(1.0, 0.0, 2.0)
    )
    out, mask = clamp_volts(np.array([-1.0, 12.0, 5.0]), lim)
    assert out.tolist() == [1.0, 10.0, 5.0]
    assert mask.tolist() == [True, True, False]
    out, mask = clamp_volts(np.array([9.0, 0.5, 9.5]), lim)
    assert out.tolist() == [8.0, 0.5, 9.0] and mask.tolist() == [True, False, True]


def test_clamped_command_is_applied_and_counted() -> None:
    """A command above the limit is applied at the limit and counted per channel."""
    s = _sup(voltage_max=(3.0, 10.0, 10.0), slew_rate_v_per_s=1000.0)
    s.enable(0.0)
    s.step(0.0)
    v = s.command([12.0, 2.0, -5.0], 0.0)
    assert v.applied and v.clamped == (True, False, True) and v.volts == (3.0, 2.0, 0.0)
    assert s.step(0.25).tolist() == [3.0, 2.0, 0.0]
    assert s.counters.clamped == [1, 0, 1]


def test_slew_rate_limit_exact_sequence() -> None:
    """4 V/s with dt = 0.25 s: 1 V per step, up and down, per channel independently."""
    s = _sup()
    s.enable(0.0)
    s.step(0.0)
    s.command([3.0, 0.5, 0.0], 0.0)
    seq = [s.step(0.25 * k).tolist() for k in range(1, 5)]
    assert seq == [[1.0, 0.5, 0.0], [2.0, 0.5, 0.0], [3.0, 0.5, 0.0], [3.0, 0.5, 0.0]]
    s.command([0.0, 0.5, 2.0], 1.0)
    seq = [s.step(1.0 + 0.25 * k).tolist() for k in range(1, 4)]
    assert seq == [[2.0, 0.5, 1.0], [1.0, 0.5, 2.0], [0.0, 0.5, 2.0]]


def test_slew_limit_function_and_time_going_backwards() -> None:
    """slew_limit moves by at most max_step; a step with now_s earlier than the last one does not
    move."""
    assert slew_limit(np.array([0.0, 5.0]), np.array([3.0, 4.5]), 1.0).tolist() == [1.0, 4.5]
    s = _sup()
    s.enable(0.0)
    s.step(1.0)
    s.command([5.0] * 3, 1.0)
    assert s.step(0.5).tolist() == [0.0, 0.0, 0.0]


def test_host_watchdog_latches_and_ramps_to_safe() -> None:
    """No command for longer than watchdog_s (1 s) -> FAULT HOST_WATCHDOG, ramp to safe at the slew
    rate."""
    s = _sup(slew_rate_v_per_s=8.0)  # 2 V per 0.25 s
    s.enable(0.0)
    s.step(0.0)
    s.command([4.0] * 3, 0.0)
    assert s.step(0.25).tolist() == [2.0] * 3
    assert s.step(0.5).tolist() == [4.0] * 3
    assert s.step(1.0).tolist() == [4.0] * 3  # gap 1.0 s == watchdog: not yet
    assert s.state is BridgeState.RUNNING
    assert s.step(1.25).tolist() == [2.0] * 3  # gap 1.25 s > 1 s: fault, ramp down
    assert s.state is BridgeState.FAULT and s.faults == Fault.HOST_WATCHDOG
    assert 'no voltage command for 1.250 s' in s.fault_detail
    assert s.step(1.5).tolist() == [0.0] * 3
    # latched: commands are ignored, output stays safe
    v = s.command([4.0] * 3, 1.5)
    assert v.accepted and not v.applied
    assert s.step(1.75).tolist() == [0.0] * 3


def test_reset_refused_while_cause_present_then_rearms() -> None:
    """reset is refused while a latched cause is present; afterwards ARMED, and only a new command
    re-enables."""
    s = _sup()
    s.enable(0.0)
    s.step(0.0)
    s.command([2.0] * 3, 0.0)
    s.step(0.25)  # 1 V
    s.latch(Fault.LINK_TIMEOUT, 0.25, 'test')
    ok, msg = s.reset(0.3, causes_present=Fault.LINK_TIMEOUT)
    assert not ok and 'LINK_TIMEOUT' in msg and s.state is BridgeState.FAULT
    ok, msg = s.reset(0.3, causes_present=Fault.HOST_WATCHDOG)  # unrelated cause: fine
    assert ok and s.state is BridgeState.ARMED and s.faults == Fault.NONE
    assert s.step(0.5).tolist() == [0.0] * 3  # continues ramping to safe from 1 V
    assert s.step(0.75).tolist() == [0.0] * 3
    s.command([1.0] * 3, 0.75)
    assert s.state is BridgeState.RUNNING
    assert s.step(1.0).tolist() == [1.0] * 3
    ok, msg = s.reset(1.0)
    assert not ok and 'no fault latched' in msg


def test_disable_ramps_to_safe_and_keeps_fault() -> None:
    """disable ramps to safe; a latched fault survives disable, reset then goes to DISABLED."""
    s = _sup()
    s.enable(0.0)
    s.step(0.0)
    s.command([2.0] * 3, 0.0)
    s.step(0.25)
    s.step(0.5)
    s.disable(0.5)
    assert s.state is BridgeState.DISABLED
    assert [s.step(0.75).tolist(), s.step(1.0).tolist()] == [[1.0] * 3, [0.0] * 3]
    s.enable(1.0)
    s.latch(Fault.ENCODER, 1.0, 'x')
    s.disable(1.0)
    assert s.state is BridgeState.FAULT
    assert s.reset(1.0)[0] and s.state is BridgeState.DISABLED


@pytest.mark.parametrize(
    'kw, match',
    [
        (dict(voltage_min=5.0, voltage_max=4.0), 'voltage_min < voltage_max'),
        (dict(voltage_max=11.0), '<= 10.0'),
        (dict(voltage_min=-0.5), '0.0 <= voltage_min'),
        (dict(voltage_min=1.0, safe_voltage=0.0), 'safe_voltage 0.0 V outside'),
        (dict(slew_rate_v_per_s=float('nan')), 'slew_rate_v_per_s'),
        (dict(slew_rate_v_per_s=0.0), 'slew_rate_v_per_s'),
        (dict(watchdog_s=float('inf')), 'watchdog_s'),
        (dict(voltage_max=(10.0, float('nan'), 10.0)), 'voltage_max must be finite'),
        (dict(safe_voltage=(1.0, 2.0)), 'safe_voltage must be one number or 3'),
    ],
)
def test_limits_validation(kw: dict, match: str) -> None:
    """Bad limits raise InvalidInputError naming the value."""
    with pytest.raises(InvalidInputError, match=match):
        SafetyLimits(**kw)


def test_link_monitor_timeout_stale_and_jump() -> None:
    """LINK_TIMEOUT after reply_timeout_s without a reply; LINK_STALE when the latch time stops;
    COUNT_JUMP."""
    mon = LinkMonitor(
        LinkLimits(reply_timeout_s=0.5, stale_s=0.75, max_scale_speed_m_s=1e-3), resolution_m=1e-9
    )
    mon.start(0.0)
    assert mon.check(0.5)[0] is Fault.NONE
    assert mon.check(0.75)[0] is Fault.LINK_TIMEOUT
    zero = np.zeros(3)
    for k, t in enumerate([1.0, 1.25, 1.5]):
        assert (
            mon.on_reply(t, dev_time_us=1000 * k, dev_dt_s=0.001, positions_m=zero)[0]
            is Fault.NONE
        )
    assert mon.check(1.5)[0] is Fault.NONE
    # replies keep coming but the latch time is stuck at 2000 us since t = 1.5
    for t in (1.75, 2.0, 2.25):
        mon.on_reply(t, dev_time_us=2000, dev_dt_s=0.0, positions_m=zero)
    assert mon.check(2.25)[0] is Fault.NONE
    fault, detail = mon.check(2.5)
    assert fault is Fault.LINK_STALE and '2000 us' in detail
    # 1 mm/s over 1 ms allows 1 um + 2 counts (2 nm)
    assert (
        mon.on_reply(2.6, dev_time_us=3000, dev_dt_s=1e-3, positions_m=np.array([1.0e-6, 0, 0]))[0]
        is Fault.NONE
    )
    fault, detail = mon.on_reply(
        2.7, dev_time_us=4000, dev_dt_s=1e-3, positions_m=np.array([2.1e-6, 0, 0])
    )
    assert fault is Fault.COUNT_JUMP and 'scale_1' in detail


@pytest.mark.parametrize(
    'name, value, match',
    [
        ('sample_rate_hz', float('nan'), 'sample_rate_hz must be finite'),
        ('slew_rate_v_per_s', float('inf'), 'slew_rate_v_per_s must be finite'),
        ('voltage_max', [10.0, 10.0], 'voltage_max must have 3 entries'),
        ('voltage_max', [10.0, 12.0, 10.0], 'channel 2'),
        ('safe_voltage', [5.0, 5.0, float('nan')], 'safe_voltage must be finite'),
        ('scale_sign', [1, 0, 1], 'scale_sign'),
        ('scale_resolution_m', -1e-9, 'resolution'),
        ('dac_range_v', [10.0, 0.0], 'dac_range_v'),
        ('driver', 'ethercat', 'choose one of link, nidaqmx'),
        ('device_address', 'udp://10.0.0.5', 'needs a host and a port'),
        ('watchdog_s', 0.001, 'shorter than two sample periods'),
        ('voltage_max', [10.0, 10.0, 10.0], None),
    ],
)
def test_parameter_validation_names_the_parameter(
    name: str, value: object, match: str | None
) -> None:
    """Every bridge parameter is validated; the message names it."""
    if match is None:
        assert validate_params({name: value}).limits.voltage_max == (10.0, 10.0, 10.0)
        return
    with pytest.raises(InvalidInputError, match=match):
        validate_params({name: value})


def test_defaults_validate() -> None:
    """The defaults form a valid configuration (safe voltage 0 V, 1 kHz)."""
    cfg = validate_params(DEFAULTS)
    assert cfg.limits.safe_voltage == (0.0, 0.0, 0.0) and cfg.sample_rate_hz == 1000.0


def test_dac_readback_check_exact_sequence() -> None:
    """DacReadbackCheck: equal or 1 code off passes; 2 codes off latches; slewing passes until
    longer than a full-range ramp (65535 / 6553 codes/ms = 10.0 ms + 0.1 s margin); a gap between
    replies restarts that clock; enabled although sent disabled latches; non-set-point replies are
    not checked."""
    from micro_platform_hw.safety import DacReadbackCheck

    chk = DacReadbackCheck(safe_codes=(0, 0, 0), slew_codes_per_ms=6553)
    ok = dict(sent_enable=True, enabled=True, slew_limited=False)
    assert chk.check(now_s=0.0, sent_codes=(10, 20, 30), applied=(11, 20, 29), **ok) == (
        Fault.NONE,
        '',
    )
    fault, detail = chk.check(now_s=0.0, sent_codes=(10, 20, 30), applied=(10, 22, 30), **ok)
    assert fault == Fault.DAC_MISMATCH and 'code 22 on channel 2, expected 20' in detail
    off = dict(sent_enable=False, enabled=False, slew_limited=False)
    assert chk.check(now_s=0.0, sent_codes=(10, 20, 30), applied=(0, 0, 1), **off)[0] == Fault.NONE
    assert (
        chk.check(now_s=0.0, sent_codes=(10, 20, 30), applied=(10, 20, 30), **off)[0]
        == Fault.DAC_MISMATCH
    )
    assert (
        chk.check(
            now_s=0.0,
            sent_codes=(10, 20, 30),
            applied=(10, 20, 30),
            sent_enable=False,
            enabled=True,
            slew_limited=False,
        )[0]
        == Fault.DAC_MISMATCH
    )
    assert chk.check(now_s=0.0, sent_codes=None, applied=(9, 9, 9), **ok)[0] == Fault.NONE
    slew = dict(
        sent_codes=(10, 20, 30),
        applied=(0, 0, 0),
        sent_enable=True,
        enabled=True,
        slew_limited=True,
    )
    chk = DacReadbackCheck(safe_codes=(0, 0, 0), slew_codes_per_ms=6553)
    assert chk.max_slewing_s == pytest.approx(65535 / 6553 * 1e-3 + 0.1)
    t = 0.0
    while t <= 0.110:
        assert chk.check(now_s=t, **slew)[0] == Fault.NONE, t
        t += 0.001
    assert chk.check(now_s=0.112, **slew)[0] == Fault.DAC_MISMATCH
    chk = DacReadbackCheck(safe_codes=(0, 0, 0), slew_codes_per_ms=6553)
    assert chk.check(now_s=0.0, **slew)[0] == Fault.NONE
    assert chk.check(now_s=0.5, **slew)[0] == Fault.NONE  # after a 0.5 s gap: a new ramp
    assert chk.check(now_s=0.55, **slew)[0] == Fault.NONE


def test_dac_readback_check_device_following_a_moving_set_point_is_not_stuck() -> None:
    """A device that applies each frame's codes before the next frame but answers before they act
    reports SLEW_LIMITED on every reply while the set-point moves; its applied codes equal the
    previous frame's, so the slewing clock restarts: no fault over 1 s of a ramp (seen through the
    emulator during a law's transient). The same SLEW_LIMITED replies with the applied codes stuck
    latch DAC_MISMATCH after a full-range ramp."""
    from micro_platform_hw.safety import DacReadbackCheck

    chk = DacReadbackCheck(safe_codes=(0, 0, 0), slew_codes_per_ms=6553)
    flags = dict(sent_enable=True, enabled=True, slew_limited=True)
    for k in range(1, 1001):
        assert (
            chk.check(
                now_s=k * 1e-3,
                sent_codes=(k, 2 * k, 3 * k),
                applied=(k - 1, 2 * k - 2, 3 * k - 3),
                **flags,
            )[0]
            == Fault.NONE
        ), k
    stuck = DacReadbackCheck(safe_codes=(0, 0, 0), slew_codes_per_ms=6553)
    faults = [
        stuck.check(now_s=k * 1e-3, sent_codes=(k, 2 * k, 3 * k), applied=(5, 5, 5), **flags)[0]
        for k in range(1, 201)
    ]
    assert (
        faults.index(Fault.DAC_MISMATCH) == 111
    )  # first reply after 0.1100 s of slewing (from k = 1)
