"""Device emulator state machine, in process (time passed in), against closed-form references."""

from __future__ import annotations

import numpy as np
import pytest

from micro_platform_control.kinematics import ScaleGeometry
from micro_platform_control.plant import identified_dc_gain
from micro_platform_hw import protocol as P
from micro_platform_hw.emulator import DeviceEmulator, EmulatorConfig, FaultPlan

from hw_session_helpers import TEST_KEY, Host


def test_lockstep_steady_state_counts_match_dc_gain() -> None:
    """Holding V = (5.08, 5.00, 5.20) V: counts -> G(0) (V - 5) / 5 nm of eq. (9), within 1 count.

    The plant settles in ~4 / (zeta wn) = 20 ms; 1000 lockstep samples (1 s) leave a transient far
    below one count. The reference is the closed-form DC gain (N / 49750), not the discretised
    simulator.
    """
    emu = DeviceEmulator(EmulatorConfig(stepping='lockstep', resolution_m=5e-9), key=TEST_KEY)
    host = Host(emu)
    volts = [5.08, 5.0, 5.2]
    for k in range(1000):
        rsp = host.set(volts, 0.001 * k)
    applied = P.codes_to_volts(P.volts_to_codes(volts))
    pose = identified_dc_gain() @ (applied - 5.0)
    r = ScaleGeometry().radius_m
    expected = np.array([pose[0], pose[1], pose[1] + r * np.sin(pose[2])]) / 5e-9
    assert np.max(np.abs(np.asarray(rsp.count) - expected)) <= 1.0
    assert rsp.dev_time_us == 1_000_000  # frame n latches sample n (n = 1..1000)
    assert rsp.status & P.Status.ENABLED


def test_scale_sign_flips_counts() -> None:
    """scale_sign -1 negates that counter."""
    a = Host(DeviceEmulator(EmulatorConfig(stepping='lockstep'), key=TEST_KEY))
    b = Host(
        DeviceEmulator(EmulatorConfig(stepping='lockstep', scale_sign=(1, -1, 1)), key=TEST_KEY)
    )
    for k in range(50):
        ra, rb = a.set([5.0, 6.0, 5.0], 0.001 * k), b.set([5.0, 6.0, 5.0], 0.001 * k)
    assert rb.count == (ra.count[0], -ra.count[1], ra.count[2]) and ra.count[1] != 0


def test_duplicate_and_stale_frames_dropped_without_reply() -> None:
    """An authenticated frame sent again (a replay) or older than the newest accepted one
    (reordered) gets no reply and is counted by kind; a frame further ahead is fine."""
    emu = DeviceEmulator(key=TEST_KEY)
    host = Host(emu)
    host.set([5.0] * 3, 0.0)
    assert host.send_raw(host.sent[-1], 0.001) == []  # the same bytes again
    older = host.frame(P.CmdSet((1, 2, 3)), 0.001)
    newer = host.frame(P.CmdSet((1, 2, 3)), 0.001)
    assert len(host.send_raw(newer, 0.001)) == 1
    assert host.send_raw(older, 0.001) == []  # inside the window, never seen: late
    assert emu.stats.replayed_frames == 1 and emu.stats.stale_frames == 1
    for _ in range(10):
        host.frame(P.CmdSet((1, 2, 3)), 0.002)  # skipped sequence numbers
    assert len(host.send(P.CmdSet((1, 2, 3)), 0.002)) == 1


def test_bad_frames_counted_and_flagged() -> None:
    """A frame with one flipped bit fails its tag: dropped; the next reply carries BAD_FRAMES
    once."""
    emu = DeviceEmulator(key=TEST_KEY)
    host = Host(emu)
    frame = bytearray(host.frame(P.CmdSet((1, 1, 1)), 0.0))
    frame[17] ^= 0x40
    assert emu.handle_frame(bytes(frame), 0.0) == []
    assert host.set([5.0] * 3, 0.001).status & P.Status.BAD_FRAMES
    assert not host.set([5.0] * 3, 0.002).status & P.Status.BAD_FRAMES
    assert emu.stats.auth_failures == 1


