"""fine_controller node: one voltage command per measured pose sample (SPEC sections 3, 4, 7).

A lifecycle node (:mod:`micro_platform_control.nodes.lifecycle`; the launchers drive its
transitions):

* ``configure`` reads and checks the parameters and designs the laws. A bad value (voltage limits,
  ``design.*``, ``gains_file``, an unknown ``controller``) or an active law that is unstable at
  ``rate_hz`` fails the transition with one log line ``configure failed: <reason naming the
  value>``; the node stays unconfigured and the process keeps running.
* ``activate`` subscribes ``pose_cmd``, ``move/reference``, ``coarse/state`` and ``pose`` and opens
  the voltage output behind the start gate (below); in inner-loop mode it hands the laws to the
  host, whose loop starts.
* ``deactivate`` stops answering: the inputs and the ``fine/voltage_cmd`` writer are destroyed (the
  queue of references stays; the actuator's watchdog takes the output to the safe voltage); in
  inner-loop mode the loop stops and parks the output. ``activate`` again resumes (a
  transient-local schedule is delivered again).
* ``cleanup`` frees the laws; ``shutdown`` does both.

Wiring only; the control law is :class:`~micro_platform_control.control.runtime.RuntimeController`
with the laws of :func:`~micro_platform_control.control.laws.design_laws`.

* ``pose`` (PoseStamped, the measurement) triggers one step: the reference in force at the sample's
  stamp, then ``ctl.step(reference, measurement)``, published at once on ``fine/voltage_cmd``
  (VoltageCommand whose ``header.stamp`` is the sample's stamp, so the receiver knows which sample
  it answers). Exactly one command answers each pose sample, also when the sample is invalid: a
  non-finite pose is answered with ``ctl.hold()`` (last applied volts, no integration) and counted.
  A sample with the stamp of the last one answered (a re-sent sample) is answered again with the
  same volts and the law does not step (counted as ``repeated_samples``). An older stamp is stepped
  like any sample: the hardware bridge's host-side stamp estimate may go back by a fraction of a
  period while the data are new.
* Start gate ``start_after_commands`` (default 0): the node creates its ``fine/voltage_cmd``
  publisher, and so answers samples, only once it holds that many pose commands (accepted or
  rejected). The launcher sets it to the schedule's length in lockstep: the simulator starts when
  it sees that publisher, so the run starts with the schedule in place whoever else listens on
  ``pose_cmd``. ``start_voltage_readers`` (default 0): the first answer waits until that many
  readers matched the new publisher (simulator and recorder), so the recorder misses no command; a
  sample that arrives earlier is answered then.
* ``pose_cmd`` (PoseStamped, absolute target) goes into a queue ordered by stamp; a command applies
  from the first pose sample whose stamp is >= its ``header.stamp`` (one stamped in the past, e.g.
  0, applies at the next sample). Non-finite fields, a foreign frame and targets outside the fine
  stroke (:class:`~micro_platform_control.nodes.stroke.FineStroke`) are rejected with a warning;
  the queue is unchanged. The input is bounded (:data:`POSE_CMD_LIMITS`,
  :class:`~micro_platform_control.command_queue.PoseCommandQueue`): beyond a burst of 4096, at most
  1000 commands per second are taken, at most 4096 wait in the queue, a stamp more than an hour
  ahead of the newest sample is refused; refusals are counted by reason in diagnostics, the warning
  is logged at most once per second per kind (rate, full, future, frame, value, stroke; with the
  number folded in) and diagnostics published because of commands at most every 0.1 s; the cheap
  checks (rate, horizon, capacity) come before any parsing. Memory and the work per command are
  bounded; the middleware's own cost of receiving a flood is not (see docs/security.md).
* Dual stage (docs/dual_stage.md): ``move/reference`` (PoseStamped, one per sample from the
  coordinator during a ``move_to`` goal) goes into the same bounded queue (its capacity, not its
  rate limit: one per sample is the design), quietly. Once ``coarse/state`` reports the coarse
  axes, reference and measurement reach the law mapped into fine actuator space with the newest
  coarse positions, ``z = J_f0 inverse_fine(p, Y_c)``
  (:func:`~micro_platform_control.dual_stage.fine_coordinates`: the law sees the nominal plant at
  every coarse pose), and the fine-stroke check applies to ``z``. On the simulated clock
  (lockstep), once references come, a pose sample is answered only with the reference stamped for
  it: a pose that arrives before its reference (another DDS connection) waits for it, at most
  :data:`REFERENCE_WAIT_S` of wall time (then it is answered with the newest one, counted in
  ``move_reference_late``).
* Stale pose: no sample for ``stale_timeout_s`` of steady (wall) time after the first one -> the
  output is held (nothing is published or integrated; the actuator keeps the last command) and
  ``/diagnostics`` reports it (WARN) until samples resume. Before the first sample the status is
  STALE ("waiting").
* Parameters: the table :data:`~micro_platform_control.params.tables.FINE_CONTROLLER` (declared
  with its descriptors; every set is validated by the table, then the law is checked: a reason on
  rejection, nothing changed; the start-up values are checked by ``configure``): ``controller``
  (pid | h2 | hinf of the paper, fast | robust | *_mimo, <law>_tuned from ``gains_file``;
  switchable at run time, bumpless; a law unstable at ``rate_hz`` is refused), ``rate_hz``,
  ``voltage_min``, ``voltage_max``, ``voltage_bias`` and the design options ``design.<option>``
  (typed nested parameters: ``design.tau_c_s``, ``design.integral_rule``,
  ``design.ff_delay_samples``, ...; built into a
  :class:`~micro_platform_control.control.design_options.DesignOptions` for ``design_laws``), all
  read-only after start except ``controller`` and ``stale_timeout_s``.
* ``gains_file`` (read-only, default ''): a gains file of ``micro-platform autotune``
  (:mod:`~micro_platform_control.control.gains_file`); its laws are added beside the designed ones
  under their file names suffixed ``_tuned`` (``robust`` -> ``robust_tuned``), so ``controller``
  can switch to them (bumpless, like any law). A file that cannot be loaded, or a law discretised
  for another loop rate than ``rate_hz``, fails the configure transition with a message naming the
  file and the problem.
* Inner-loop mode (real time, SPEC section 8): built with ``inner_loop=`` an
  :class:`~micro_platform_control.nodes.inner_loop_host.InnerLoopHost` (the I/O node of the same
  process), the node keeps everything it owns (the law set, ``controller`` with its checks and
  bumpless switching, gains files, pose_cmd validation) but does not run the loop: it hands its
  laws to the host, which runs them in the inner loop beside the I/O; accepted pose commands go to
  the host with their stamps, a switch of ``controller`` is forwarded to it. It neither subscribes
  ``pose`` nor publishes ``fine/voltage_cmd`` (the host publishes the loop's volts as telemetry).
* ``/diagnostics`` every ``diagnostics_period_s``: active law, loop period (between pose arrivals,
  steady clock) and latency (sample stamp -> command publish, graph clock) p50/p99/max, saturation
  count, rejected samples and commands, stale state.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from micro_platform_interfaces.msg import VoltageCommand

from micro_platform_control.command_queue import EventThrottle, PoseCommandQueue, QueueLimits
from micro_platform_control.control.design_options import DesignOptions
from micro_platform_control.control.gains_file import load_laws
from micro_platform_control.control.laws import delay_mismatch, design_laws
from micro_platform_control.control.robustness import nominal_loop_radius
from micro_platform_control.control.runtime import DiscreteLaw, RuntimeController
from micro_platform_control.dual_stage import fine_coordinates
from micro_platform_control.errors import (
    ControllerError,
    InvalidInputError,
    KinematicsError,
    MicroPlatformError,
)
from micro_platform_control.nodes import diagnostics as diag
from micro_platform_control.nodes.conversions import (
    COMMAND_SUB_QOS,
    CONTROL_PUB_QOS,
    CONTROL_QOS,
    DIAGNOSTICS_QOS,
    FRAME_BASE,
    NAMESPACE,
    pose_from_msg,
    stamp_to_ns,
    voltage_msg,
)
from micro_platform_control.nodes.lifecycle import (
    CONFIGURE_ERRORS,
    Owned,
    configure_failed,
    refuse_unavailable_transitions,
)
from micro_platform_control.nodes.parameters import (
    declare_parameters,
    install_validation,
    validated_values,
)
from micro_platform_control.nodes.runner import run_node
from micro_platform_control.nodes.stroke import FineStroke
from micro_platform_control.params.tables import FINE_CONTROLLER
from micro_platform_control.realtime.timing import LOOP_DELAY_SAMPLES

__all__ = ['FineController', 'main', 'LAW_NAMES', 'tuned_laws', 'unstable_laws']

#: Bounds of the pose_cmd input: 4096 queued at most (a schedule fits), 4096 at once, 1000 per
#: second sustained, stamps at most one hour ahead of the newest sample.
POSE_CMD_LIMITS = QueueLimits(capacity=4096, rate_hz=1000.0, burst=4096, max_future_s=3600.0)
_QUEUE_REFUSALS = {
    'rate': f'more than {POSE_CMD_LIMITS.rate_hz:g} commands per second (burst '
    f'{POSE_CMD_LIMITS.burst}); dropped',
    'full': f'{POSE_CMD_LIMITS.capacity} commands already queued; dropped',
    'future': f'stamp more than {POSE_CMD_LIMITS.max_future_s:g} s after the newest pose sample; '
    'dropped',
}

#: Longest wall-time wait of a pose sample for the move/reference stamped for it (lockstep), s.
#: The lockstep plant waits for the coordinator's coarse answer anyway, so this only guards
#: against a coordinator that stopped sending references; at 0.2 s a 50-move simulator run on a
#: loaded 2-core machine (load ~27) answered 2 samples with the reference one sample old (25 um
#: behind at 25 mm/s); 2 s is the HIL graph's wall-time limit too.
REFERENCE_WAIT_S = 2.0
#: The paper's laws (SPEC section 4); the ``controller`` parameter accepts every law the node has
#: built.
LAW_NAMES: tuple[str, ...] = ('pid', 'h2', 'hinf')


def unstable_laws(laws: dict) -> dict[str, str]:
    """Laws whose sampled loop on the nominal plant is unstable, with the reason to report."""
    out = {}
    for name, law in laws.items():
        radius = nominal_loop_radius(law)
        if radius >= 1.0:
            out[name] = (
                f'controller {name!r} is unstable at {1.0 / law.dt_s:g} Hz on the nominal plant '
                '(sampled '
                f'loop spectral radius {radius:.3f}); choose another law or a higher rate_hz'
            )
    return out


class FineController(LifecycleNode):
    """The fine-stage controller node (module docstring)."""

    def __init__(self, *, inner_loop: Any = None, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__('fine_controller', **kwargs)
        self._inner = inner_loop
        declare_parameters(
            self, FINE_CONTROLLER, check=False
        )  # start-up values: checked by configure
        refuse_unavailable_transitions(self)
        self._ctl: RuntimeController | None = None  # the law set: built by on_configure
        self._unstable: dict[str, str] = {}
        self._design_options = DesignOptions()  # the configured laws' options (configure)
        self.configure_problem = ''
        self._configured = Owned(self)  # entities of the inactive state (diagnostics)
        self._running = Owned(self)  # entities of the active state (inputs, output, timers)
        self._pub: Any = None  # created by _open_gate once active and the start gate is open
        self._pose_sub: Any = None
        self._stale_timer: Any = None
        install_validation(self, FINE_CONTROLLER, check=self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    # -- lifecycle --------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Check the parameters and design the laws; a refused value or law is a FAILED
        transition."""
        try:
            self._configure()
        except CONFIGURE_ERRORS as exc:
            self._ctl = None
            return configure_failed(self, exc)
        self._diag_pub = self._configured(
            self.create_publisher(diag.DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        )
        ctl = self._ctl
        assert ctl is not None  # built by _configure
        self.get_logger().info(
            f'fine_controller configured: law {ctl.active} at {self._rate_hz:g} Hz, '
            f'{ctl.voltage_min:g}..{ctl.voltage_max:g} V around {ctl.voltage_bias:g} V'
        )
        return TransitionCallbackReturn.SUCCESS

    def _configure(self) -> None:
        values = validated_values(
            self, FINE_CONTROLLER
        )  # the table's checks, voltage limits included
        gp = self.get_parameter
        self._rate_hz = float(gp('rate_hz').value)
        vmin, vmax, vbias = (
            float(gp(n).value) for n in ('voltage_min', 'voltage_max', 'voltage_bias')
        )
        self._design_options = DesignOptions.from_parameters(values)
        laws = design_laws(loop_rate_hz=self._rate_hz, **self._design_options.as_kwargs())
        # a law whose sampled loop is unstable on the nominal plant at this rate (the paper's PID
        # below 2 kHz) is never made active: refused at configure and as a switch target, with the
        # reason (gains-file laws included: the same gate for every law)
        laws.update(tuned_laws(str(gp('gains_file').value), rate_hz=self._rate_hz))
        unstable = unstable_laws(laws)
        active = str(gp('controller').value)
        if active not in laws:
            raise InvalidInputError(f'controller must be one of {sorted(laws)}, got {active!r}')
        if active in unstable:
            raise InvalidInputError(unstable[active])
        self._unstable = unstable
        self._laws = laws
        self._ctl = RuntimeController(
            laws, active=active, voltage_bias=vbias, voltage_min=vmin, voltage_max=vmax
        )
        self._laws_info = {
            name: dict(getattr(law, 'info', {}) or {}) for name, law in laws.items()
        }
        self._stroke = FineStroke.nominal(voltage_bias=vbias, voltage_min=vmin, voltage_max=vmax)
        self._reference = np.zeros(3)  # the nominal pose until the first command applies
        # pose_cmd in bounded time and space: rate limit, bounded stamp-ordered queue, throttled
        # reports
        self._queue: PoseCommandQueue[np.ndarray] = PoseCommandQueue(POSE_CMD_LIMITS)
        self._cmd_log: dict[
            str, EventThrottle
        ] = {}  # one throttle per kind of refusal (at most 6 kinds)
        self._cmd_diag = EventThrottle(0.1)
        # statistics over one diagnostics period (at least 2000 samples, at most 65536)
        window = int(
            min(65536, max(2000, self._rate_hz * float(gp('diagnostics_period_s').value) * 1.05))
        )
        self._period = diag.WindowStats(window)
        self._latency = diag.WindowStats(window)
        self._last_arrival: float | None = None
        self._stale = False
        self._samples = 0
        self._published = 0
        self._held_invalid = 0
        self._cmd_accepted = 0
        self._cmd_rejected = 0
        self._switches = 0
        self._repeated = 0
        self._ref_stamp_ns: int | None = None  # newest move/reference stamp (lockstep pairing)
        self._awaiting_ref: tuple[PoseStamped, float] | None = None
        self._ref_late = 0
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._last_stamp_ns: int | None = None
        self._last_volts: np.ndarray | None = None
        self._start_after = int(gp('start_after_commands').value)
        self._start_readers = int(gp('start_voltage_readers').value)
        self._deferred: PoseStamped | None = (
            None  # a sample that came before every voltage reader matched
        )
        self._last_problem = ''
        self._coarse: np.ndarray | None = None

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start answering: the inputs, the voltage output (behind the start gate) and the
        timers."""
        ctl = self._ctl
        assert ctl is not None  # configured
        if self._inner is not None:
            # the loop runs before the pose_cmd reader exists: an experiment that waits for this
            # reader stamps its schedule on a running loop
            try:
                self._inner.attach(
                    laws=self._laws,
                    active=ctl.active,
                    voltage_bias=ctl.voltage_bias,
                    voltage_min=ctl.voltage_min,
                    voltage_max=ctl.voltage_max,
                )
            except MicroPlatformError as exc:
                self.configure_problem = str(exc)
                self.get_logger().error(f'activate failed: {exc}')
                return TransitionCallbackReturn.FAILURE
        own = self._running
        # pose_cmd first: a command already in the reader is taken before a pose sample of the same
        # wait
        own(self.create_subscription(PoseStamped, 'pose_cmd', self._on_pose_cmd, COMMAND_SUB_QOS))
        # dual stage (docs/dual_stage.md): the coordinator's reference, and the coarse axes for the
        # scheduling map
        own(
            self.create_subscription(
                PoseStamped, 'move/reference', self._on_move_reference, COMMAND_SUB_QOS
            )
        )
        own(
            self.create_subscription(
                JointState, 'coarse/state', self._on_coarse_state, CONTROL_QOS
            )
        )
        if self._inner is None:
            self._pose_sub = own(
                self.create_subscription(PoseStamped, 'pose', self._on_pose, CONTROL_QOS)
            )
            self._open_gate()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        own(self.create_timer(0.005, self._answer_deferred, clock=steady))
        own(self.create_timer(0.005, self._answer_without_reference, clock=steady))
        self._stale_timer = own(
            self.create_timer(self._stale_timeout_s() / 4.0, self._check_stale, clock=steady)
        )
        own(
            self.create_timer(
                float(self.get_parameter('diagnostics_period_s').value),
                self._publish_diagnostics,
                clock=steady,
            )
        )
        self._last_arrival = (
            None  # stale supervision restarts with the first sample of this activation
        )
        self.get_logger().info(
            f'fine_controller active: law {ctl.active}'
            + (' (in the inner loop of this process)' if self._inner is not None else '')
        )
        self._warn_on_delay_mismatch(ctl.active)
        return super().on_activate(state)

    def _warn_on_delay_mismatch(self, law: str) -> None:
        """In the inner loop every law sees one sample of computation delay: say so when ``law``
        is designed for another (the paper's zero-delay laws lose their margins there)."""
        if self._inner is None:
            return
        reason = delay_mismatch(
            law, self._design_options.as_kwargs(), delay_samples=LOOP_DELAY_SAMPLES
        )
        if reason is not None:
            self.get_logger().warning(f'{reason} (it runs, with less margin than designed)')

    def _stop_running(self) -> None:
        """Destroy the active state's inputs, output and timers; the inner loop (if hosted) stops
        and parks."""
        self._running.release()
        self._pub = self._pose_sub = self._stale_timer = None
        self._deferred = None
        if self._inner is not None:
            self._inner.stop()

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop answering: no voltage output, no inputs (the actuator's watchdog takes it to the
        safe voltage)."""
        self._stop_running()
        if self._ctl is not None:
            self._publish_diagnostics()
        self.get_logger().info('fine_controller inactive: not answering pose samples')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Free the laws and the diagnostics output."""
        self._configured.release()
        self._ctl = None
        self._unstable = {}
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """From any primary state: stop, then free."""
        self._stop_running()
        return self.on_cleanup(state)

    # -- parameters -------------------------------------------------------------------------------
    def _stale_timeout_s(self) -> float:
        return float(self.get_parameter('stale_timeout_s').value)

    def _check_parameters(self, changed: Mapping[str, Any], complete: Mapping[str, Any]) -> str:
        """The node's rule after the table's: ``controller`` names a built law that is stable at
        rate_hz (unconfigured: checked by the next configure)."""
        law = changed.get('controller')
        if law is None or self._ctl is None:
            return ''
        if law not in self._ctl.laws:
            return (
                f'parameter controller must be one of the laws built {sorted(self._ctl.laws)}, '
                f'got {law!r}; '
                f'the active law stays {self._ctl.active}'
            )
        if law in self._unstable:
            return f'{self._unstable[law]}; the active law stays {self._ctl.active}'
        return ''

    def _apply_parameters(self, params: list[Parameter]) -> None:
        for p in params:
            if p.name == 'controller' and self._ctl is not None and p.value != self._ctl.active:
                old = self._ctl.active
                self._ctl.switch(p.value)
                if self._inner is not None:
                    self._inner.switch(p.value)
                self._switches += 1
                self.get_logger().info(f'control law switched {old} -> {p.value} (bumpless)')
                self._warn_on_delay_mismatch(p.value)
            elif p.name == 'stale_timeout_s' and self._stale_timer is not None:
                self._stale_timer.timer_period_ns = int(p.value / 4.0 * 1e9)

    # -- commands ---------------------------------------------------------------------------------
    def _on_pose_cmd(self, msg: PoseStamped) -> None:
        now = time.monotonic()
        stamp_ns = stamp_to_ns(msg.header.stamp)
        refused = ''
        try:
            refused = self._queue.admit(
                stamp_ns=stamp_ns, now_s=now
            )  # cheap checks first: a flood costs little
            if refused:
                raise InvalidInputError(_QUEUE_REFUSALS[refused])
            if msg.header.frame_id not in ('', FRAME_BASE):
                raise InvalidInputError(
                    f'pose_cmd frame_id must be {FRAME_BASE!r}, got {msg.header.frame_id!r}'
                )
            pose = pose_from_msg(msg.pose, what='pose_cmd.pose')
            problem = self._stroke.violation(self._law_coordinates(pose))
            if problem:
                raise InvalidInputError(problem)
            if (
                self._inner is not None
            ):  # the inner loop holds the stamped references (bridge/simulator)
                self._inner.set_reference_at(stamp_ns, pose)
            else:
                self._queue.push(pose, stamp_ns=stamp_ns)
        except InvalidInputError as exc:
            self._cmd_rejected += 1
            self._last_problem = f'pose_cmd rejected: {exc}'
            text = str(exc)
            kind = refused or (
                'frame' if 'frame_id' in text else 'stroke' if 'stroke' in text else 'value'
            )
            throttle = self._cmd_log.setdefault(kind, EventThrottle(1.0))
            if throttle.ready(now):
                more = (
                    f' ({throttle.folded} more like it in the last second)'
                    if throttle.folded
                    else ''
                )
                self.get_logger().warning(f'pose_cmd rejected: {exc}{more}')
            self._open_gate()
            if self._cmd_diag.ready(now):
                self._publish_diagnostics()
            return
        self._cmd_accepted += 1
        self._open_gate()
        if self._cmd_diag.ready(now):
            self._publish_diagnostics()

    def _on_coarse_state(self, msg: JointState) -> None:
        try:
            order = [list(msg.name).index(n) for n in ('coarse_1', 'coarse_2', 'coarse_3')]
            coarse = np.array([msg.position[i] for i in order], dtype=float)
        except (ValueError, IndexError):
            return
        if np.all(np.isfinite(coarse)):
            self._coarse = coarse

    def _law_coordinates(self, pose: np.ndarray) -> np.ndarray:
        """The pose as the law sees it: itself, or z = J_f0 inverse_fine(pose, Y_c) once the coarse
        axes report."""
        if self._coarse is None:
            return pose
        try:
            return fine_coordinates(pose, self._coarse)
        except KinematicsError as exc:
            raise InvalidInputError(str(exc)) from None

    def _on_move_reference(self, msg: PoseStamped) -> None:
        """The coordinator's reference (one per sample during a move): queued like a pose_cmd,
        quietly."""
        try:
            pose = pose_from_msg(msg.pose, what='move/reference.pose')
            problem = self._stroke.violation(self._law_coordinates(pose))
            if problem:
                raise InvalidInputError(problem)
        except InvalidInputError as exc:
            self._cmd_rejected += 1
            self._last_problem = f'move/reference rejected: {exc}'
            self.get_logger().warning(self._last_problem, throttle_duration_sec=1.0)
            return
        stamp_ns = stamp_to_ns(msg.header.stamp)
        if (
            self._inner is not None
        ):  # the inner loop holds the stamped references (bridge/simulator)
            self._inner.set_reference_at(stamp_ns, pose)
        # one per sample by design: not rate-limited like pose_cmd, but bounded by the queue's
        # capacity
        else:
            self._queue.push(pose, stamp_ns=stamp_ns)
            self._ref_stamp_ns = (
                stamp_ns if self._ref_stamp_ns is None else max(self._ref_stamp_ns, stamp_ns)
            )
            waiting = self._awaiting_ref
            if waiting is not None and stamp_to_ns(waiting[0].header.stamp) <= stamp_ns:
                self._awaiting_ref = None
                self._on_pose(waiting[0])

    def _answer_without_reference(self) -> None:
        """A pose that waited REFERENCE_WAIT_S for its move/reference is answered with the newest
        one."""
        waiting = self._awaiting_ref
        if waiting is not None and time.monotonic() - waiting[1] > REFERENCE_WAIT_S:
            self._awaiting_ref = None
            self._ref_late += 1
            self._on_pose(waiting[0], waited=True)

    def _answer_deferred(self) -> None:
        if (
            self._deferred is not None
            and self._pub is not None
            and self._pub.get_subscription_count() >= self._start_readers
        ):
            msg, self._deferred = self._deferred, None
            self._on_pose(msg)

    def _open_gate(self) -> None:
        """Create the voltage publisher once ``start_after_commands`` pose commands arrived (module
        docstring)."""
        if self._inner is not None:
            return
        if self._pub is None and self._cmd_accepted + self._cmd_rejected >= self._start_after:
            self._pub = self._running(
                self.create_publisher(VoltageCommand, 'fine/voltage_cmd', CONTROL_PUB_QOS)
            )
            if self._start_after:
                self.get_logger().info(f'start gate open: {self._start_after} pose commands held')

    # -- the loop ---------------------------------------------------------------------------------
    def _on_pose(self, msg: PoseStamped, *, waited: bool = False) -> None:
        if (
            self._pub is None
        ):  # start gate closed: the simulator has not started (it waits for the publisher)
            return
        if self._published == 0 and self._pub.get_subscription_count() < self._start_readers:
            self._deferred = (
                msg  # answered once every reader (the recorder too) can take the answer
            )
            return
        t_ns = stamp_to_ns(msg.header.stamp)
        if t_ns == self._last_stamp_ns and self._last_volts is not None:
            self._repeated += 1  # a re-sent sample: the same answer, the law does not step
            self._pub.publish(voltage_msg(self._last_volts, t_ns))
            return
        if (
            not waited
            and self._ref_stamp_ns is not None
            and self._ref_stamp_ns < t_ns
            and self._inner is None
            and self._sim_time
        ):
            self._awaiting_ref = (
                msg,
                time.monotonic(),
            )  # its reference is on the way (module docstring)
            return
        arrival = time.monotonic()
        if self._last_arrival is not None:
            self._period.add(arrival - self._last_arrival)
        self._last_arrival = arrival
        if self._stale:
            self._stale = False
            self.get_logger().info('pose samples resumed')
        self._samples += 1
        due = self._queue.pop_due(t_ns)
        if due is not None:
            self._reference = due
        try:
            measurement = pose_from_msg(msg.pose)
        except InvalidInputError as exc:
            measurement = None
            self._held_invalid += 1
            self._last_problem = f'pose sample held: {exc}'
            self.get_logger().warning(f'pose sample held: {exc}', throttle_duration_sec=1.0)
        if measurement is not None and self._coarse is not None:
            try:  # dual stage: reference and measurement mapped with the same coarse positions
                reference, measurement = (
                    self._law_coordinates(self._reference),
                    self._law_coordinates(measurement),
                )
            except InvalidInputError as exc:
                measurement = None
                self._held_invalid += 1
                self._last_problem = f'pose sample held: {exc}'
        else:
            reference = self._reference
        ctl = self._ctl
        assert ctl is not None  # pose samples come only while active
        volts = ctl.hold() if measurement is None else ctl.step(reference, measurement)
        self._pub.publish(voltage_msg(volts, t_ns))
        self._last_stamp_ns = t_ns
        self._last_volts = np.array(volts, dtype=float)
        self._published += 1
        now_ns = self.get_clock().now().nanoseconds
        self._latency.add((now_ns - t_ns) * 1e-9)

    def _check_stale(self) -> None:
        if self._last_arrival is None or self._stale:
            return
        if (
            time.monotonic() - self._last_arrival > self._stale_timeout_s()
            and self._ctl is not None
        ):
            self._stale = True
            self.get_logger().warning(
                f'pose stale (no sample for {self._stale_timeout_s():g} s): holding '
                f'{np.round(self._ctl.last_output, 4).tolist()} V, not integrating'
            )

    def _publish_diagnostics(self) -> None:
        ctl = self._ctl
        if ctl is None:  # unconfigured: nothing to report (and no /diagnostics writer)
            return
        period, latency = self._period.summary(), self._latency.summary()
        if self._pub is None and self._inner is None and not self._running:
            level, text = diag.STALE, 'inactive: not answering pose samples'
        elif self._inner is not None:
            level, text = diag.OK, f'{ctl.active} runs in the inner loop of this process'
        elif self._last_arrival is None:
            level, text = diag.STALE, 'waiting for the first pose sample'
        elif self._stale:
            level, text = diag.WARN, 'pose stale: output held'
        elif self._last_problem:
            level, text = diag.WARN, self._last_problem
        else:
            level, text = diag.OK, f'running {ctl.active}'
        values = {
            'active_law': ctl.active,
            'rate_hz': self._rate_hz,
            'samples': self._samples,
            'commands_published': self._published,
            'loop_period_p50_s': period['p50'],
            'loop_period_p99_s': period['p99'],
            'loop_period_max_s': period['max'],
            'latency_p50_s': latency['p50'],
            'latency_p99_s': latency['p99'],
            'latency_max_s': latency['max'],
            'saturation_count': int(ctl.saturation_count),
            'rejected_samples': int(ctl.rejected_count) + self._held_invalid,
            'pose_cmd_accepted': self._cmd_accepted,
            'pose_cmd_rejected': self._cmd_rejected,
            'pose_cmd_queued': len(self._queue),
            'move_reference_late': self._ref_late,
            'pose_cmd_rejected_rate': self._queue.rejected['rate'],
            'pose_cmd_rejected_full': self._queue.rejected['full'],
            'pose_cmd_rejected_future': self._queue.rejected['future'],
            'law_switches': self._switches,
            'pose_publishers': self._pose_sub.get_publisher_count()
            if self._pose_sub is not None
            else 0,
            'inner_loop': str(self._inner is not None).lower(),
            'voltage_subscribers': self._pub.get_subscription_count()
            if self._pub is not None
            else 0,
            'repeated_samples': self._repeated,
            'start_gate_open': str(self._pub is not None).lower(),
            'stale': str(self._stale).lower(),
            'last_output_v': json.dumps([float(v) for v in ctl.last_output]),
        }
        self._last_problem = ''
        status = diag.status(self.get_fully_qualified_name(), level, text, values)
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), [status]))


def tuned_laws(path: str, *, rate_hz: float) -> dict[str, DiscreteLaw]:
    """The laws of gains file ``path`` renamed ``<name>_tuned`` (empty for ``path == ''``).

    Raises
    ------
    ControllerError
        The file cannot be loaded (:func:`load_laws` names file and problem), or a law's sample
        time is not ``1 / rate_hz`` (both rates named).
    """
    if not path:
        return {}
    out: dict[str, DiscreteLaw] = {}
    for name, law in load_laws(path).items():
        if not math.isclose(law.dt_s * rate_hz, 1.0, rel_tol=1e-9):
            raise ControllerError(
                f'gains file {path}: law {name!r} is discretised for {1.0 / law.dt_s:g} Hz but '
                f'the node runs at rate_hz {rate_hz:g} Hz; re-run micro-platform autotune with '
                f'--loop-rate-hz {rate_hz:g}'
            )
        tuned = f'{name}_tuned'
        out[tuned] = dataclasses.replace(law, name=tuned)
    return out


def main(args: list[str] | None = None) -> int:
    """Run the node (Jazzy idiom: spin until Ctrl-C or external shutdown)."""
    return run_node(FineController, name='fine_controller', args=args)


if __name__ == '__main__':
    raise SystemExit(main())
