"""Attacks on the bridge <-> device link, each against the emulator as a real process (UDP
loopback), with a second socket as the attacker, as the attacks were first tried; plus the
device-side checks in process.

Every test ends in the safe state: the bridge ramps to its safe voltage and the emulator's DAC is
there.
"""

from __future__ import annotations

import socket
import struct
import time
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from micro_platform_hw import protocol as P
from micro_platform_hw.core import BridgeCore, ScaleConversion
from micro_platform_hw.drivers.link import LinkDriver
from micro_platform_hw.emulator import DeviceEmulator, EmulatorConfig, LoopbackTransport
from micro_platform_hw.emulator_process import EmulatorProcess, start_emulator
from micro_platform_hw.link_crypto import TAG_SIZE, load_key_file, write_new_key
from micro_platform_hw.link_session import HandshakeError
from micro_platform_hw.safety import BridgeState, Fault, LinkLimits, SafetyLimits

from hw_session_helpers import TEST_KEY, Host

VOLTS = [2.0, 2.0, 2.0]  # what the legitimate controller commands
DEVICE_WATCHDOG_MS = 1000
CODES = [int(c) for c in P.volts_to_codes(VOLTS)]


class Recorder:
    """Wraps a transport and keeps every frame the host sent (what an on-path observer sees)."""

    def __init__(self, inner: object) -> None:
        self.inner = inner
        self.sent: list[bytes] = []

    def __getattr__(self, name: str) -> object:
        return getattr(self.inner, name)

    def send(self, frame: bytes) -> None:
        self.sent.append(frame)
        self.inner.send(frame)  # type: ignore[attr-defined]


def _core(emu: EmulatorProcess) -> BridgeCore:
    driver = LinkDriver(emu.address, key=load_key_file(emu.key_file), reply_wait_s=0.0005)
    driver.transport = Recorder(driver.transport)  # type: ignore[assignment]
    # wall-time thresholds sized for a loaded shared 2-core VM (stalls of several 100 ms seen)
    return BridgeCore(
        driver,
        limits=SafetyLimits(slew_rate_v_per_s=1000.0, watchdog_s=1.0),
        link=LinkLimits(reply_timeout_s=1.0, stale_s=1.0),
        scale=ScaleConversion(),
        device_watchdog_ms=DEVICE_WATCHDOG_MS,
    )


