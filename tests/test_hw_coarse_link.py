"""Coarse axes over the device link: frames, the emulator's coarse drives, the bridge's coarse
channel (no ROS).

The emulator runs in-process behind :class:`LoopbackTransport` (same bytes, same sessions) with a
test-driven clock; the references are independent of the link: a :class:`CoarseStage` stepped
directly with the same set-points, and the closed-form forward kinematics.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from micro_platform_control.coarse import CoarseStage, load_coarse_parameters
from micro_platform_control.kinematics import Geometry, forward_closed_form, scales_from_pose
from micro_platform_hw import protocol as P
from micro_platform_hw.coarse_link import CoarseChannel, CoarseDeviceConfig, to_wire
from micro_platform_hw.core import BridgeCore, ScaleConversion
from micro_platform_hw.drivers.link import LinkDriver
from micro_platform_hw.emulator import DeviceEmulator, EmulatorConfig, LoopbackTransport
from micro_platform_hw.safety import BridgeState, LinkLimits, SafetyLimits

from hw_session_helpers import TEST_KEY

KEY = b'\x42' * 32
DT = 0.001


class Clock:
    """Test-driven monotonic clock."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _rig(*, coarse: CoarseDeviceConfig | None = CoarseDeviceConfig(), stale_s: float = 0.05):  # noqa: ANN202
    clock = Clock()
    emu = DeviceEmulator(
        EmulatorConfig(stepping='lockstep', settle_steps=0, safe_code=(32768,) * 3, coarse=coarse),
        key=TEST_KEY,
        now_s=clock.t,
    )
    driver = LinkDriver(
        'loopback://',
        key=TEST_KEY,
        transport=LoopbackTransport(emu, clock),
        reply_wait_s=0.0,
        clock=clock,
    )
    lim = SafetyLimits(safe_voltage=(5.0, 5.0, 5.0), watchdog_s=1.0)
    core = BridgeCore(
        driver,
        limits=lim,
        link=LinkLimits(reply_timeout_s=1.0, stale_s=1.0),
        scale=ScaleConversion(),
        clock=clock,
        device_watchdog_ms=1000,
    )
    core.open(timeout_s=0.1)
    core.enable()
    axis, _ = load_coarse_parameters()
    return clock, emu, core, CoarseChannel(axis, stale_s=stale_s)


# ------------------------------------------------------------------------------------------------
def test_coarse_frames_round_trip_with_the_layout_of_the_docs() -> None:
    """CMD_COARSE_SET: 16 B header + 3 i32 nm + 3 i32 nm/s + u16 flags + u16 pad + 16 B tag = 60 B;
    RSP_COARSE_STATE: 16 + 48 + 16 = 80 B. Fields decode to what was encoded, negative values
    included."""
    cmd = P.CmdCoarseSet(
        (19_000_000, -900_000, 51_500_000), (25_000_000, -1, 0), P.CoarseFlags.ENABLE
    )
    frame = P.encode(cmd, seq=7, host_time_us=123, session_id=9, key=KEY)
    assert len(frame) == 60
    assert frame[3] == 0x04
    assert struct.unpack_from('<3i3iHH', frame, 16) == (
        19_000_000,
        -900_000,
        51_500_000,
        25_000_000,
        -1,
        0,
        1,
        0,
    )
    assert P.decode(frame, key=KEY).payload == cmd
    rsp = P.RspCoarseState(
        7,
        5000,
        (1, -2, 3),
        (4, -5, 6),
        (-7, 8, -9),
        P.CoarseStatus.ENABLED | P.CoarseStatus.LIMIT_3,
    )
    frame = P.encode(rsp, seq=8, host_time_us=123, session_id=9, key=KEY)
    assert len(frame) == 80 and frame[3] == 0x82
    assert P.decode(frame, key=KEY).payload == rsp


