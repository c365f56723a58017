"""The link driver against the emulator as a real separate process, over UDP loopback and over a
pty.

No ROS here: BridgeCore (the node's engine) runs in the test process with the wall clock. Loops are
bounded in count and time; waits are for events (a fault, a count of replies), never fixed sleeps
standing in for synchronisation (the 1 ms sleeps only pace the sample loop, as the node's timer
does).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from micro_platform_control.errors import HardwareError
from micro_platform_control.kinematics import ScaleGeometry
from micro_platform_control.plant import identified_dc_gain
from micro_platform_hw import protocol as P
from micro_platform_hw.core import BridgeCore, ScaleConversion
from micro_platform_hw.drivers.link import LinkDriver, parse_address
from micro_platform_hw.emulator_process import start_emulator
from micro_platform_hw.link_crypto import load_key_file, write_new_key
from micro_platform_hw.safety import BridgeState, Fault, LinkLimits, SafetyLimits

RES = 5e-9


def _core(address: str, key_file: str, **link: float) -> BridgeCore:
    lim = SafetyLimits(slew_rate_v_per_s=1000.0, watchdog_s=0.2)
    ll = LinkLimits(**{'reply_timeout_s': 0.1, 'stale_s': 0.1, **link})
    return BridgeCore(
        LinkDriver(address, key=load_key_file(key_file), reply_wait_s=0.0005),
        limits=lim,
        link=ll,
        scale=ScaleConversion(resolution_m=RES),
        device_watchdog_ms=100,
    )


def _run(core: BridgeCore, volts: list[float] | None, seconds: float, *, until=None) -> int:  # noqa: ANN001
    """Pace cycles at ~1 kHz for at most ``seconds``; stop early when ``until(core)`` is true."""
    n = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if volts is not None:
            core.command(volts)
        core.cycle()
        n += 1
        if until is not None and until(core):
            break
        time.sleep(0.001)
    return n


def _expected_scales(volts: list[float]) -> np.ndarray:
    """Steady-state scale readings from the closed-form DC gain of eq. (9) (m)."""
    applied = P.codes_to_volts(P.volts_to_codes(volts))
    pose = identified_dc_gain() @ (applied - 5.0)
    return np.array([pose[0], pose[1], pose[1] + ScaleGeometry().radius_m * np.sin(pose[2])])


@pytest.mark.parametrize('transport', ['udp', 'serial'])
def test_steady_state_through_the_link(transport: str) -> None:
    """Holding (5.08, 5, 5.2) V for 0.4 s: the bridge's positions equal G(0) (V - 5) within 1 count
    (5 nm)."""
    with start_emulator(transport=transport, max_run_s=30) as emu:
        core = _core(emu.address, emu.key_file)
        core.open(timeout_s=5.0)
        core.enable()
        volts = [5.08, 5.0, 5.2]
        _run(core, volts, 0.6)
        assert core.supervisor.state is BridgeState.RUNNING, core.supervisor.fault_detail
        sample = None
        for _ in range(200):
            sample = core.cycle()
            if sample.positions_m is not None:
                break
            time.sleep(0.001)
        assert sample is not None and sample.positions_m is not None
        assert np.max(np.abs(sample.positions_m - _expected_scales(volts))) <= 1.0 * RES
        assert core.ramp_to_safe(period_s=0.001)
        core.close()
        stats = emu.stop()
    assert stats['accepted_set'] > 100 and stats['bad_frames'] == 0


def test_disconnect_latches_link_timeout_and_reset_only_after_it_ends() -> None:
    """Device silent from 0.3 s for 0.4 s: LINK_TIMEOUT latches, reset is refused while silent,
    works after."""
    with start_emulator(
        '--disconnect-at-s', '0.3', '--disconnect-for-s', '0.4', max_run_s=30
    ) as emu:
        core = _core(emu.address, emu.key_file)
        core.open(timeout_s=5.0)
        core.enable()
        _run(core, [5.0] * 3, 3.0, until=lambda c: c.supervisor.state is BridgeState.FAULT)
        assert core.supervisor.faults & Fault.LINK_TIMEOUT, core.supervisor.faults
        ok, msg = core.reset_fault(timeout_s=0.1)  # still silent: the new session cannot open
        assert not ok and 'device not reachable' in msg and 'no handshake answer' in msg, msg
        _run(core, [5.0] * 3, 3.0, until=lambda c: c.monitor.healthy(time.monotonic()))
        ok, msg = core.reset_fault()
        # the device's own watchdog (100 ms) tripped during the 400 ms silence: the reset clears it
        # too
        assert ok, msg
        assert core.supervisor.state is BridgeState.ARMED
        _run(core, [5.0] * 3, 0.2)
        assert core.supervisor.state is BridgeState.RUNNING
        core.close()
        stats = emu.stop()
    assert stats['watchdog_trips'] == 1 and stats['clears'] >= 1


def test_frozen_counters_latch_link_stale() -> None:
    """Counters frozen from 0.3 s: replies keep coming but the latch time stops -> LINK_STALE."""
    with start_emulator('--freeze-at-s', '0.3', max_run_s=30) as emu:
        core = _core(emu.address, emu.key_file)
        core.open(timeout_s=5.0)
        core.enable()
        _run(core, [5.0] * 3, 3.0, until=lambda c: c.supervisor.state is BridgeState.FAULT)
        assert core.supervisor.faults == Fault.LINK_STALE, core.supervisor.fault_detail
        ok, msg = core.reset_fault()
        assert not ok and 'LINK_STALE' in msg
        core.close()


def test_lossy_link_tolerated_and_counted() -> None:
    """5 % replies dropped, 5 % corrupted, 5 % duplicated, 0.2 ms delay: no fault, each effect
    counted."""
    with start_emulator(
        '--drop-tx',
        '0.05',
        '--corrupt',
        '0.05',
        '--duplicate',
        '0.05',
        '--delay-ms',
        '0.2',
        '--seed',
        '3',
        max_run_s=30,
    ) as emu:
        core = _core(emu.address, emu.key_file)
        core.open(timeout_s=5.0)
        core.enable()
        _run(core, [5.0] * 3, 1.0)
        assert core.supervisor.state is BridgeState.RUNNING, core.supervisor.fault_detail
        drv = core.driver
        assert (
            drv.n_auth > 0 and drv.n_stale > 0
        )  # corrupted frames (tag fails) and duplicates dropped
        core.close()
        stats = emu.stop()
    assert stats['dropped_tx'] > 0 and stats['corrupted_tx'] > 0 and stats['duplicated_tx'] > 0


def test_host_silence_trips_device_watchdog_then_host_sees_device_fault() -> None:
    """Host stops sending for 0.3 s (device watchdog 100 ms): the device latches WATCHDOG and ramps
    to safe; the host, once it talks again, latches DEVICE_FAULT; reset clears the device latch and
    the host latch."""
    with start_emulator(max_run_s=30) as emu:
        core = _core(emu.address, emu.key_file, reply_timeout_s=1.0, stale_s=1.0)
        core.open(timeout_s=5.0)
        core.enable()
        _run(core, [6.0] * 3, 0.3)
        time.sleep(0.3)  # the host process "hangs" (this is the test's point)
        _run(core, [6.0] * 3, 1.0, until=lambda c: bool(c.supervisor.faults & Fault.DEVICE_FAULT))
        assert core.supervisor.faults & Fault.DEVICE_FAULT
        assert (
            core.last_reading is not None
            and core.last_reading.fault_latched & P.DeviceFault.WATCHDOG
        )
        ok, msg = core.reset_fault()
        assert ok, msg
        core.close()
        stats = emu.stop()
    assert stats['watchdog_trips'] == 1


def test_configure_fails_clearly_without_a_device(tmp_path) -> None:  # noqa: ANN001
    """No emulator on the port: open() raises HardwareError saying what to check."""
    key = tmp_path / 'k'
    write_new_key(key)
    core = _core('udp://127.0.0.1:9', str(key))
    with pytest.raises(
        HardwareError, match='no handshake answer from the device at udp://127.0.0.1:9'
    ):
        core.open(timeout_s=0.3)


def test_lan_addresses_accepted_bad_ones_refused() -> None:
    """Frames are authenticated, so a LAN address is fine; a missing port or an unresolvable name
    is not."""
    assert parse_address('udp://192.168.1.10:47000') == (
        'udp',
        {'host': '192.168.1.10', 'port': 47000},
    )
    assert parse_address('udp://localhost:5') == ('udp', {'host': '127.0.0.1', 'port': 5})
    for bad, match in [
        ('udp://192.168.1.10', 'needs a host and a port'),
        ('udp://no-such-host.invalid:1', 'resolve'),
        ('tcp://1.2.3.4:5', 'use udp://HOST:PORT'),
    ]:
        with pytest.raises(HardwareError, match=match):
            parse_address(bad)


@pytest.mark.parametrize(
    'args, match',
    [
        (['--drop-tx', '2'], 'probability'),
        (['--rate-hz', 'nan'], 'rate-hz'),
        (['--scale-sign', '1', '2', '1'], 'scale-sign'),
        (['--watchdog-ms', '0'], 'watchdog-ms'),
        ([], 'link key file /nonexistent: No such file'),
    ],
)
def test_emulator_rejects_bad_options(args: list[str], match: str) -> None:
    """device_emulator exits 2 with one clear line for bad options."""
    import subprocess
    import sys

    out = subprocess.run(
        [
            sys.executable,
            '-m',
            'micro_platform_hw.device_emulator',
            '--key-file',
            '/nonexistent',
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and match in out.stderr and 'Traceback' not in out.stderr