def test_device_watchdog_trips_ramps_and_latches_until_clear_and_enable() -> None:
    """No CMD_SET for > watchdog_ms: WATCHDOG latched, output ramps to the safe codes at the
    configured slew, set-points ignored; an authenticated CLEAR_FAULT then an ENABLE set-point
    re-enables (a forged one does nothing)."""
    emu = DeviceEmulator(EmulatorConfig(watchdog_ms=20), key=TEST_KEY)
    host = Host(emu)
    host.send(P.CmdConfig(20, 1000, (0, 0, 0)), 0.0)  # 1000 codes per ms
    for k in range(40):
        host.set([5.0] * 3, 0.001 * k)
    assert emu.applied.tolist() == [32768.0] * 3  # reached after 33 ms at 1000 codes/ms
    emu.tick(0.060)  # 21 ms after the last set-point at 39 ms
    assert emu.fault_latched == P.DeviceFault.WATCHDOG and not emu.enabled
    emu.tick(0.070)  # 10 ms of ramp at 1000 codes/ms
    assert emu.applied.tolist() == [32768.0 - 10000.0] * 3
    emu.tick(0.110)
    assert emu.applied.tolist() == [0.0] * 3
    rsp = host.set([5.0] * 3, 0.111)
    assert rsp.fault_latched == P.DeviceFault.WATCHDOG and rsp.dac_applied == (0, 0, 0)
    assert not rsp.status & P.Status.ENABLED
    forged = bytearray(host.frame(P.CmdClearFault(), 0.112))
    forged[-1] ^= 1
    assert (
        host.send_raw(bytes(forged), 0.112) == [] and emu.fault_latched == P.DeviceFault.WATCHDOG
    )
    (m,) = host.send(P.CmdClearFault(), 0.113)
    assert m.payload.fault_latched == P.DeviceFault.NONE
    rsp = host.set([1.0] * 3, 0.114)
    assert (
        rsp.status & P.Status.ENABLED
        and rsp.status & P.Status.SLEW_LIMITED
        and rsp.dac_applied == (0, 0, 0)
    )
    emu.tick(0.115)
    assert emu.applied.tolist() == pytest.approx(
        [1000.0] * 3, abs=1e-6
    )  # 1000 codes/ms; float time
    assert emu.stats.watchdog_trips == 1


def test_fault_injection_drop_corrupt_duplicate_delay() -> None:
    """Probability 1 knobs do exactly what they say."""
    emu = DeviceEmulator(faults=FaultPlan(drop_tx_prob=1.0), key=TEST_KEY)
    assert emu.handle_frame(HostProbe.hello(), 0.0) == [] and emu.stats.dropped_tx == 1
    emu = DeviceEmulator(faults=FaultPlan(corrupt_prob=1.0), key=TEST_KEY)
    out = emu.handle_frame(HostProbe.hello(), 0.0)
    with pytest.raises(P.ProtocolError):
        P.decode(out[0][1], key=None)
    emu = DeviceEmulator(faults=FaultPlan(duplicate_prob=1.0, delay_s=0.004), key=TEST_KEY)
    out = emu.handle_frame(HostProbe.hello(), 0.5)
    assert len(out) == 2 and out[0] == out[1] and out[0][0] == pytest.approx(0.504)
    emu = DeviceEmulator(faults=FaultPlan(drop_rx_prob=1.0), key=TEST_KEY)
    assert emu.handle_frame(HostProbe.hello(), 0.0) == []
    assert emu.stats.dropped_rx == 1


class HostProbe:
    """A bare HELLO (every device answers it)."""

    @staticmethod
    def hello() -> bytes:
        return P.encode(P.Hello(bytes(16)), seq=0, host_time_us=0, key=None)


def test_frozen_counters_and_disconnect_windows() -> None:
    """Counters and latch time freeze inside the freeze window; nothing is answered while
    disconnected."""
    emu = DeviceEmulator(
        faults=FaultPlan(
            freeze_at_s=0.010, freeze_for_s=0.010, disconnect_at_s=0.030, disconnect_for_s=0.005
        ),
        key=TEST_KEY,
    )
    host = Host(emu)
    replies = {k: host.set([5.0 + 0.01 * k, 5.0, 5.0], 0.001 * k) for k in range(0, 30)}
    frozen = [replies[k] for k in range(10, 20)]
    assert len({(r.count, r.dev_time_us) for r in frozen}) == 1
    assert replies[21].dev_time_us > frozen[0].dev_time_us and replies[21].count != frozen[0].count
    assert host.send(P.CmdSet((1, 1, 1)), 0.032) == []
    assert len(host.send(P.CmdSet((1, 1, 1)), 0.036)) == 1