def test_coarse_frames_are_authenticated_and_range_checked() -> None:
    """A flipped bit fails the tag; a wrong length is 'length'; a value beyond i32 cannot be
    encoded."""
    frame = bytearray(
        P.encode(P.CmdCoarseSet((1, 2, 3), (0, 0, 0)), seq=1, host_time_us=0, key=KEY)
    )
    frame[20] ^= 0x01
    with pytest.raises(P.ProtocolError) as info:
        P.decode(bytes(frame), key=KEY)
    assert info.value.reason == 'tag'
    with pytest.raises(P.ProtocolError) as info:
        P.decode(bytes(frame[:-17]) + bytes(frame[-16:]), key=KEY)
    assert info.value.reason == 'length'
    with pytest.raises(P.ProtocolError) as info:
        P.encode(P.CmdCoarseSet((2**31, 0, 0), (0, 0, 0)), seq=1, host_time_us=0, key=KEY)
    assert info.value.reason == 'range'


def test_wire_conversion_names_the_bad_value() -> None:
    """SI -> nm: round(value / 1e-9); NaN and out-of-i32 values are rejected with field[index] in
    the message."""
    assert to_wire([0.0190004, -1e-9, 0.0515], 1e-9, 'position') == (19_000_400, -1, 51_500_000)
    with pytest.raises(Exception, match=r'position\[1\] = nan'):
        to_wire([0.0, math.nan, 0.0], 1e-9, 'position')
    with pytest.raises(Exception, match=r'velocity\[2\]'):
        to_wire([0.0, 0.0, 3.0], 1e-9, 'velocity')


# ------------------------------------------------------------------------------------------------
def test_emulated_coarse_axes_follow_the_core_model_sample_by_sample() -> None:
    """A 2 mm ramp on axis 3 and a 0.5 mm step on axis 1 through the link: every coarse reading
    equals a CoarseStage stepped directly with the same set-points (to the 1 nm wire LSB), stamped
    with the sample's device time, and the scale counts equal the closed-form FK(M X_f, Y_c) of the
    legs at 5 nm per count."""
    clock, emu, core, chan = _rig(stale_s=10.0)
    geo = Geometry()
    nominal = geo.nominal_coarse()
    axis, _ = load_coarse_parameters()
    ref = CoarseStage(DT, axis, initial_m=nominal)
    for k in range(400):
        clock.t += DT
        v3 = 0.01 if k < 200 else 0.0
        pos = nominal + np.array([5e-4, 0.0, 0.01 * min(k, 200) * DT])
        vel = np.array([0.0, 0.0, v3])
        core.command([5.0, 5.0, 5.0])
        assert chan.command(pos, vel, clock.t).accepted
        sample, reading = chan.cycle(core)
        assert reading is not None and sample.reading is not None
        assert reading.dev_time_us == sample.reading.dev_time_us
        ref.advance(
            np.rint(pos / 1e-9) * 1e-9, np.rint(vel / 1e-9) * 1e-9
        )  # what the wire carries
        # the readings are rounded to the wire's 1 nm / 1 nm/s: half an LSB of difference at most
        assert np.max(np.abs(reading.position_m - ref.encoder_m())) <= 0.5e-9 + 1e-15
        assert np.max(np.abs(reading.velocity_m_s - ref.velocity_m_s())) <= 0.5e-9 + 1e-15
    assert reading.position_m[2] - nominal[2] > 1.5e-3  # the ramp moved it
    pose = forward_closed_form(emu.coarse.mixing @ emu.plant.state[0::2], ref.leg_m(), geo)
    expected = np.rint(scales_from_pose(pose) / 5e-9)
    assert np.array_equal(np.asarray(sample.reading.counts), expected)
    assert chan.readback_mismatches == 0 and core.supervisor.state is BridgeState.RUNNING


def test_out_of_travel_set_points_are_clamped_on_both_sides_and_reported() -> None:
    """Host: nominal + 60 mm is clamped to the 56 mm travel (counted, feedforward zeroed, reason
    names the axis); device: a forged-free but out-of-travel frame is clamped too and reports
    LIMIT_2."""
    clock, emu, core, chan = _rig()
    nominal = Geometry().nominal_coarse()
    verdict = chan.command(nominal + [0.0, 0.0, 0.06], [0.0, 0.0, 0.02], clock.t)
    assert (
        verdict.accepted
        and verdict.clamped
        and 'position[2] = 80.098 mm outside the travel [-5, 56] mm' in verdict.reason
    )
    assert (
        chan._cmd is not None
        and chan._cmd[0][2] == pytest.approx(0.056)
        and chan._cmd[1][2] == 0.0
    )
    emu.coarse.command(
        P.CmdCoarseSet(to_wire(nominal + [0.0, 0.07, 0.0], 1e-9, 'p'), (0, 0, 0)), allowed=True
    )
    state = emu.coarse.state(1, 0)
    assert state.status & P.CoarseStatus.LIMIT_2 and state.setpoint_nm[1] == 56_000_000


