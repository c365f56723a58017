"""``hardware_bridge``: lifecycle node between the graph and the platform (drop-in for
plant_simulator).

Topics (default namespace ``/platform``): subscribes ``fine/voltage_cmd``
(micro_platform_interfaces/VoltageCommand, [V1, V2, V3] absolute volts, stamped with the sample it
answers), publishes ``scales`` (sensor_msgs/JointState, scale_1..3 in m, stamp = sample time) at
the sample rate and ``/diagnostics``. Service ``~/reset_fault`` (std_srvs/Trigger).

Sampling (``trigger``): ``timer`` (default, hardware) runs one exchange per period of
``sample_rate_hz`` and applies the newest command at the next tick; ``command`` runs one exchange
per received command, for hardware-in-the-loop runs against the emulator in lockstep: the first
sample goes out once the graph is connected (``start_wait_subscribers`` /
``start_wait_publishers``, e.g. ``scales:2,pose:2``), then exactly one sample per command, so one
sample circulates through the loop; when no command arrives for ``keepalive_period_s`` a KEEPALIVE
frame (not a sample) keeps the device watchdog and the link supervision alive. Nothing else
publishes samples (a second circulating sample would add one sample of delay). ``clock_source:
device`` stamps scales with the device's latch time (0 at the first applied command) and publishes
it on ``/clock`` so the rest of the graph can run with ``use_sim_time``.

Inner-loop mode (``inner_loop: true``, with ``--autostart``; SPEC section 8): the sample loop runs
the fine loop in its own process beside the I/O (:mod:`micro_platform_hw.inner_loop_device`:
BridgeCore per sample, every safety rule unchanged), with the fine_controller node built in this
process handing it its laws (its parameters: ``fine_controller.*``); ``scales``, ``pose``,
``fine/voltage_cmd`` and ``realtime/timing`` are published as telemetry
(:mod:`micro_platform_control.nodes.inner_loop_host`). Deactivate/shutdown stop the loop, which
ramps the outputs to the safe voltage and closes the device.

Lifecycle: configure validates the parameters, opens the driver and configures the device; activate
clears a device latch left from the inactive period (outputs were safe), arms the supervisor and
starts the sample timer; deactivate / cleanup / shutdown / error ramp the outputs to the safe
voltage (bounded), and cleanup / shutdown close the device. ``--autostart`` configures and
activates at start. All safety logic is in :mod:`micro_platform_hw.safety`; this module only wires
ROS to :class:`~micro_platform_hw.core.BridgeCore`.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping
from typing import Any

import rclpy
import rclpy.executors
from diagnostic_msgs.msg import DiagnosticArray
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException
from rosgraph_msgs.msg import Clock
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from std_srvs.srv import Trigger
from sensor_msgs.msg import JointState

from micro_platform_interfaces.msg import CoarseCommand, VoltageCommand

from micro_platform_control.errors import MicroPlatformError
from micro_platform_control.nodes import diagnostics as diag
from micro_platform_control.nodes.inner_loop_host import (
    InnerLoopHost,
    controller_overrides,
    inner_loop_settings,
)
from micro_platform_control.nodes.lifecycle import refuse_unavailable_transitions
from micro_platform_control.nodes.conversions import (
    CLOCK_QOS,
    CONTROL_QOS,
    DIAGNOSTICS_QOS,
    NAMESPACE,
    ns_to_stamp,
    scales_msg,
)
from micro_platform_control.nodes.parameters import (
    declare_parameters,
    install_validation,
    validated_values,
)
from micro_platform_control.params.tables import HARDWARE_BRIDGE
from micro_platform_hw.coarse_link import COARSE_NAMES, CoarseChannel
from micro_platform_hw.config import DEFAULTS, BridgeConfig, validate_params
from micro_platform_hw.core import BridgeCore, Sample
from micro_platform_hw.drivers import make_driver
from micro_platform_hw.safety import BridgeState, Fault

__all__ = ['HardwareBridge', 'main']

_OK, _WARN, _ERROR = 0, 1, 2
#: trigger 'command': if the first sample gets no answer for this long, another one is sent (s)
FIRST_SAMPLE_RETRY_S = 2.0


class HardwareBridge(LifecycleNode):
    """See the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__('hardware_bridge', **kwargs)
        refuse_unavailable_transitions(
            self
        )  # an unavailable transition is refused, not a process exit
        # the table: device and safety parameters, autostart (configure + activate at start, like
        # --autostart; for launchers that only pass parameters) and the inner loop's
        declare_parameters(
            self, HARDWARE_BRIDGE, check=False
        )  # start-up values: checked by configure
        self.host: InnerLoopHost | None = None
        install_validation(self, HARDWARE_BRIDGE, check=self._check_parameters)
        self.cfg: BridgeConfig | None = None
        self.core: BridgeCore | None = None
        self._timer = None
        self._diag_timer = None
        self._sub = None
        self._scales_pub = self.create_publisher(JointState, 'scales', CONTROL_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self._reset_srv = self.create_service(Trigger, '~/reset_fault', self._on_reset)
        self._period = diag.WindowStats()
        self._rtt = diag.WindowStats()
        self._last_tick: float | None = None
        self._active = False
        self._inactive_cmds = 0
        self._last_reject_log = 0.0
        self._clock_pub = None
        self._last_cycle_s: float | None = None
        self._clock_origin_s: float | None = None
        self._started = False
        self._pending = False
        self._first_sample_s: float | None = None
        # coarse axes (coarse_axes: true): channel, topics, and the command trigger's pairing by
        # stamp
        self.coarse: CoarseChannel | None = None
        self._coarse_pub = None
        self._coarse_sub = None
        self._coarse_stamp_ns: int | None = (
            None  # stamp of the last coarse/state published (its answer is awaited)
        )
        self._volts_in = False
        self._coarse_in = False
        self._volts_in_s = 0.0
        self._last_coarse_log = {
            True: 0.0,
            False: 0.0,
        }  # per kind (clamped, rejected): at most one a second

    # ------------------------------------------------------------------ parameters
    def _params(self) -> dict[str, Any]:
        """The device parameters, checked by the table (InvalidInputError naming the value: a
        failed configure)."""
        values = validated_values(self, HARDWARE_BRIDGE)
        return {name: values[name] for name in DEFAULTS}

    def _check_parameters(self, changed: Mapping[str, Any], complete: Mapping[str, Any]) -> str:
        """After the table's checks: the bridge's cross-checks (:func:`validate_params`) on the
        complete set."""
        try:
            validate_params({name: complete[name] for name in DEFAULTS})
        except MicroPlatformError as exc:
            return str(exc)
        if self.core is not None and any(name in DEFAULTS for name in changed):
            self.get_logger().info(
                'parameter change accepted; it takes effect at the next configure'
            )
        return ''

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Validate parameters, open and configure the device. FAILURE keeps the node
        unconfigured."""
        if bool(self.get_parameter('inner_loop').value):
            return self._configure_inner_loop()
        try:
            self.cfg = validate_params(self._params())
            driver = make_driver(
                self.cfg.driver,
                self.cfg.device_address,
                sample_rate_hz=self.cfg.sample_rate_hz,
                v_lo=self.cfg.v_lo,
                v_hi=self.cfg.v_hi,
                reply_wait_s=self.cfg.reply_wait_s,
                key_file=self.cfg.link_key_file,
            )
            core = BridgeCore(
                driver,
                limits=self.cfg.limits,
                link=self.cfg.link,
                scale=self.cfg.scale,
                v_lo=self.cfg.v_lo,
                v_hi=self.cfg.v_hi,
                device_watchdog_ms=self.cfg.device_watchdog_ms,
            )
            core.open(timeout_s=self.cfg.configure_timeout_s)
        except MicroPlatformError as exc:
            self.get_logger().error(f'configure failed: {exc}')
            self.cfg = None
            return TransitionCallbackReturn.FAILURE
        self.core = core
        core.readback_on_device_time = (
            self.cfg.trigger == 'command'
        )  # one device sample per command (HIL)
        if self.cfg.coarse_axes and not self._configure_coarse(driver):
            core.close()
            self.core = None
            self.cfg = None
            return TransitionCallbackReturn.FAILURE
        self._sub = self.create_subscription(
            VoltageCommand, 'fine/voltage_cmd', self._on_cmd, CONTROL_QOS
        )
        if self.cfg.clock_source == 'device' and self._clock_pub is None:
            self._clock_pub = self.create_publisher(Clock, '/clock', CLOCK_QOS)
        self._diag_timer = self.create_timer(
            1.0 / self.cfg.diagnostics_rate_hz, self._publish_diagnostics
        )
        self.get_logger().info(
            f'configured: {driver.describe()}, {self.cfg.sample_rate_hz:g} Hz, '
            f'safe {list(self.cfg.limits.safe_voltage)} V, state {core.supervisor.state.value}'
        )
        return TransitionCallbackReturn.SUCCESS

    def _configure_coarse(self, driver: Any) -> bool:
        """coarse_axes: the coarse channel and its topics (SPEC section 3;
        :mod:`micro_platform_hw.coarse_link`)."""
        from micro_platform_control.coarse import load_coarse_parameters

        assert self.cfg is not None
        if not hasattr(driver, 'send_coarse'):
            self.get_logger().error(
                f'configure failed: coarse_axes needs the link driver, not {driver.name}'
            )
            return False
        try:
            axis, _ = load_coarse_parameters(self.cfg.coarse_parameters or None)
        except MicroPlatformError as exc:
            self.get_logger().error(f'configure failed: coarse_parameters: {exc}')
            return False
        self.coarse = CoarseChannel(axis, stale_s=self.cfg.coarse_stale_s)
        if self._coarse_pub is None:
            self._coarse_pub = self.create_publisher(JointState, 'coarse/state', CONTROL_QOS)
        self._coarse_sub = self.create_subscription(
            CoarseCommand, 'coarse/position_cmd', self._on_coarse_cmd, CONTROL_QOS
        )
        return True

    def _configure_inner_loop(self) -> TransitionCallbackReturn:
        """Inner-loop mode (SPEC section 8): the device is opened by the loop process, which runs
        BridgeCore per sample (:mod:`micro_platform_hw.inner_loop_device`); the fine_controller
        built in this process starts it (docs/architecture.md, "Real time")."""
        try:
            params = self._params()
            self.cfg = validate_params(params)
            settings, limits = inner_loop_settings(self)
            self.host = InnerLoopHost(
                self,
                rate_hz=self.cfg.sample_rate_hz,
                device_factory='micro_platform_hw.inner_loop_device:bridge_device',
                device_kwargs=params,
                safe_voltage=list(self.cfg.limits.safe_voltage),
                settings=settings,
                limits=limits,
                slew_v_per_s=self.cfg.limits.slew_rate_v_per_s,
            )
        except MicroPlatformError as exc:
            self.get_logger().error(f'configure failed: {exc}')
            self.cfg = None
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(
            f'configured for the inner loop: {self.cfg.device_address}, '
            f'{self.cfg.sample_rate_hz:g} Hz (the loop process opens the device)'
        )
        return TransitionCallbackReturn.SUCCESS

    def companions(self) -> list:
        """Inner-loop mode: the fine_controller of this process (it hands its laws to the loop,
        which starts)."""
        if self.host is None:
            return []
        from micro_platform_control.nodes.fine_controller import FineController
        from micro_platform_control.nodes.lifecycle import bring_up

        controller = FineController(
            inner_loop=self.host,
            namespace=self.get_namespace(),
            use_global_arguments=False,
            parameter_overrides=controller_overrides(self),
        )
        bring_up(
            controller
        )  # configure (its laws) + activate (hands them to the loop); ControllerError if not
        return [controller]

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Arm the supervisor and start sampling."""
        if self.host is not None:
            self._active = True
            return super().on_activate(state)
        assert self.core is not None and self.cfg is not None
        try:
            self.core.driver.clear_fault(now_s=time.monotonic(), timeout_s=0.2)
        except MicroPlatformError as exc:
            self.get_logger().warning(f'activate: clearing the device latch failed: {exc}')
        self.core.monitor.start(time.monotonic())
        self.core.enable()
        self._last_tick = None
        self._last_cycle_s = None
        self._clock_origin_s = None
        self._started = self.cfg.trigger == 'timer'
        self._first_sample_s = None
        self._pending = False
        timer = self.cfg.trigger == 'timer'
        period = 1.0 / self.cfg.sample_rate_hz if timer else min(0.01, self.cfg.keepalive_period_s)
        self._timer = self.create_timer(period, self._on_tick)
        self._active = True
        self.get_logger().info(f'active: state {self.core.supervisor.state.value}')
        return super().on_activate(state)

    def _stop_sampling(self, why: str) -> bool:
        ok = True
        self._active = False
        if self.host is not None:
            final = self.host.stop()
            self.host = None
            parked = (final or {}).get('parked')
            self.get_logger().info(
                f'{why}: inner loop stopped, outputs ramped to safe: {parked}; device '
                f'{(final or {}).get("device")}; loop {(final or {}).get("stats")}'
            )
            return bool(parked)
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        if self.core is not None and self.core.is_open and self.cfg is not None:
            if self.coarse is not None:
                self.coarse.hold(self.core)
            ok = self.core.ramp_to_safe(period_s=1.0 / self.cfg.sample_rate_hz)
            self.get_logger().info(f'{why}: outputs ramped to safe: {ok}')
            self._publish_diagnostics()
        return ok

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Ramp to safe and stop sampling; the device stays open."""
        self._stop_sampling('deactivate')
        return super().on_deactivate(state)

    def _teardown(self, why: str) -> None:
        self._stop_sampling(why)
        if self._sub is not None:
            self.destroy_subscription(self._sub)
            self._sub = None
        if self._coarse_sub is not None:
            self.destroy_subscription(self._coarse_sub)
            self._coarse_sub = None
        self.coarse = None
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        if self.core is not None:
            self.core.close()
            self.core = None

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Ramp to safe and close the device."""
        self._teardown('cleanup')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Ramp to safe and close the device."""
        self._teardown('shutdown')
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Ramp to safe, close; SUCCESS returns the node to unconfigured."""
        self._teardown('error')
        return TransitionCallbackReturn.SUCCESS

    def safe_stop(self) -> None:
        """Ramp and close without ROS (used after SIGINT, when the context is already shut
        down)."""
        if self.host is not None:
            final = self.host.stop()
            self.host = None
            print(
                f'hardware_bridge: inner loop stopped; device {(final or {}).get("device")}; loop '
                f'{(final or {}).get("stats")}',
                flush=True,
            )
        if self._timer is not None:
            self._timer = None
        if self.core is not None and self.core.is_open and self.cfg is not None:
            if self.coarse is not None:
                self.coarse.hold(self.core)
            self.core.ramp_to_safe(period_s=1.0 / self.cfg.sample_rate_hz)
            self.core.close()
        self.core = None

    # ------------------------------------------------------------------ loop
    def _on_cmd(self, msg: VoltageCommand) -> None:
        if self.core is None or not self._active:
            self._inactive_cmds += 1
            return
        verdict = self.core.command(list(msg.volts))
        if self.cfg is not None and self.cfg.trigger == 'command' and self._started:
            if self.coarse is None:
                self._cycle()
            else:
                self._volts_in, self._volts_in_s = True, time.monotonic()
                self._cycle_when_answered()
        if not verdict.accepted:
            now = time.monotonic()
            if now - self._last_reject_log > 1.0:
                self._last_reject_log = now
                self.get_logger().warning(
                    f'fine/voltage_cmd rejected: {verdict.reason} (holding last good output)'
                )

    def _on_coarse_cmd(self, msg: CoarseCommand) -> None:
        """coarse/position_cmd: validated by the channel; with the command trigger only the answer
        to the sample just published counts (stamped with it), and the next sample goes out once
        both answers are in."""
        if self.coarse is None or self.core is None or not self._active or self.cfg is None:
            return
        lockstep = self.cfg.trigger == 'command'
        if lockstep and (
            self._coarse_stamp_ns is None
            or msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            != self._coarse_stamp_ns
        ):
            return  # the answer to an earlier sample (or to none yet)
        verdict = self.coarse.command(list(msg.position), list(msg.velocity), time.monotonic())
        if verdict.reason:
            now = time.monotonic()
            if now - self._last_coarse_log[verdict.accepted] > 1.0:
                self._last_coarse_log[verdict.accepted] = now
                self.get_logger().warning(
                    f'coarse/position_cmd {"rejected" if not verdict.accepted else "accepted"}'
                    f': {verdict.reason}'
                )
        if lockstep and self._started:
            self._coarse_in = True
            self._cycle_when_answered()

    def _cycle_when_answered(self) -> None:
        """Command trigger with coarse axes: one sample once the voltage and the coarse answers are
        in (the coarse one only if the last sample carried a coarse state; after coarse_stale_s
        without it, the sample goes out anyway and the axes hold)."""
        assert self.cfg is not None
        waited = time.monotonic() - self._volts_in_s
        if self._volts_in and (
            self._coarse_in or self._coarse_stamp_ns is None or waited > self.cfg.coarse_stale_s
        ):
            self._volts_in = self._coarse_in = False
            self._cycle()

    def _on_tick(self) -> None:
        cfg = self.cfg
        if cfg is None or self.core is None:
            return
        if cfg.trigger == 'timer':
            self._cycle()
            return
        # trigger 'command': one sample per voltage command; this timer only starts, completes and
        # keeps alive
        now = time.monotonic()
        if self.coarse is not None and self._volts_in:
            # waiting for the coarse answer: keep the device and the link supervision alive
            # meanwhile; after coarse_stale_s the sample goes out without it (the coordinator may
            # be gone) and the axes hold
            if now - self._volts_in_s > cfg.coarse_stale_s:
                self._cycle_when_answered()
            elif self._last_cycle_s is None or now - self._last_cycle_s >= cfg.keepalive_period_s:
                self._cycle(keepalive=True)
            return
        if self._pending:
            # the last sample's answer missed reply_wait_s: a KEEPALIVE frame does not advance a
            # lockstep device, so its answer carries that same sample; publish it (the loop must
            # not lose its sample)
            self._cycle(keepalive=True, publish=True)
            return
        if not self._started:
            if self._graph_ready():
                self._started = True
                self._first_sample_s = now
                self._cycle()  # the first sample: starts the loop
            elif self._last_cycle_s is None or now - self._last_cycle_s >= cfg.keepalive_period_s:
                self._cycle(keepalive=True)
            return
        if (
            self.core.supervisor.state is BridgeState.ARMED
            and self._first_sample_s is not None
            and now - self._first_sample_s > FIRST_SAMPLE_RETRY_S
        ):
            self.get_logger().warning(
                f'no command {FIRST_SAMPLE_RETRY_S:g} s after the first sample; sending another'
            )
            self._first_sample_s = now
            self._cycle()
            return
        if self._last_cycle_s is None or now - self._last_cycle_s >= cfg.keepalive_period_s:
            self._cycle(keepalive=True)

    def _graph_ready(self) -> bool:
        """start_wait_subscribers / start_wait_publishers satisfied (trigger 'command')."""
        assert self.cfg is not None
        return all(
            self.count_subscribers(t) >= n for t, n in self.cfg.start_wait_subscribers
        ) and all(self.count_publishers(t) >= n for t, n in self.cfg.start_wait_publishers)

    def _stamp_ns(self, sample: Sample) -> int:
        """Sample time on the graph clock: host midpoint estimate, or device time (clock_source
        device)."""
        assert self.cfg is not None and self.core is not None
        if self.cfg.clock_source == 'device':
            if self._clock_origin_s is None:
                if self.core.supervisor.state is not BridgeState.RUNNING:
                    return 0
                self._clock_origin_s = float(sample.device_time_s)
            return max(0, int(round((float(sample.device_time_s) - self._clock_origin_s) * 1e9)))
        assert sample.sample_time_s is not None
        return self.get_clock().now().nanoseconds - int(
            (time.monotonic() - sample.sample_time_s) * 1e9
        )

    def _cycle(self, *, keepalive: bool = False, publish: bool | None = None) -> None:
        """One exchange; publishes the sample unless it is a keep-alive (``publish`` overrides)."""
        if publish is None:
            publish = not keepalive
        core = self.core
        if core is None:
            return
        now = time.monotonic()
        self._last_cycle_s = now
        if self._last_tick is not None:
            self._period.add(now - self._last_tick)
        self._last_tick = now
        coarse_reading = None
        try:
            if self.coarse is not None:
                sample, coarse_reading = self.coarse.cycle(core, keepalive=keepalive)
            else:
                sample = core.cycle(keepalive=keepalive)
        except MicroPlatformError as exc:
            self.get_logger().error(f'driver failed: {exc}')
            core.supervisor.latch(Fault.LINK_TIMEOUT, time.monotonic(), str(exc))
            return
        if sample.reading is not None:
            self._rtt.add(sample.reading.rtt_s)
        if sample.new_faults:
            self.get_logger().error(
                f'FAULT {sample.new_faults.name}: {core.supervisor.fault_detail}; outputs '
                'ramp to safe; call ~/reset_fault once the cause is gone'
            )
            self._publish_diagnostics()
        if self.cfg is not None and self.cfg.trigger == 'command' and publish:
            self._pending = not sample.answered
            if self._pending:
                return  # published when the answer comes (next tick)
        if sample.positions_m is not None and sample.sample_time_s is not None and publish:
            t_ns = self._stamp_ns(sample)
            if self._clock_pub is not None:
                clock = Clock()
                clock.clock = ns_to_stamp(t_ns)
                self._clock_pub.publish(clock)
            self._scales_pub.publish(scales_msg(sample.positions_m, t_ns))
            if self.coarse is not None:
                self._publish_coarse(coarse_reading, t_ns)

    def _publish_coarse(self, reading: Any, t_ns: int) -> None:
        """coarse/state of the same sample as the scales (same stamp); nothing if its frame did not
        arrive."""
        self._coarse_stamp_ns = None
        if reading is None or self._coarse_pub is None:
            return
        state = JointState()
        state.header.stamp = ns_to_stamp(t_ns)
        state.name = list(COARSE_NAMES)
        state.position = [float(v) for v in reading.position_m]
        state.velocity = [float(v) for v in reading.velocity_m_s]
        self._coarse_stamp_ns = t_ns
        self._coarse_pub.publish(state)

    # ------------------------------------------------------------------ services and diagnostics
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.core is None:
            response.success = False
            response.message = 'not configured'
            return response
        ok, message = self.core.reset_fault()
        response.success, response.message = ok, message
        if ok:
            self.get_logger().info(f'reset_fault: {message}')
        else:
            self.get_logger().warning(f'reset_fault refused: {message}')
        self._publish_diagnostics()
        return response

    def _publish_diagnostics(self) -> None:
        core = self.core
        if core is None:
            return
        sup = core.supervisor
        c = sup.counters
        # levels as ints: DiagnosticStatus.OK/WARN/ERROR are bytes in rclpy's generated messages
        level = {BridgeState.FAULT: _ERROR, BridgeState.DISABLED: _WARN}.get(sup.state, _OK)
        if level == _OK and (any(c.clamped) or c.rejected):
            level = _WARN
        message = f'{sup.state.value}' + (
            f': {sup.faults.name}: {sup.fault_detail}' if sup.faults else ''
        )
        period = self._period.summary()
        rtt = self._rtt.summary()
        values: dict[str, object] = {
            'state': sup.state.value,
            'faults': sup.faults.name or 'NONE',
            'fault_detail': sup.fault_detail,
            'output_v': [round(float(v), 6) for v in sup.output],
            'commands': c.commands,
            'rejected': c.rejected,
            'ignored': c.ignored,
            'clamped_ch1': c.clamped[0],
            'clamped_ch2': c.clamped[1],
            'clamped_ch3': c.clamped[2],
            'slew_limited_steps': c.slew_limited_steps,
            'faults_latched_total': c.faults,
            'resets': c.resets,
            'cycles': core.stats.cycles,
            'replies': core.stats.replies,
            'missed_replies': core.stats.missed,
            'period_p50_s': period['p50'],
            'period_p99_s': period['p99'],
            'period_max_s': period['max'],
            'rtt_p50_s': rtt['p50'],
            'rtt_p99_s': rtt['p99'],
            'rtt_max_s': rtt['max'],
            'device': core.driver.describe(),
        }
        for k, v in core.driver.stats().items():
            values[f'link_{k}'] = v
        if self.coarse is not None:
            values.update(self.coarse.counters())
            if self.coarse.last is not None:
                values['coarse_position_m'] = [
                    round(float(v), 9) for v in self.coarse.last.position_m
                ]
                values['coarse_status'] = f'{int(self.coarse.last.status):#x}'
        r = core.last_reading
        if r is not None:
            values['device_status'] = f'{int(r.status):#06x}'
            values['device_fault_latched'] = f'{int(r.fault_latched):#x}'
        st = diag.status(self.get_fully_qualified_name(), level, message, values)
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), [st]))