def _run(core: BridgeCore, seconds: float, *, attack=None) -> None:  # noqa: ANN001
    """~1 kHz cycles commanding VOLTS; ``attack()`` runs between cycles."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        core.command(VOLTS)
        core.cycle()
        if attack is not None:
            attack()
        time.sleep(0.001)


def _attacker(emu: EmulatorProcess) -> tuple[socket.socket, tuple[str, int]]:
    host, port = emu.address[len('udp://') :].rsplit(':', 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(('127.0.0.1', 0))
    return sock, (host, int(port))


def _v1_frame(msg_type: int, seq: int, payload: bytes) -> bytes:
    """A protocol v1 frame (header, payload, CRC-32), as the earlier attacks sent them."""
    body = struct.pack('<HBBII', 0xA55A, 1, msg_type, seq, 0) + payload
    return body + struct.pack('<I', zlib.crc32(body))


def _v2_forged(msg_type: int, session_id: int, seq: int, payload: bytes) -> bytes:
    """A well-formed v2 frame with the right session id and a tag made without the key."""
    return (
        struct.pack('<HBBIII', 0xA55A, 2, msg_type, session_id, seq, 0) + payload + bytes(TAG_SIZE)
    )


def _end_safe(core: BridgeCore, emu: EmulatorProcess) -> dict:
    """Ramp to safe, close, stop the emulator; the DAC must be at the safe code (0)."""
    assert core.ramp_to_safe(period_s=0.001)
    end = time.monotonic() + 2.0  # await the device's own (slew-limited) ramp reaching safe
    while time.monotonic() < end and (
        core.last_reading is None or core.last_reading.dac_applied != (0, 0, 0)
    ):
        core.cycle()
        time.sleep(0.001)
    core.close()
    stats = emu.stop()
    assert stats['applied_code'] == [0, 0, 0] and stats['last_code'] == [0, 0, 0], stats
    return stats


def _running_core(emu: EmulatorProcess) -> BridgeCore:
    core = _core(emu)
    core.open(timeout_s=5.0)
    core.enable()
    _run(core, 0.2)
    assert core.supervisor.state is BridgeState.RUNNING, core.supervisor.fault_detail
    return core


def test_spoofed_set_from_a_second_socket_is_rejected() -> None:
    """The earlier attack (one CMD_SET at 10 V, seq far ahead) and its v2 forms from another
    socket: nothing moves the DAC, the host's frames keep being accepted, the bridge never
    faults."""
    emu = start_emulator(max_run_s=60)
    core = _running_core(emu)
    sock, dest = _attacker(emu)
    sid = core.driver.session.session_id  # even an observer that knows the session id
    full = struct.pack('<3HH', 65535, 65535, 65535, 3)
    sock.sendto(_v1_frame(0x01, 0x7FFFFFF0, full), dest)
    sock.sendto(_v2_forged(0x01, sid, 0x7FFFFFF0, full), dest)
    sock.sendto(_v2_forged(0x01, 0x12345678, 5, full), dest)
    replies_before = core.driver.n_replies
    _run(core, 0.3)
    assert core.supervisor.state is BridgeState.RUNNING and core.supervisor.faults == Fault.NONE, (
        core.supervisor.fault_detail
    )
    assert (
        core.driver.n_replies - replies_before > 50
    )  # the host's frames were not dropped as stale
    sock.close()
    stats = _end_safe(core, emu)
    assert stats['max_code'] == CODES, stats  # never above what the controller sent
    assert stats['bad_frames'] >= 1 and stats['wrong_peer'] >= 1 and stats['no_session'] >= 1, (
        stats
    )


def test_replayed_frame_is_rejected() -> None:
    """A recorded CMD_SET sent again, from the host's own address (a spoofed source) and from
    another socket: dropped (replay / wrong peer) and never answered; the DAC stays at the
    controller's codes."""
    emu = start_emulator(max_run_s=60)
    core = _running_core(emu)
    recorded = list(core.driver.transport.sent[-20:])  # type: ignore[attr-defined]
    sock, dest = _attacker(emu)
    replies = core.driver.n_replies
    for frame in recorded:
        core.driver.transport.inner.send(frame)  # type: ignore[attr-defined]
        sock.sendto(frame, dest)
    core.driver._collect(0.05)  # anything answered would arrive now
    assert core.driver.n_replies == replies  # no reply to any replay
    sock.close()
    stats = _end_safe(core, emu)
    assert stats['replayed_frames'] == len(recorded) and stats['wrong_peer'] == len(recorded), (
        stats
    )