def test_non_finite_coarse_commands_are_rejected_naming_the_field() -> None:
    """NaN position / Inf velocity: rejected, the message names field and index, the last good
    command stays."""
    clock, _, _, chan = _rig()
    nominal = Geometry().nominal_coarse()
    assert chan.command(nominal, np.zeros(3), clock.t).accepted
    v = chan.command([nominal[0], math.nan, nominal[2]], np.zeros(3), clock.t)
    assert not v.accepted and 'position[1] = nan' in v.reason
    v = chan.command(nominal, [0.0, 0.0, math.inf], clock.t)
    assert not v.accepted and 'velocity[2] = inf' in v.reason
    assert chan.rejected == 2 and np.array_equal(chan._cmd[0], nominal)


def test_a_stale_coarse_command_holds_the_axes_at_the_encoders() -> None:
    """A moving axis whose commands stop: after stale_s (50 ms) the set-point is the last encoder
    position with velocity 0 (counted once), and the axis comes to rest there within its
    deceleration distance."""
    clock, emu, core, chan = _rig(stale_s=0.05)
    nominal = Geometry().nominal_coarse()
    for k in range(300):
        clock.t += DT
        core.command([5.0, 5.0, 5.0])
        if k < 200:
            chan.command(nominal + [0.0, 0.0, 0.02 * k * DT], [0.0, 0.0, 0.02], clock.t)
        _, reading = chan.cycle(core)
    assert chan.stale_holds == 1
    held = reading.setpoint_m[2]
    for _ in range(500):
        clock.t += DT
        core.command([5.0, 5.0, 5.0])
        _, reading = chan.cycle(core)
    assert reading.setpoint_m[2] == held
    assert abs(reading.velocity_m_s[2]) < 1e-9 and abs(reading.position_m[2] - held) <= 2e-6


def test_injected_stall_stops_one_axis_only() -> None:
    """stall_leg 3 at 0.1 s device time: axis 3 stops moving, axes 1 and 2 still follow."""
    clock, emu, core, chan = _rig(
        coarse=CoarseDeviceConfig(stall_leg=3, stall_after_s=0.1), stale_s=10.0
    )
    nominal = Geometry().nominal_coarse()
    positions = []
    for k in range(300):
        clock.t += DT
        core.command([5.0, 5.0, 5.0])
        chan.command(nominal + 0.01 * k * DT, np.full(3, 0.01), clock.t)
        _, reading = chan.cycle(core)
        positions.append(reading.position_m.copy())
    p = np.array(positions)
    assert abs(p[-1, 2] - p[100, 2]) <= 1e-6  # stalled from sample 100 on (one encoder count)
    assert p[-1, 0] - p[100, 0] > 1.5e-3 and p[-1, 1] - p[100, 1] > 1.5e-3


def test_replayed_coarse_frame_is_dropped_by_the_replay_window() -> None:
    """A recorded CMD_COARSE_SET sent again is dropped (counted as a replay); the set-point
    stays."""
    clock, emu, core, chan = _rig()
    nominal = Geometry().nominal_coarse()
    sent: list[bytes] = []
    transport = core.driver.transport
    original = transport.send

    def tap(frame: bytes) -> None:
        sent.append(frame)
        original(frame)

    transport.send = tap  # type: ignore[method-assign]
    clock.t += DT
    chan.command(nominal + [0.0, 0.0, 1e-3], np.zeros(3), clock.t)
    chan.cycle(core)
    coarse_frame = next(f for f in sent if f[3] == 0x04)
    clock.t += DT
    chan.command(nominal, np.zeros(3), clock.t)
    chan.cycle(core)
    before = emu.stats.replayed_frames
    assert emu.handle_frame(coarse_frame, clock.t) == []
    assert emu.stats.replayed_frames == before + 1
    assert emu.coarse.position_m[2] == pytest.approx(nominal[2], abs=1e-9)