def main(args: list[str] | None = None) -> int:
    """Entry point: ``hardware_bridge [--autostart] [--ros-args ...]``."""
    argv = list(sys.argv if args is None else args)
    autostart = '--autostart' in argv
    argv = [a for a in argv if a != '--autostart']
    rclpy.init(args=argv)
    node = HardwareBridge()
    autostart = autostart or bool(node.get_parameter('autostart').value)
    try:
        others: list = []
        if autostart:
            node.trigger_configure()
            if (
                node.core is None and node.host is None
            ):  # the reason is in the log line above; the node stays up
                node.get_logger().error(
                    'autostart: configure failed; staying unconfigured (fix the cause, then '
                    f'"ros2 lifecycle set {node.get_fully_qualified_name()} configure")'
                )
            else:
                node.trigger_activate()
                others = node.companions()
        executor = rclpy.executors.SingleThreadedExecutor()
        for n in [node, *others]:
            executor.add_node(n)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # a SIGINT that shuts the context down while the executor builds its wait set ends the
        # spin with "the given context is not valid": the normal stop, not a failure (seen in
        # HIL test runs under load: the bridge exited 1 after a good run)
        if rclpy.ok():
            raise
    except MicroPlatformError as exc:
        print(f'hardware_bridge: {exc}', flush=True)
        return 2
    finally:
        node.safe_stop()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