def test_forged_config_and_clear_fault_are_rejected() -> None:
    """The earlier takeover: CMD_CONFIG (watchdog 0, slew 0, safe code full scale) then CLEAR_FAULT
    with the v1 token, as v1 frames and as forged v2 frames; and the host's own authentic
    CMD_CONFIG after the configuring state. The configuration never changes, the device watchdog
    still trips when the host stops."""
    emu = start_emulator(max_run_s=60)
    core = _running_core(emu)
    sock, dest = _attacker(emu)
    sid = core.driver.session.session_id
    evil_cfg = struct.pack('<HH3H', 0, 0, 65535, 65535, 65535)
    sock.sendto(_v1_frame(0x03, 0x7FFFFFF0, evil_cfg), dest)
    sock.sendto(_v1_frame(0x02, 0x7FFFFFF1, struct.pack('<II', 0xFFFFFFFF, 0xC1EA12F0)), dest)
    sock.sendto(_v2_forged(0x03, sid, 0x7FFFFFF0, evil_cfg), dest)
    sock.sendto(_v2_forged(0x02, sid, 0x7FFFFFF1, struct.pack('<I', 0xFFFFFFFF)), dest)
    core.driver.transport.inner.send(_v2_forged(0x03, sid, 0x7FFFFFF2, evil_cfg))  # type: ignore[attr-defined]
    # authentic, but outside the configuring state: refused, and said so
    seq = core.driver._send(P.CmdConfig(1, 1, (65535, 65535, 65535)), time.monotonic())
    reading = core.driver._await_answer(seq, 1.0)
    assert reading is not None and reading.status & P.Status.CONFIG_REFUSED
    _run(core, 0.1)
    assert core.supervisor.state is BridgeState.RUNNING, core.supervisor.fault_detail
    sock.close()
    # the host goes silent: the device watchdog (as configured by the host) must still trip
    time.sleep(DEVICE_WATCHDOG_MS * 1e-3 + 0.5)
    # the answer may come after exchange's short in-cycle wait (the emulator's round trip is ~0.7
    # ms): a later exchange collects it, so exchange until an answer arrives (bounded); a latched
    # watchdog stays latched
    reading = None
    deadline = time.monotonic() + 1.0
    while reading is None and time.monotonic() < deadline:
        reading = core.driver.exchange(tuple(CODES), enable=True, now_s=time.monotonic())  # type: ignore[arg-type]
    assert reading is not None and reading.fault_latched & P.DeviceFault.WATCHDOG
    core.supervisor.latch(Fault.DEVICE_FAULT, time.monotonic(), 'test: device watchdog')
    stats = _end_safe(core, emu)
    assert stats['config'] == {
        'watchdog_ms': DEVICE_WATCHDOG_MS,
        'slew_codes_per_ms': 13107,  # 2 x 1000 V/s (core.DEVICE_SLEW_MARGIN)
        'safe_code': [0, 0, 0],
    }, stats
    assert stats['config_refused'] == 1 and stats['watchdog_trips'] == 1, stats
    assert stats['bad_frames'] >= 2 and stats['wrong_peer'] >= 2 and stats['auth_failures'] >= 1, (
        stats
    )


def test_wrong_key_fails_the_handshake_with_a_clear_message(tmp_path) -> None:  # noqa: ANN001
    """A bridge holding another key cannot open a session: HandshakeError names the key file, and
    the device never configures nor moves."""
    other = tmp_path / 'other.key'
    write_new_key(other)
    with start_emulator(max_run_s=60) as emu:
        driver = LinkDriver(emu.address, key=load_key_file(other), reply_wait_s=0.0005)
        core = BridgeCore(
            driver, limits=SafetyLimits(), link=LinkLimits(), scale=ScaleConversion()
        )
        with pytest.raises(
            HandshakeError, match=f'does not verify with the link key {other}'
        ) as info:
            core.open(timeout_s=2.0)
        assert 'install the same key file on both ends' in str(info.value)
        assert not core.is_open
        stats = emu.stop()
    assert (
        stats['sessions'] == 0
        and stats['accepted_set'] == 0
        and stats['applied_code'] == [0, 0, 0]
    )


def test_device_restart_detected_and_reconfigured_on_reset() -> None:
    """The device power-cycles: the host's frames belong to a session the device no longer knows,
    the link faults and the outputs go safe; reset_fault opens a new session, sees the new boot id,
    re-configures."""
    emu = start_emulator('--restart-at-s', '0.3', max_run_s=60)
    core = _running_core(emu)
    boot = core.driver.boot_id
    end = time.monotonic() + 6.0
    while time.monotonic() < end and core.supervisor.state is not BridgeState.FAULT:
        _run(core, 0.01)
    assert core.supervisor.faults & Fault.LINK_TIMEOUT, core.supervisor.faults
    ok, msg = core.reset_fault(timeout_s=1.0)
    assert ok and 'the device restarted' in msg, msg
    assert core.driver.boot_id != boot and core.last_reading is not None
    assert core.last_reading.status & P.Status.CONFIGURED
    _run(core, 0.2)
    assert core.supervisor.state is BridgeState.RUNNING, core.supervisor.fault_detail
    stats = _end_safe(core, emu)
    assert stats['restarts'] == 1 and stats['sessions'] == 2 and stats['no_session'] >= 1, stats


# ------------------------------------------------------------------------------------- in process
class _Clock:
    def __init__(self) -> None:
        self.t = 10.0

    def __call__(self) -> float:
        return self.t


