"""plant_simulator node: the simulated fine stage, a drop-in for the hardware bridge (SPEC section
3).

Subscribes ``fine/voltage_cmd`` (micro_platform_interfaces/VoltageCommand, absolute V,
``header.stamp`` = the stamp of the sample it answers) and publishes ``scales`` (JointState, m,
stamp = sample time) exactly as the bridge does; the plant is
:class:`micro_platform_control.simulation.PlantSimulator` (exact ZOH of eq. 8) read through
:func:`micro_platform_control.kinematics.scales_from_pose`.

Two clock modes (parameter ``clock_mode``):

``realtime``
    A steady-clock timer at ``rate_hz``: each tick publishes the sample ``y_k`` stamped with the
    wall clock, then advances the plant one period holding the newest command received (as
    hardware: the command for sample k reaches the plant at k + 1 or later). A command gap longer
    than ``command_timeout_s`` is reported (WARN) while the last command is held. Reported:
    ``missed_answers`` (ticks at which no new command had arrived since the previous tick, so the
    plant advanced on a stale command), late timer ticks, and the answer latency (receive time
    minus the stamp of the sample the command answers, graph clock).
``lockstep``
    The simulator owns time: it publishes ``/clock`` (t_k = k / rate_hz, with every
    :data:`LOCKSTEP_CLOCK_EVERY`-th sample and the last) and every other node runs with
    ``use_sim_time``. It publishes sample k, waits for the command stamped t_k (the answer to
    sample k), advances with it (zero computation delay: scales_k -> pose_k -> volts_k, then the
    plant moves with volts_k held), and only then publishes sample k + 1. A command with another
    stamp is not the answer: an older one is counted as late and dropped, a newer one (no such
    sample yet) is rejected as invalid. A sample never advances without its answers: the run is
    then the offline closed loop whatever the load. If they are not in within
    ``command_timeout_s`` (steady time), the sample keeps waiting and the wait is counted
    (``command_timeouts``) and reported once (WARN, naming the missing answer:
    ``fine/voltage_cmd`` and/or ``coarse/position_cmd``; ``/diagnostics`` ``waiting_for``); after
    ``lockstep_abort_s`` the node exits with code 3 and an error naming what is missing (a dead or
    stopped node).
    Start-up is ordered by events, not by reports: sample 0 goes out once the simulator's own
    endpoints are matched (``wait_subscribers`` on its ``scales`` writer, ``wait_publishers`` on
    its ``fine/voltage_cmd`` reader; other topics in those lists are counted on the live graph).
    The fine controller creates its voltage publisher only when it holds its schedule (its
    ``start_after_commands``), so that match is the "controller ready" event. Until sample 0 is
    answered it is re-sent every ``start_resend_s`` (a sample lost to a half-made DDS match; the
    controller answers a repeated stamp without stepping), up to ``start_timeout_s``.

``realtime`` with ``inner_loop: true`` (what ``micro-platform run --clock realtime`` starts)
    The fine loop does not cross DDS (SPEC section 8): the node hosts the inner loop
    (:class:`~micro_platform_control.nodes.inner_loop_host.InnerLoopHost`) on a simulated device
    (the plant on its own wall-clock tick grid, :mod:`micro_platform_control.realtime.sim_io`), and
    builds the ``fine_controller`` node in the same process (its parameters are this node's
    ``fine_controller.*``), which hands its laws to the loop. ``scales``, ``pose`` and
    ``fine/voltage_cmd`` are published as telemetry of every loop sample; ``realtime/timing`` and
    ``/diagnostics`` carry the deadline misses and the period jitter. No kinematics node is needed.
    Non-idealities apply as in the other modes except the input delay, which must stay 0 (the
    loop's one sample of computation delay is the device's own).

Coarse axes (parameter ``coarse_axes``, off by default): the three coarse servo axes of
:class:`micro_platform_control.coarse.CoarseStage` (parameters from the packaged coarse_stage.yaml,
its ``nonideal`` block with ``coarse_nonideal``) start at the nominal coarse positions; every
sample also goes out on ``coarse/state`` (JointState ``coarse_1..3``, encoder position m and
velocity m/s, the scales' stamp), the axes follow the newest ``coarse/position_cmd``
(CoarseCommand; non-finite ones rejected and counted; in lockstep the one stamped with the sample,
and the sample advances once both answers are in), and the true pose is the mechanism's, ``FK(M
X_f, Y_c)`` (:mod:`micro_platform_control.dual_stage`), plus the configured noise.
``coarse_stall_leg`` (1..3) stalls that axis ``coarse_stall_after_s`` after the start (fault
injection).

A lifecycle node (:mod:`micro_platform_control.nodes.lifecycle`; the launchers configure and
activate it, ``--autostart`` does both when run by hand): ``configure`` checks the parameters (a
bad one fails the transition with ``configure failed: <reason>``; the node stays unconfigured),
builds the plant and creates its topics (inner loop: the host and the in-process fine_controller,
configured); ``activate`` starts stepping (realtime: the tick timer; lockstep: the wait for the
graph, then sample 0, or the waiting sample again when resumed; inner loop: activates the
fine_controller, whose laws start the loop); ``deactivate`` stops stepping (the plant keeps its
state; inner loop: the loop stops and parks); ``cleanup`` / ``shutdown`` free everything.
``start_timeout_s`` counts from the activation.

The run ends after ``duration_s`` of simulated time (0: never); the node then exits.
Bad input: a command with a non-finite value is rejected (counted, the last command stays).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from micro_platform_interfaces.msg import CoarseCommand, VoltageCommand

from micro_platform_control.errors import ControllerError, InvalidInputError
from micro_platform_control.kinematics import scales_from_pose
from micro_platform_control.nodes import diagnostics as diag
from micro_platform_control.nodes.conversions import (
    CLOCK_QOS,
    CONTROL_PUB_QOS,
    CONTROL_QOS,
    DIAGNOSTICS_QOS,
    NAMESPACE,
    ns_to_stamp,
    scales_msg,
    stamp_to_ns,
    volts_from_msg,
)
from micro_platform_control.nodes.inner_loop_host import (
    InnerLoopHost,
    controller_overrides,
    inner_loop_settings,
)
from micro_platform_control.nodes.lifecycle import (
    CONFIGURE_ERRORS,
    Owned,
    configure_failed,
    refuse_unavailable_transitions,
)
from micro_platform_control.nodes.parameters import declare_parameters, validated_values
from micro_platform_control.nodes.runner import run_node
from micro_platform_control.params.tables import PLANT_SIMULATOR
from micro_platform_control.simulation import NonIdealities, PlantSimulator

__all__ = ['PlantSimulatorNode', 'main', 'parse_count_spec']

#: Lockstep: ``/clock`` goes out with every this many samples (and with the last one). The fine
#: loop needs no graph clock per sample (every message carries its sample's stamp; the recorder's
#: log times step by this much); each ``/clock`` costs a delivery and a callback in every node on
#: simulated time. 10 samples = 100 Hz at 1 kHz (``ros2 bag play --clock`` publishes 40 Hz). With
#: the coarse axes it is every sample: the coordinator stamps its move commands with the graph
#: clock.
LOCKSTEP_CLOCK_EVERY = 10


def parse_count_spec(entries: list[str]) -> list[tuple[str, int]]:
    """``['scales:2', 'pose']`` -> ``[('scales', 2), ('pose', 1)]``; raises InvalidInputError when
    malformed."""
    out = []
    for entry in entries:
        if not entry:
            continue
        topic, _, count = entry.partition(':')
        try:
            n = int(count) if count else 1
        except ValueError:
            raise InvalidInputError(
                f'graph wait entry {entry!r} must be "topic:count" with an integer count'
            ) from None
        if not topic or n < 0:
            raise InvalidInputError(
                f'graph wait entry {entry!r} must be "topic:count" with count >= 0'
            )
        out.append((topic, n))
    return out


class PlantSimulatorNode(LifecycleNode):
    """The plant simulator node (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__('plant_simulator', **kwargs)
        declare_parameters(
            self, PLANT_SIMULATOR, check=False
        )  # start-up values: checked by configure
        refuse_unavailable_transitions(self)
        self.configure_problem = ''
        self.done = False
        self.started = False
        self.host: InnerLoopHost | None = None
        self.inner = False
        self.controller: Any = None  # inner-loop mode: the fine_controller node of this process
        self._configured = Owned(self)  # entities of the inactive state (outputs, inputs)
        self._running = Owned(self)  # entities of the active state (the sample timers)

    # -- lifecycle --------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Check the parameters, build the plant and the topics; a bad value is a FAILED
        transition."""
        try:
            self._configure()
        except CONFIGURE_ERRORS as exc:
            self._free()
            return configure_failed(self, exc)
        self.get_logger().info(
            f'plant_simulator configured: {self.mode} at {1.0 / self.dt_s:g} Hz'
            + (f' for {self.n_samples * self.dt_s:g} s' if self.n_samples else '')
        )
        return TransitionCallbackReturn.SUCCESS

    def _configure(self) -> None:
        validated_values(
            self, PLANT_SIMULATOR
        )  # the table's checks (types, NaN/Inf, ranges, choices, lengths)
        gp = lambda name: self.get_parameter(name).value  # noqa: E731
        self.mode = str(gp('clock_mode'))
        rate = float(gp('rate_hz'))
        self.dt_ns = int(round(1e9 / rate))
        self.dt_s = self.dt_ns * 1e-9
        duration = float(gp('duration_s'))
        self.n_samples = int(round(duration / self.dt_s)) if duration > 0 else None
        noise = [float(v) for v in gp('noise_std')]
        quant = [float(v) for v in gp('quantisation')]
        nonideal = NonIdealities(
            saturate=bool(gp('saturate')),
            input_delay_samples=int(gp('input_delay_samples')),
            hysteresis=(_hysteresis() if gp('hysteresis') else None),
            noise_std=(noise[0], noise[1], noise[2]),
            quantisation=(quant[0], quant[1], quant[2]),
            seed=int(gp('seed')),
        )
        self.sim = PlantSimulator(
            dt_s=self.dt_s, voltage_bias=float(gp('voltage_bias')), nonideal=nonideal
        )
        self.command = np.full(3, float(gp('voltage_bias')))
        self.command_timeout_s = float(gp('command_timeout_s'))
        self.lockstep_abort_s = float(gp('lockstep_abort_s'))
        self.start_timeout_s = float(gp('start_timeout_s'))
        self.wait_subscribers = parse_count_spec(list(gp('wait_subscribers')))
        self.wait_publishers = parse_count_spec(list(gp('wait_publishers')))
        self.start_resend_s = float(gp('start_resend_s'))
        self.inner = self.mode == 'realtime' and bool(gp('inner_loop'))
        if self.inner and nonideal.input_delay_samples:
            raise InvalidInputError(
                f'inner_loop: input_delay_samples must be 0 (the loop adds its own sample), '
                f'got {nonideal.input_delay_samples}'
            )

        self.done = False
        self._volts_ready = False
        self._coarse_ready = False
        self.started = False
        self.k = 0  # index of the sample published last (lockstep: the one awaiting an answer)
        self.answers = 0  # voltage messages received
        self.answered = False  # lockstep: the answer to sample k arrived (k advanced since)
        self.resends = 0  # lockstep: sample 0 re-sent before its answer
        self.timeouts = 0
        self.late = 0
        self.invalid = 0
        self.holding = False  # realtime: no command for command_timeout_s, the last one held
        self.waiting_for = ''  # lockstep: the answers sample k waits for beyond command_timeout_s
        self._sent_at = 0.0
        self._last_cmd_at: float | None = None
        self._t0 = time.monotonic()
        self._tick_period = diag.WindowStats(5000)
        self._last_tick: float | None = None
        self._ticks_without_command = 0
        self.missed = 0
        self._latency = diag.WindowStats(60000)
        self.missed_answers = 0  # realtime: ticks with no new command since the previous tick
        self._answers_at_tick = 0
        self._run_start: float | None = None
        self._run_end: float | None = None

        own = self._configured
        self.coarse: Any = None  # CoarseStage when coarse_axes is on
        if gp('coarse_axes'):
            self._setup_coarse(
                bool(gp('coarse_nonideal')),
                int(gp('coarse_stall_leg')),
                float(gp('coarse_stall_after_s')),
            )
        self._clock_pub = (
            own(self.create_publisher(ClockMsg, '/clock', CLOCK_QOS))
            if self.mode == 'lockstep'
            else None
        )
        self._diag_pub = own(
            self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        )
        if self.inner:
            settings, limits = inner_loop_settings(self)
            self.host = InnerLoopHost(
                self,
                rate_hz=rate,
                device_factory='micro_platform_control.realtime.process:simulated_device',
                device_kwargs={
                    'rate_hz': rate,
                    'voltage_bias': float(gp('voltage_bias')),
                    'nonideal': nonideal,
                },
                safe_voltage=float(gp('voltage_bias')),
                settings=settings,
                limits=limits,
            )
            self.controller = self._build_controller()
        else:
            self._scales_pub = own(self.create_publisher(JointState, 'scales', CONTROL_PUB_QOS))
            self._cmd_sub = own(
                self.create_subscription(
                    VoltageCommand, 'fine/voltage_cmd', self._on_command, CONTROL_QOS
                )
            )

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start stepping (realtime: the sample timer; lockstep: wait for the graph, then sample
        0)."""
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        own = self._running
        if self.inner:
            if (
                self.controller.trigger_activate() != TransitionCallbackReturn.SUCCESS
            ):  # hands its laws over
                self.configure_problem = self.controller.configure_problem
                self.get_logger().error(
                    f'activate failed: fine_controller: {self.controller.configure_problem}'
                )
                return TransitionCallbackReturn.FAILURE
            own(self.create_timer(0.05, self._inner_loop_watch, clock=steady))
            self.started = True
        elif self.mode == 'realtime':
            own(self.create_timer(self.dt_s, self._realtime_tick, clock=steady))
            self._last_tick = None
            self.started = True
        else:
            self._t0 = time.monotonic()  # start_timeout_s counts from the activation
            own(self.create_timer(0.005, self._lockstep_watch, clock=steady))
            if self.started and not self.done:
                # the sample that waits for its answer, again (answered once)
                self._publish_lockstep_sample()
        own(self.create_timer(1.0, self._publish_diagnostics, clock=steady))
        self.get_logger().info(
            f'plant_simulator active: {self.mode}'
            + (' (resumed at sample %d)' % self.k if self.k else '')
        )
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop stepping: the timers go; the plant keeps its state (inner loop: the loop stops and
        parks)."""
        self._running.release()
        if self.inner:
            self.controller.trigger_deactivate()  # the loop stops and parks the output
        self._publish_diagnostics()
        self.get_logger().info(f'plant_simulator inactive at sample {self.k}: not stepping')
        return super().on_deactivate(state)

    def _free(self) -> None:
        """Release everything configure and activate made (idempotent; also at process exit)."""
        self._running.release()
        if self.controller is not None:
            controller, self.controller = self.controller, None
            if self.executor is not None:
                self.executor.remove_node(controller)
            controller.destroy_node()
        self.stop_inner_loop()
        self._configured.release()
        self.coarse = None

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Free the plant, its topics and (inner loop) the fine_controller of this process."""
        self._free()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """From any primary state: stop stepping, free."""
        self._free()
        return TransitionCallbackReturn.SUCCESS

    # -- shared -----------------------------------------------------------------------------------
    def _publish_sample(self, t_ns: int) -> None:
        pose = self.sim.output()
        if self.coarse is not None:
            pose = self._dual_stage_pose(pose)
        readings = scales_from_pose(pose)
        self._scales_pub.publish(scales_msg(readings, t_ns))
        if self.coarse is not None:
            state = JointState()
            state.header.stamp = ns_to_stamp(t_ns)
            state.name = ['coarse_1', 'coarse_2', 'coarse_3']
            state.position = [float(v) for v in self.coarse.encoder_m()]
            state.velocity = [float(v) for v in self.coarse.velocity_m_s()]
            self._coarse_pub.publish(state)

    # -- coarse axes ------------------------------------------------------------------------------
    def _setup_coarse(self, nonideal: bool, stall_leg: int, stall_after_s: float) -> None:
        from micro_platform_control.coarse import CoarseStage, load_coarse_parameters
        from micro_platform_control.dual_stage import actuator_mixing
        from micro_platform_control.kinematics import Geometry

        axis, _ = load_coarse_parameters(nonideal=nonideal)
        self._geo = Geometry()
        nominal = self._geo.nominal_coarse()
        self.coarse = CoarseStage(self.dt_s, axis, initial_m=nominal)
        self._mixing = actuator_mixing(self._geo, self.sim.params)
        self._coarse_cmd = (nominal.copy(), np.zeros(3))
        self._stall = (stall_leg - 1, int(round(stall_after_s / self.dt_s))) if stall_leg else None
        self.coarse_invalid = 0
        self._coarse_pub = self._configured(
            self.create_publisher(JointState, 'coarse/state', CONTROL_PUB_QOS)
        )
        self._configured(
            self.create_subscription(
                CoarseCommand, 'coarse/position_cmd', self._on_coarse_command, CONTROL_QOS
            )
        )

    def _dual_stage_pose(self, measured: np.ndarray) -> np.ndarray:
        """FK(M X_f, Y_c) plus the realisation of the configured noise/quantisation of this
        sample."""
        from micro_platform_control.kinematics import forward_closed_form

        true_pose = forward_closed_form(
            self._mixing @ self.sim.state[0::2], self.coarse.leg_m(), self._geo
        )
        return true_pose + (measured - self.sim.true_output())

    def _on_coarse_command(self, msg: CoarseCommand) -> None:
        pos = np.asarray(msg.position, dtype=float)
        vel = np.asarray(msg.velocity, dtype=float)
        if (
            pos.shape != (3,)
            or vel.shape != (3,)
            or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)))
        ):
            self.coarse_invalid += 1
            self.get_logger().warning(
                'coarse/position_cmd with non-finite values rejected; holding the last one',
                throttle_duration_sec=1.0,
            )
            return
        if (
            self.mode == 'lockstep'
        ):  # the answer to sample k (as for the voltages): older ones are not
            stamp_ns = stamp_to_ns(msg.header.stamp)
            if not self.started or self.done or stamp_ns != self.k * self.dt_ns:
                return
            self._coarse_cmd = (pos, vel)
            self._coarse_ready = True
            self._try_advance_lockstep()
            return
        self._coarse_cmd = (pos, vel)

    def _advance_plant(self) -> None:
        """One sample of the fine plant (and the coarse axes, when simulated)."""
        self.sim.advance(self.command)
        if self.coarse is not None:
            if self._stall is not None and self.k + 1 >= self._stall[1]:
                self.coarse.stall(self._stall[0])
            self.coarse.advance(*self._coarse_cmd)

    def _on_command(self, msg: VoltageCommand) -> None:
        now = time.monotonic()
        self.answers += 1
        try:
            stamp_ns, volts = volts_from_msg(msg)
        except InvalidInputError as exc:
            self.invalid += 1
            self.get_logger().warning(
                f'command rejected, holding the last one: {exc}', throttle_duration_sec=1.0
            )
            return
        if self.mode == 'realtime':
            self._latency.add((self.get_clock().now().nanoseconds - stamp_ns) * 1e-9)
            self.command = volts
            self._last_cmd_at = now
            self._ticks_without_command = 0
            if self.holding:
                self.holding = False
                self.get_logger().info('commands resumed')
            return
        if not self.started or self.done:
            return
        expected = self.k * self.dt_ns
        if stamp_ns < expected:
            self.late += (
                1  # the answer to an earlier sample (held already, or a repeat): not this one
            )
            return
        if stamp_ns > expected:
            self.invalid += 1
            self.get_logger().warning(
                f'command stamped {stamp_ns} ns answers no sample yet (sample {self.k} is '
                f'at {expected} ns); dropped',
                throttle_duration_sec=1.0,
            )
            return
        self.command = volts
        self._last_cmd_at = now
        self.answered = True
        self._volts_ready = True
        self._try_advance_lockstep()

    def _try_advance_lockstep(self) -> None:
        """Advance once sample k has its voltage answer and, with coarse axes, its coarse answer
        too."""
        if self._volts_ready and (self.coarse is None or self._coarse_ready):
            self._advance_lockstep()

    # -- realtime, inner loop ---------------------------------------------------------------------
    def _build_controller(self) -> Any:
        """Inner-loop mode: the fine_controller node of this process, configured (its laws
        designed) and spun by this node's executor; its activation starts the loop (ControllerError
        if it cannot configure)."""
        from micro_platform_control.nodes.fine_controller import FineController

        controller = FineController(
            inner_loop=self.host,
            namespace=self.get_namespace(),
            use_global_arguments=False,
            parameter_overrides=controller_overrides(self),
        )
        if controller.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            problem = controller.configure_problem
            controller.destroy_node()
            raise ControllerError(f'fine_controller of the inner loop: {problem}')
        if self.executor is not None:
            self.executor.add_node(controller)
        return controller

    def _inner_loop_watch(self) -> None:
        host = self.host
        if host is None or host.loop is None or self.done:
            return
        self.k = int(host.timing()['samples'])
        if host.loop.error or not host.loop.alive:
            self.get_logger().error(f'inner loop ended: {host.loop.error or "process exited"}')
            self.exit_code = 3
            self._finish()
        elif self.n_samples is not None and self.k >= self.n_samples:
            self._finish()

    def release(self) -> None:
        """The process is ending: stop the loop, free the companion and the topics."""
        self._free()

    def stop_inner_loop(self) -> None:
        """Stop the loop process (the node is ending)."""
        if self.host is not None:
            self.host.stop()
            self.host = None

    # -- realtime ---------------------------------------------------------------------------------
    def _realtime_tick(self) -> None:
        if self.done:
            return
        now = time.monotonic()
        if self._last_tick is not None:
            period = now - self._last_tick
            self._tick_period.add(period)
            if period > 1.5 * self.dt_s:
                self.missed += int(round(period / self.dt_s)) - 1
        self._last_tick = now
        if self.k >= 1 and self.answers == self._answers_at_tick:
            self.missed_answers += 1
        self._answers_at_tick = self.answers
        self._publish_sample(self.get_clock().now().nanoseconds)
        ref = self._last_cmd_at if self._last_cmd_at is not None else self._t0
        if now - ref > self.command_timeout_s and not self.holding:
            self.holding = True
            self.timeouts += 1
            self.get_logger().warning(
                f'no command for {self.command_timeout_s:g} s: holding '
                f'{np.round(self.command, 4).tolist()} V'
            )
        self._advance_plant()
        self.k += 1
        if self.n_samples is not None and self.k >= self.n_samples:
            self._finish()

    # -- lockstep ---------------------------------------------------------------------------------
    def graph_ready(self) -> tuple[bool, str]:
        """Whether the lockstep run may start, and what it still waits for."""
        for topic, n in self.wait_subscribers:
            have = (
                self._scales_pub.get_subscription_count()
                if topic == 'scales'
                else self.count_subscribers(topic)
            )
            if have < n:
                return False, f'{n} subscriber(s) on {topic} (have {have})'
        for topic, n in self.wait_publishers:
            have = (
                self._cmd_sub.get_publisher_count()
                if topic == 'fine/voltage_cmd'
                else self.count_publishers(topic)
            )
            if have < n:
                return False, f'{n} publisher(s) on {topic} (have {have})'
        return True, ''

    def _publish_lockstep_sample(self) -> None:
        t_ns = self.k * self.dt_ns
        assert self._clock_pub is not None  # lockstep has a /clock publisher
        if (
            self.coarse is not None or self.k % LOCKSTEP_CLOCK_EVERY == 0
        ):  # the coordinator stamps by the clock
            self._clock_pub.publish(ClockMsg(clock=ns_to_stamp(t_ns)))
        self._sent_at = time.monotonic()
        self._publish_sample(t_ns)

    def _lockstep_watch(self) -> None:
        if self.done:
            return
        now = time.monotonic()
        if not self.started:
            ready, waiting_for = self.graph_ready()
            if ready:
                self.started = True
                self._run_start = time.monotonic()
                self.get_logger().info('graph connected: lockstep run starts')
                self._publish_lockstep_sample()
            elif now - self._t0 > self.start_timeout_s:
                self.get_logger().error(
                    f'lockstep: graph not connected after {self.start_timeout_s:g} s '
                    f'(waiting for {waiting_for}); exiting'
                )
                self.exit_code = 3
                self._finish()
            return
        if (
            not self.answered
        ):  # sample 0 not answered yet: the loop is not closed; re-send it, do not time out
            if now - self._sent_at > self.start_resend_s:
                if now - (self._run_start or now) > self.start_timeout_s:
                    self.get_logger().error(
                        f'lockstep: no answer to sample 0 within {self.start_timeout_s:g} s; '
                        'exiting'
                    )
                    self.exit_code = 3
                    self._finish()
                    return
                self.resends += 1
                self.get_logger().info('no answer to sample 0 yet: sending it again')
                self._publish_lockstep_sample()
            return
        waited = now - self._sent_at
        if waited > self.lockstep_abort_s:
            self.get_logger().error(
                f'lockstep: sample {self.k} got no {self._missing_answers()} within '
                f'{self.lockstep_abort_s:g} s (lockstep_abort_s): is that node alive? exiting'
            )
            self.exit_code = 3
            self._finish()
        elif waited > self.command_timeout_s and not self.waiting_for:
            self.timeouts += 1
            self.waiting_for = self._missing_answers()
            self.get_logger().warning(
                f'lockstep: sample {self.k} has no {self.waiting_for} after '
                f'{self.command_timeout_s:g} s: still waiting (the run exits after '
                f'lockstep_abort_s = {self.lockstep_abort_s:g} s)'
            )

    def _missing_answers(self) -> str:
        """The answers sample k still lacks, by topic (``'fine/voltage_cmd and
        coarse/position_cmd'``)."""
        missing = [] if self._volts_ready else ['fine/voltage_cmd']
        if self.coarse is not None and not self._coarse_ready:
            missing.append('coarse/position_cmd')
        return ' and '.join(missing) or 'answer'

    def _advance_lockstep(self) -> None:
        if self.waiting_for:
            self.get_logger().info(f'lockstep: sample {self.k} answered; going on')
        self.waiting_for = ''
        self._volts_ready = False
        self._coarse_ready = False
        self._advance_plant()
        self.k += 1
        if self.n_samples is not None and self.k >= self.n_samples:
            assert self._clock_pub is not None  # lockstep has a /clock publisher
            self._clock_pub.publish(ClockMsg(clock=ns_to_stamp(self.k * self.dt_ns)))
            self._finish()
            return
        self._publish_lockstep_sample()

    # -- end and diagnostics ----------------------------------------------------------------------
    def _finish(self) -> None:
        self.done = True
        self._run_end = time.monotonic()
        self._publish_diagnostics()
        self.get_logger().info(
            f'run finished after {self.k} samples ({self.timeouts} timeouts, '
            f'{self.late} late, {self.invalid} invalid commands)'
        )

    def flush_reports(self, *, timeout_s: float) -> None:
        """Wait (bounded) until the reliable outputs were acknowledged by every subscriber."""
        from rclpy.duration import Duration

        pubs = (self._diag_pub,) if self.inner else (self._diag_pub, self._scales_pub)
        for pub in pubs:
            pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))

    def _publish_diagnostics(self) -> None:
        if self.holding:
            level, text = diag.WARN, 'no command: holding the last one'
        elif self.waiting_for and not self.done:
            level, text = diag.WARN, f'sample {self.k} waits for {self.waiting_for}'
        elif not self.started:
            level, text = diag.STALE, 'waiting for the graph'
        else:
            level, text = diag.OK, f'{self.mode} running' if not self.done else 'finished'
        period = self._tick_period.summary()
        values = {
            'clock_mode': self.mode,
            'samples': self.k,
            'sim_time_s': self.k * self.dt_s,
            'commands_received': self.answers,
            'command_timeouts': self.timeouts,
            'late_commands': self.late,
            'start_resends': self.resends,
            'invalid_commands': self.invalid,
            'missed_ticks': self.missed,
            'holding': str(self.holding).lower(),
            'waiting_for': self.waiting_for,
            'tick_period_p50_s': period['p50'],
            'tick_period_p99_s': period['p99'],
            'tick_period_max_s': period['max'],
            'answer_latency_p50_s': self._latency.summary()['p50'],
            'answer_latency_p99_s': self._latency.summary()['p99'],
            'answer_latency_max_s': self._latency.summary()['max'],
            'answers_timed': self._latency.count,
            'missed_answers': self.missed_answers,
            'wall_run_s': ((self._run_end or time.monotonic()) - self._run_start)
            if self._run_start
            else 0.0,
            'command_v': '[' + ', '.join(f'{v:.6f}' for v in self.command) + ']',
            'finished': str(self.done).lower(),
        }
        st = diag.status(self.get_fully_qualified_name(), level, text, values)
        stamp = (
            ns_to_stamp(self.k * self.dt_ns)
            if self.mode == 'lockstep'
            else self.get_clock().now().to_msg()
        )
        self._diag_pub.publish(diag.array(stamp, [st]))


def _hysteresis() -> Any:
    from micro_platform_control.simulation import BoucWenHysteresis

    return BoucWenHysteresis()


def _finish(node: PlantSimulatorNode) -> int:
    node.stop_inner_loop()
    if node.done:  # let the final report (and the last /clock) reach the recorder before exiting
        node.flush_reports(timeout_s=1.0)
    return int(getattr(node, 'exit_code', 0))


def main(args: list[str] | None = None) -> int:
    """Run until the simulated duration is over (lockstep) or Ctrl-C; exit 2 with one line on a bad
    parameter."""
    return run_node(
        PlantSimulatorNode,
        name='plant_simulator',
        args=args,
        until_done=True,
        after_spin=_finish,
        before_destroy=PlantSimulatorNode.release,
    )


if __name__ == '__main__':
    raise SystemExit(main())