def test_encoder_error_sets_status_and_latches() -> None:
    """An injected encoder error shows in the status bits and latches ENCODER until cleared when
    healthy."""
    emu = DeviceEmulator(
        faults=FaultPlan(encoder_error_at_s=0.005, encoder_error_for_s=0.005), key=TEST_KEY
    )
    host = Host(emu)
    for k in range(7):
        rsp = host.set([5.0] * 3, 0.001 * k)
    assert rsp.status & P.Status.ENCODER_ERROR_1 and rsp.fault_latched & P.DeviceFault.ENCODER
    (m,) = host.send(P.CmdClearFault(), 0.007)
    assert m.payload.fault_latched & P.DeviceFault.ENCODER  # still bad: stays latched
    (m,) = host.send(P.CmdClearFault(), 0.011)
    assert m.payload.fault_latched == P.DeviceFault.NONE


def test_wall_mode_advances_with_time() -> None:
    """In wall mode the plant steps floor(t / dt) times regardless of the number of frames."""
    emu = DeviceEmulator(EmulatorConfig(stepping='wall'), key=TEST_KEY, now_s=100.0)
    host = Host(emu, now_s=100.0)
    host.set([5.0] * 3, 100.0)
    rsp = host.set([5.0] * 3, 100.2505)
    assert emu.k == 250 and rsp.dev_time_us == 250_000


@pytest.mark.parametrize('delay', [0, 1])
def test_lockstep_sequencing_matches_the_simulator(delay: int) -> None:
    """Lockstep delay 0: the reply to u_k holds y_(k+1) of PlantSimulator.run_open_loop fed
    u_0..u_k (the graph's lockstep semantics); delay 1: the reply to u_k holds y_k (the commands
    act one sample later)."""
    from micro_platform_control.simulation import PlantSimulator

    rng = np.random.default_rng(1)
    volts = P.codes_to_volts(P.volts_to_codes(5.0 + rng.uniform(-1.0, 1.0, size=(40, 3))))
    emu = DeviceEmulator(
        EmulatorConfig(
            stepping='lockstep',
            settle_steps=0,
            safe_code=(32768,) * 3,
            lockstep_delay_samples=delay,
            resolution_m=1e-12,
        ),
        key=TEST_KEY,
    )
    emu.plant.reset()  # at rest at the bias, like the reference
    emu.applied = np.full(3, 32768.0)
    host = Host(emu)
    got = (
        np.array([host.set(list(v), 0.001 * k).count for k, v in enumerate(volts)], dtype=float)
        * 1e-12
    )
    ref = PlantSimulator(dt_s=0.001)  # same start: state 0 (rest at the 5 V bias)
    if delay == 1:  # the emulator first holds its present output (code 32768) one period
        ref.advance(P.codes_to_volts([32768] * 3))
    ys = []
    for v in volts:
        ys.append(ref.output())
        ref.advance(v)
    ys.append(ref.output())
    r = ScaleGeometry().radius_m
    scal = np.array([[y[0], y[1], y[1] + r * np.sin(y[2])] for y in ys])
    expected = scal[1:] if delay == 0 else scal[:-1]
    # same arithmetic path up to the 1 pm count quantisation (0.5 pm each side)
    assert np.max(np.abs(got - expected)) <= 1e-12


@pytest.mark.parametrize(
    'kw, match',
    [
        (dict(stepping='fast'), 'stepping'),
        (dict(lockstep_delay_samples=2), 'lockstep'),
        (dict(dt_s=float('nan')), 'dt_s'),
        (dict(scale_sign=(1, 0, 1)), 'scale_sign'),
    ],
)
def test_emulator_config_validation(kw: dict, match: str) -> None:
    """Bad emulator settings are refused with the field named."""
    from micro_platform_control.errors import InvalidInputError

    with pytest.raises(InvalidInputError, match=match):
        EmulatorConfig(**kw)