class StuckDac(DeviceEmulator):
    """A device whose channel 2 DAC is stuck at ``stuck`` codes; ``claims_done``: its firmware
    believes it reached the goal (no SLEW_LIMITED), else it reports slewing forever."""

    stuck: float | None = None
    claims_done = True

    def _slew_by(self, dt_ms: float) -> None:
        super()._slew_by(dt_ms)
        if self.stuck is not None:
            self.applied[1] = self.stuck
            if self.claims_done:
                self.goal[1] = self.stuck


def _inproc() -> tuple[BridgeCore, StuckDac, _Clock]:
    clock = _Clock()
    emu = StuckDac(EmulatorConfig(settle_steps=0), key=TEST_KEY, now_s=clock.t)
    driver = LinkDriver(
        'loopback://',
        key=TEST_KEY,
        transport=LoopbackTransport(emu, clock),
        reply_wait_s=0.0,
        clock=clock,
    )
    core = BridgeCore(
        driver,
        limits=SafetyLimits(slew_rate_v_per_s=1000.0, watchdog_s=0.05),
        link=LinkLimits(),
        scale=ScaleConversion(),
        device_watchdog_ms=50,
        clock=clock,
    )
    core.open(timeout_s=0.5)
    core.enable()
    for _ in range(20):
        core.command(VOLTS)
        core.cycle()
        clock.t += 0.001
    assert core.supervisor.state is BridgeState.RUNNING and list(np.rint(emu.applied)) == CODES
    return core, emu, clock


def test_dac_readback_mismatch_latches_and_goes_safe() -> None:
    """The device applies other codes than sent (a stuck DAC its firmware does not notice):
    DAC_MISMATCH latches at once, naming the channel and both codes, and the host ramps to safe."""
    core, emu, clock = _inproc()
    emu.stuck = CODES[1] + 5.0
    core.command(VOLTS)
    core.cycle()
    assert core.supervisor.faults & Fault.DAC_MISMATCH
    assert f'code {CODES[1] + 5} on channel 2, expected {CODES[1]}' in core.supervisor.fault_detail
    for _ in range(100):
        core.cycle()
        clock.t += 0.001
    assert core.supervisor.at_safe()


def test_dac_that_never_reaches_its_goal_latches() -> None:
    """A device that reports slew limiting for longer than a full-range ramp (65535 / 6553 codes
    per ms = 10 ms, + 0.1 s margin) latches DAC_MISMATCH; within that time it is no fault."""
    core, emu, clock = _inproc()
    emu.stuck, emu.claims_done = 0.0, False
    for k in range(200):
        core.command(VOLTS)
        core.cycle()
        if core.supervisor.faults:
            break
        clock.t += 0.001
    assert (
        core.supervisor.faults == Fault.DAC_MISMATCH
        and 'slew limiting for' in core.supervisor.fault_detail
    )
    assert 105 <= k <= 115, k


def test_dac_readback_within_one_code_is_accepted() -> None:
    """One code of difference (the DAC's own rounding) is no fault."""
    core, emu, clock = _inproc()
    emu.stuck = CODES[1] + 1.0
    for _ in range(10):
        core.command(VOLTS)
        core.cycle()
        clock.t += 0.001
    assert core.supervisor.faults == Fault.NONE


def test_unconfigured_device_latches() -> None:
    """A reply without CONFIGURED (a device that lost its configuration) latches
    DEVICE_UNCONFIGURED; a reset re-configures it in a new session and the bridge re-arms."""
    core, emu, clock = _inproc()
    emu.configured = False
    core.command(VOLTS)
    core.cycle()
    assert core.supervisor.faults & Fault.DEVICE_UNCONFIGURED
    ok, msg = core.reset_fault()
    assert ok, msg
    assert (
        emu.configured and core.supervisor.state is BridgeState.ARMED and emu.stats.sessions == 2
    )


