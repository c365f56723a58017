"""hardware_bridge as a real process with the emulator as another real process, over UDP loopback.

The test process is a third ROS participant (publishes fine/voltage_cmd, reads scales and
/diagnostics, calls the lifecycle and reset services). Discovery is localhost-only on a private
domain id in 170-219. Every wait is bounded and waits for an event (a message, a service reply, a
process exit).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from micro_platform_interfaces.msg import VoltageCommand  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from micro_platform_control.kinematics import ScaleGeometry  # noqa: E402
from micro_platform_control.plant import identified_dc_gain  # noqa: E402
from micro_platform_hw import protocol as P  # noqa: E402
from micro_platform_hw.emulator_process import start_emulator  # noqa: E402
from micro_platform_hw.link_crypto import write_new_key  # noqa: E402

pytestmark = pytest.mark.graph
NS = '/platform/hardware_bridge'


class Probe:
    """The test's ROS node."""

    def __init__(self) -> None:
        self.node = Node('hw_test_probe', namespace='platform')
        self.scales: list[JointState] = []
        self.diags: list[dict[str, str]] = []
        self.node.create_subscription(JointState, 'scales', self.scales.append, 50)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.pub = self.node.create_publisher(VoltageCommand, 'fine/voltage_cmd', 10)
        self.change = self.node.create_client(ChangeState, f'{NS}/change_state')
        self.get = self.node.create_client(GetState, f'{NS}/get_state')
        self.reset = self.node.create_client(Trigger, f'{NS}/reset_fault')

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name.endswith('hardware_bridge'):
                d = {kv.key: kv.value for kv in st.values}
                d['_level'] = str(st.level[0] if isinstance(st.level, bytes) else st.level)
                d['_message'] = st.message
                self.diags.append(d)

    def spin_until(
        self, cond: Callable[[], bool], timeout_s: float, *, publish: list | None = None
    ) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if publish is not None:
                m = VoltageCommand()
                m.volts = [float(v) for v in publish]
                self.pub.publish(m)
            rclpy.spin_once(self.node, timeout_sec=0.002)
            if cond():
                return True
        return cond()

    def call(self, client, request, timeout_s: float = 10.0):  # noqa: ANN001, ANN201
        assert client.wait_for_service(timeout_sec=timeout_s), (
            f'service {client.srv_name} not available'
        )
        fut = client.call_async(request)
        end = time.monotonic() + timeout_s
        while not fut.done() and time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.01)
        assert fut.done(), f'no reply from {client.srv_name}'
        return fut.result()

    def transition(self, tid: int) -> bool:
        req = ChangeState.Request()
        req.transition = Transition(id=tid)
        return bool(self.call(self.change, req).success)

    def state(self) -> str:
        return self.call(self.get, GetState.Request()).current_state.label


@pytest.fixture(scope='module')
def probe() -> Iterator[Probe]:
    from micro_platform_bringup.graph import free_domain_id

    ids = list(range(170, 220))  # this suite's ROS_DOMAIN_ID range, reserved by a lock
    shift = os.getpid() % len(ids)
    domain, lock = free_domain_id(ids[shift:] + ids[:shift])
    old = os.environ.get('ROS_DOMAIN_ID')
    os.environ['ROS_DOMAIN_ID'] = str(domain)  # the bridge and emulator children inherit it
    rclpy.init(domain_id=domain)
    p = Probe()
    try:
        yield p
    finally:
        p.node.destroy_node()
        rclpy.try_shutdown()
        lock.close()
        if old is None:
            os.environ.pop('ROS_DOMAIN_ID', None)
        else:
            os.environ['ROS_DOMAIN_ID'] = old


def _spare_key() -> str:
    """A valid key file for bridges that never reach a device."""
    path = Path(tempfile.mkdtemp(prefix='hw_key_')) / 'link.key'
    write_new_key(path)
    return str(path)


class Bridge:
    """hardware_bridge subprocess with its log in a temp file."""

    def __init__(
        self, address: str, *params: str, autostart: bool = False, key_file: str = ''
    ) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix='hw_bridge_')
        self.log_path = Path(self._tmp.name) / 'bridge.log'
        self._log = open(self.log_path, 'w', encoding='utf-8')  # noqa: SIM115
        args = [sys.executable, '-m', 'micro_platform_hw.hardware_bridge']
        if autostart:
            args.append('--autostart')
        # wall-time thresholds sized for a loaded shared 2-core VM (stalls of 100+ ms seen)
        args += [
            '--ros-args',
            '-p',
            f'device_address:={address}',
            '-p',
            'reply_timeout_s:=0.5',
            '-p',
            'stale_s:=0.5',
            '-p',
            'device_watchdog_ms:=1000',
            '-p',
            f'link_key_file:={key_file or _spare_key()}',
        ]
        for p in params:
            args += ['-p', p]
        self.proc = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(encoding='utf-8')

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)
        self._log.close()
        return self.proc.returncode