def test_a_board_without_coarse_drives_drops_coarse_frames() -> None:
    """EmulatorConfig(coarse=None): CMD_COARSE_SET is a bad frame (no reply), no RSP_COARSE_STATE
    appears, the fine samples go on."""
    clock, emu, core, chan = _rig(coarse=None)
    clock.t += DT
    core.command([5.0, 5.0, 5.0])
    sample, reading = chan.cycle(core)
    assert reading is None and sample.reading is not None and emu.stats.bad_frames == 1


def test_a_fine_fault_holds_the_coarse_axes() -> None:
    """The device watchdog trips (no frame for 1.2 s > 1000 ms): the coarse axes hold at their
    encoders, and set-points that arrive while the fault is latched are not followed."""
    clock, emu, core, chan = _rig(stale_s=10.0)
    nominal = Geometry().nominal_coarse()
    for k in range(100):
        clock.t += DT
        core.command([5.0, 5.0, 5.0])
        chan.command(nominal + [0.0, 0.0, 0.01 * k * DT], [0.0, 0.0, 0.01], clock.t)
        chan.cycle(core)
    clock.t += 1.2
    emu.tick(clock.t)
    assert emu.fault_latched & P.DeviceFault.WATCHDOG
    assert not emu.coarse.enabled and np.all(emu.coarse.velocity_m_s == 0.0)
    emu.coarse.command(
        P.CmdCoarseSet(to_wire(nominal + 0.01, 1e-9, 'p'), (0, 0, 0)),
        allowed=not emu.fault_latched,
    )
    assert not emu.coarse.enabled


@pytest.mark.parametrize(
    'argv, message',
    [
        (['--coarse-stall', '3'], '--coarse-stall needs --coarse'),
        (['--coarse', '--coarse-stall', '4'], '--coarse-stall must be 1..3 (0 = none), got 4'),
        (
            ['--coarse', '--coarse-stall', '1', '--coarse-stall-after-s', 'nan'],
            '--coarse-stall-after-s must be finite',
        ),
        (['--settle-volts', '11'], '--settle-volts must be in [0, 10] V, got 11.0'),
    ],
)
def test_emulator_coarse_options_are_checked(argv: list[str], message: str, tmp_path) -> None:  # noqa: ANN001
    """Bad coarse options: exit 2 with one line naming the option, before anything is opened."""
    import subprocess
    import sys

    res = subprocess.run(
        [
            sys.executable,
            '-m',
            'micro_platform_hw.device_emulator',
            '--key-file',
            str(tmp_path / 'none.key'),
            *argv,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and message in res.stderr and res.stderr.count('\n') == 1, (
        res.stderr
    )


def test_a_coarse_read_back_mismatch_latches_a_fault_and_holds() -> None:
    """The drives report a set-point in force 10 um off the one sent: DAC_MISMATCH latches with the
    values in mm, and the next set-point frame is a hold (velocity 0) at the encoders."""
    clock, emu, core, chan = _rig(stale_s=10.0)
    nominal = Geometry().nominal_coarse()
    honest = emu.coarse.state

    def lying(echo_seq: int, dev_time_us: int) -> P.RspCoarseState:
        st = honest(echo_seq, dev_time_us)
        return P.RspCoarseState(
            st.echo_seq,
            st.dev_time_us,
            st.position_nm,
            st.velocity_nm_s,
            (st.setpoint_nm[0] + 10_000, st.setpoint_nm[1], st.setpoint_nm[2]),
            st.status,
        )

    for _ in range(3):
        clock.t += DT
        core.command([5.0, 5.0, 5.0])
        chan.command(nominal, np.zeros(3), clock.t)
        chan.cycle(core)
    assert core.supervisor.state is BridgeState.RUNNING
    emu.coarse.state = lying  # type: ignore[method-assign]
    clock.t += DT
    chan.command(nominal + [1e-3, 0.0, 0.0], np.zeros(3), clock.t)
    chan.cycle(core)
    assert (
        core.supervisor.state is BridgeState.FAULT
        and 'coarse set-point read-back' in core.supervisor.fault_detail
    )
    hold = chan.set_point(
        clock.t, running=core.supervisor.state in (BridgeState.ARMED, BridgeState.RUNNING)
    )
    assert hold.velocity_nm_s == (0, 0, 0) and hold.flags & P.CoarseFlags.ENABLE
    assert np.allclose(np.asarray(hold.position_nm) * 1e-9, chan.last.position_m, atol=1e-9)