def test_zero_watchdog_refused_even_in_the_configuring_state() -> None:
    """An authentic CMD_CONFIG with watchdog_ms 0 or slew 0 is refused and changes nothing."""
    emu = DeviceEmulator(key=TEST_KEY)
    host = Host(emu, configure=False)
    for bad in (P.CmdConfig(0, 100, (1, 1, 1)), P.CmdConfig(100, 0, (1, 1, 1))):
        (m,) = host.send(bad, 0.0)
        assert (
            m.payload.status & P.Status.CONFIG_REFUSED
            and not m.payload.status & P.Status.CONFIGURED
        )
    assert emu.watchdog_ms == emu.cfg.watchdog_ms and emu.safe_code.tolist() == [0.0, 0.0, 0.0]
    (m,) = host.send(P.CmdConfig(20, 100, (1, 1, 1)), 0.0)
    assert (
        m.payload.status & P.Status.CONFIGURED and not m.payload.status & P.Status.CONFIG_REFUSED
    )


def test_rogue_hello_does_not_disturb_the_established_session() -> None:
    """Anyone may send HELLO (it opens a pending session for that peer only): the host's session
    goes on."""
    emu = DeviceEmulator(key=TEST_KEY)
    host = Host(emu)
    host.set(VOLTS, 0.001)
    assert emu.handle_frame(
        P.encode(P.Hello(bytes(16)), seq=0, host_time_us=0, key=None), 0.002, 'rogue'
    )
    rsp = host.set(VOLTS, 0.003)
    assert rsp.status & P.Status.ENABLED and emu.stats.sessions == 1


def _genuine_frames(host: Host) -> list[bytes]:
    return [
        host.frame(p, 0.0)
        for p in (P.CmdSet((65535,) * 3), P.CmdConfig(0, 0, (65535,) * 3), P.CmdClearFault())
    ]


_HEADER_V2 = st.builds(
    lambda t, sid, seq, body, tag: struct.pack('<HBBIII', 0xA55A, 2, t, sid, seq, 0) + body + tag,
    st.sampled_from([0x01, 0x02, 0x03, 0x04, 0x10, 0x81, 0x90]),
    st.integers(0, 2**32 - 1),
    st.integers(0, 2**32 - 1),
    st.binary(max_size=40),
    st.binary(min_size=16, max_size=16),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_bytes_never_move_the_dac_or_change_the_configuration(data: st.DataObject) -> None:
    """Random byte strings, well-formed v2 headers with random bodies and tags, and bit-flipped
    copies of genuine (unsent) frames, from the host's own address and from others: the DAC never
    leaves the codes the host set, the configuration never changes, no set-point is accepted."""
    emu = DeviceEmulator(EmulatorConfig(stepping='lockstep', settle_steps=0), key=TEST_KEY)
    host = Host(emu)
    host.set(VOLTS, 0.0)
    before = (
        emu.watchdog_ms,
        emu.slew_codes_per_ms,
        emu.safe_code.tolist(),
        emu.stats.accepted_set,
    )
    unsent = _genuine_frames(host)
    frames = data.draw(
        st.lists(
            st.one_of(
                st.binary(max_size=120),
                _HEADER_V2,
                st.builds(
                    lambda f, i, b: (
                        f[: i % len(f)] + bytes([f[i % len(f)] ^ (1 << b)]) + f[i % len(f) + 1 :]
                    ),
                    st.sampled_from(unsent + [host.sent[-1]]),
                    st.integers(0, 200),
                    st.integers(0, 7),
                ),
            ),
            min_size=1,
            max_size=30,
        )
    )
    for k, frame in enumerate(frames):
        replies = emu.handle_frame(
            frame, 0.0001 * k, data.draw(st.sampled_from(['local', 'rogue']))
        )
        for _, r in replies:  # only HELLOs are answered (with a challenge)
            assert P.peek(r).msg_type is P.MsgType.CHALLENGE
    after = (
        emu.watchdog_ms,
        emu.slew_codes_per_ms,
        emu.safe_code.tolist(),
        emu.stats.accepted_set,
    )
    assert after == before
    assert (
        list(np.rint(emu.applied)) == CODES
        and emu.stats.max_code == CODES
        and emu.stats.min_code == CODES
    )
    assert emu.stats.sessions == 1