def _expected(volts: list[float]) -> np.ndarray:
    applied = P.codes_to_volts(P.volts_to_codes(volts))
    pose = identified_dc_gain() @ (applied - 5.0)
    return np.array([pose[0], pose[1], pose[1] + ScaleGeometry().radius_m * np.sin(pose[2])])


def test_lifecycle_transitions_through_services(probe: Probe) -> None:
    """configure -> inactive (no scales), activate -> scales at the DC-gain value,
    deactivate/cleanup/shutdown ramp the outputs to the safe 0 V: the emulator's DAC ends at code
    0."""
    with start_emulator(max_run_s=60) as emu:
        bridge = Bridge(emu.address, key_file=emu.key_file)
        try:
            assert probe.transition(Transition.TRANSITION_CONFIGURE)
            assert probe.state() == 'inactive'
            probe.scales.clear()
            probe.spin_until(lambda: False, 0.3)
            assert probe.scales == []
            assert probe.transition(Transition.TRANSITION_ACTIVATE)
            assert probe.state() == 'active'
            volts = [5.08, 5.0, 5.2]
            probe.spin_until(lambda: False, 0.8, publish=volts)
            probe.scales.clear()
            assert probe.spin_until(lambda: len(probe.scales) >= 20, 15.0, publish=volts)
            msg = probe.scales[-1]
            assert list(msg.name) == ['scale_1', 'scale_2', 'scale_3']
            assert np.max(np.abs(np.asarray(msg.position) - _expected(volts))) <= 5e-9
            stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in probe.scales]
            assert all(b > a for a, b in zip(stamps, stamps[1:]))
            assert probe.transition(Transition.TRANSITION_DEACTIVATE)
            assert probe.state() == 'inactive'
            assert probe.transition(Transition.TRANSITION_CLEANUP)
            assert probe.state() == 'unconfigured'
            assert probe.transition(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        finally:
            bridge.stop()
        stats = emu.stop()
    assert stats['last_code'] == [0, 0, 0] and stats['applied_code'] == [0, 0, 0]
    assert stats['max_step_excess_v'] <= 10.0 / 65535 + 1000.0 * 2e-6
    assert 'ramped to safe: True' in bridge.log()


def test_safety_behaviour_over_ros(probe: Probe) -> None:
    """Autostart; clamp to voltage_max 8 V; NaN rejected and counted; silence -> HOST_WATCHDOG in
    diagnostics; reset_fault re-arms; SIGINT ramps to safe before exit."""
    with start_emulator(max_run_s=60) as emu:
        bridge = Bridge(
            emu.address,
            'voltage_max:=[8.0, 8.0, 8.0]',
            'watchdog_s:=0.5',
            'diagnostics_rate_hz:=20.0',
            autostart=True,
            key_file=emu.key_file,
        )
        try:
            probe.diags.clear()
            assert probe.spin_until(
                lambda: any(d['state'] == 'ARMED' for d in probe.diags), 15.0
            ), bridge.log()
            probe.spin_until(lambda: False, 0.5, publish=[12.0, 12.0, 12.0])
            nan = VoltageCommand()
            nan.volts = [float('nan'), 1.0, 1.0]
            probe.pub.publish(nan)  # one NaN: rejected, counted, output held (no fault)
            probe.diags.clear()
            assert probe.spin_until(
                lambda: any(
                    int(d['rejected']) > 0 and int(d['clamped_ch1']) > 0 for d in probe.diags
                ),
                15.0,
                publish=[6.0, 6.0, 6.0],
            ), probe.diags[-3:]
            # stop publishing: the host watchdog (0.5 s) latches and diagnostics say so at ERROR
            # level
            probe.diags.clear()
            assert probe.spin_until(
                lambda: any('HOST_WATCHDOG' in d['faults'] for d in probe.diags), 15.0
            ), probe.diags[-3:]
            fault = next(d for d in probe.diags if 'HOST_WATCHDOG' in d['faults'])
            assert fault['_level'] == '2' and 'no voltage command' in fault['_message']
            res = probe.call(probe.reset, Trigger.Request())
            assert res.success, res.message
            probe.diags.clear()
            assert probe.spin_until(
                lambda: any(d['state'] == 'RUNNING' for d in probe.diags),
                15.0,
                publish=[6.0, 6.0, 6.0],
            ), probe.diags[-3:]
            res = probe.call(probe.reset, Trigger.Request())
            assert not res.success and 'no fault latched' in res.message
            probe.spin_until(lambda: False, 0.3, publish=[6.0, 6.0, 6.0])
        finally:
            rc = bridge.stop(signal.SIGINT)
        stats = emu.stop()
    assert rc == 0, bridge.log()
    assert max(stats['max_volts']) <= 8.0 + 10.0 / 65535
    assert stats['last_code'] == [0, 0, 0], stats  # SIGINT: ramped to the safe voltage before exit


def test_configure_fails_without_device(probe: Probe) -> None:
    """No device: the configure transition fails, the node stays unconfigured and says what to
    check."""
    bridge = Bridge('udp://127.0.0.1:9', 'configure_timeout_s:=0.3')
    try:
        assert not probe.transition(Transition.TRANSITION_CONFIGURE)
        assert probe.state() == 'unconfigured'
    finally:
        bridge.stop()
    assert 'no handshake answer from the device at udp://127.0.0.1:9' in bridge.log()


def test_bad_parameter_rejected_at_start(probe: Probe) -> None:
    """A non-finite slew rate makes configure fail with the parameter named."""
    bridge = Bridge('udp://127.0.0.1:9', 'slew_rate_v_per_s:=.nan')
    try:
        assert not probe.transition(Transition.TRANSITION_CONFIGURE)
    finally:
        bridge.stop()
    assert 'parameter slew_rate_v_per_s = nan must be finite' in bridge.log()


def test_reconfigure_and_reactivate_against_a_running_device(probe: Probe) -> None:
    """deactivate, idle past the device watchdog, activate: RUNNING without DEVICE_FAULT (the clear
    restarts the device watchdog); cleanup -> configure -> activate against the same running
    emulator works (a new session)."""
    with start_emulator(max_run_s=90) as emu:
        bridge = Bridge(
            emu.address, 'device_watchdog_ms:=300', key_file=emu.key_file
        )  # > host stalls seen
        try:
            volts = [5.5, 5.0, 5.0]
            for round_ in range(2):
                assert probe.transition(Transition.TRANSITION_CONFIGURE), bridge.log()
                for _ in range(2):
                    assert probe.transition(Transition.TRANSITION_ACTIVATE), bridge.log()
                    probe.diags.clear()
                    assert probe.spin_until(
                        lambda: any(d['state'] == 'RUNNING' for d in probe.diags),
                        15.0,
                        publish=volts,
                    ), (round_, probe.diags[-2:], bridge.log()[-2000:])
                    probe.spin_until(lambda: False, 0.3, publish=volts)
                    assert not any(d['faults'] != 'NONE' for d in probe.diags), probe.diags[-1]
                    assert probe.transition(Transition.TRANSITION_DEACTIVATE)
                    probe.spin_until(lambda: False, 0.6)  # > device watchdog: the device latches
                assert probe.transition(Transition.TRANSITION_CLEANUP)
        finally:
            bridge.stop()
        stats = emu.stop()
    assert (
        stats['sessions'] == 2 and stats['watchdog_trips'] >= 3 and stats['last_code'] == [0, 0, 0]
    ), stats


def test_failed_autostart_keeps_the_node_up_unconfigured(probe: Probe) -> None:
    """--autostart without a device: the node stays alive in 'unconfigured' and the log says
    why."""
    bridge = Bridge('udp://127.0.0.1:9', 'configure_timeout_s:=0.3', autostart=True)
    try:
        assert probe.state() == 'unconfigured'
        assert bridge.proc.poll() is None
    finally:
        rc = bridge.stop()
    assert rc == 0
    log = bridge.log()
    assert 'no handshake answer from the device' in log and 'staying unconfigured' in log


def test_configure_refuses_a_key_file_others_can_read(probe: Probe, tmp_path: Path) -> None:
    """link_key_file with mode 0644: configure fails naming the file and the chmod; the key is not
    in the log."""
    key = tmp_path / 'link.key'
    write_new_key(key)
    os.chmod(key, 0o644)
    bridge = Bridge('udp://127.0.0.1:9', key_file=str(key))
    try:
        assert not probe.transition(Transition.TRANSITION_CONFIGURE)
        assert probe.state() == 'unconfigured'
    finally:
        bridge.stop()
    log = bridge.log()
    assert f'link key file {key} has mode 0644: others can read it; run "chmod 600 {key}"' in log
    assert key.read_text().strip() not in log


def test_coarse_axes_over_ros(probe: Probe) -> None:
    """coarse_axes: coarse/state (coarse_1..3, stamped like the scales of the same sample) follows
    coarse/position_cmd through the link; NaN is rejected naming the field; out of travel is
    clamped and reported; commands that stop are held after coarse_stale_s (the axis comes to
    rest)."""
    from micro_platform_control.kinematics import Geometry
    from micro_platform_interfaces.msg import CoarseCommand

    states: list[JointState] = []
    sub = probe.node.create_subscription(JointState, 'coarse/state', states.append, 50)
    cmd_pub = probe.node.create_publisher(CoarseCommand, 'coarse/position_cmd', 10)
    nominal = Geometry().nominal_coarse()

    def coarse(
        position: list[float], velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> None:
        msg = CoarseCommand()
        msg.position = [float(v) for v in position]
        msg.velocity = [float(v) for v in velocity]
        cmd_pub.publish(msg)

    with start_emulator('--coarse', max_run_s=90) as emu:
        bridge = Bridge(
            emu.address,
            'coarse_axes:=true',
            'coarse_stale_s:=0.3',
            'diagnostics_rate_hz:=20.0',
            'watchdog_s:=0.5',
            autostart=True,
            key_file=emu.key_file,
        )
        try:
            assert probe.spin_until(lambda: len(states) > 20, 20.0, publish=[5.0] * 3), (
                bridge.log()
            )
            assert list(states[-1].name) == ['coarse_1', 'coarse_2', 'coarse_3']
            np.testing.assert_allclose(
                states[-1].position, nominal, rtol=0, atol=1e-6
            )  # one encoder count
            scale_stamps = {
                (m.header.stamp.sec, m.header.stamp.nanosec) for m in probe.scales[-200:]
            }
            assert (states[-1].header.stamp.sec, states[-1].header.stamp.nanosec) in scale_stamps
            coarse([nominal[0], float('nan'), nominal[2]])
            probe.diags.clear()
            assert probe.spin_until(
                lambda: any(int(d.get('coarse_rejected', 0)) > 0 for d in probe.diags),
                15.0,
                publish=[5.0] * 3,
            ), probe.diags[-1:]
            target = nominal + [0.0, 0.0, 1e-3]

            def at_target() -> bool:
                coarse(list(target))
                return bool(states) and abs(states[-1].position[2] - target[2]) <= 2e-6

            assert probe.spin_until(at_target, 20.0, publish=[5.0] * 3), (
                states[-1].position,
                bridge.log()[-2000:],
            )
            coarse([nominal[0], nominal[1], 0.08])
            probe.diags.clear()
            assert probe.spin_until(
                lambda: any(int(d.get('coarse_clamped', 0)) > 0 for d in probe.diags),
                15.0,
                publish=[5.0] * 3,
            ), probe.diags[-1:]
            probe.diags.clear()  # no more coarse commands: held at the encoders after 0.3 s
            assert probe.spin_until(
                lambda: any(int(d.get('coarse_stale_holds', 0)) > 0 for d in probe.diags),
                15.0,
                publish=[5.0] * 3,
            ), probe.diags[-1:]
            assert probe.spin_until(
                lambda: all(abs(v) < 1e-9 for m in states[-20:] for v in m.velocity),
                15.0,
                publish=[5.0] * 3,
            ), states[-1].velocity
            assert states[-1].position[2] < 0.056 - 1e-4  # stopped on the way, not at the clamp
        finally:
            rc = bridge.stop(signal.SIGINT)
            probe.node.destroy_subscription(sub)
            probe.node.destroy_publisher(cmd_pub)
        emu.stop()
    log = bridge.log()
    assert 'coarse/position_cmd position[1] = nan is not finite' in log, log[-2000:]
    assert 'position[2] = 80 mm outside the travel [-5, 56] mm' in log, log[-2000:]
    assert rc == 0, log
