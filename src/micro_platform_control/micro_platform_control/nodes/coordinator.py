"""coordinator node: serves the ``move_to`` action (micro_platform_interfaces/action/MoveTo) for
the dual stage.

Wiring only; the decisions are :class:`micro_platform_control.dual_stage.MoveCoordinator`
(docs/dual_stage.md):

* each ``coarse/state`` sample (JointState ``coarse_1..3``, m, m/s) is one coordinator step with
  the newest ``pose`` and ``fine/voltage_cmd`` (on the simulated clock: with the pose of the same
  sample and the voltages that answered the sample before, as the offline run
  :func:`~micro_platform_control.dual_stage_sim.run_moves` pairs them; the step waits for both
  once they flow, and a coarse sample with the stamp of the one stepped last is answered again
  without a step); it answers every sample with
  ``coarse/position_cmd`` (CoarseCommand stamped with that sample's stamp; before the first goal:
  hold where the axes were first seen) and, once a move runs, first ``move/reference``
  (PoseStamped: the pose the fine stage is asked to hold at the next sample, stamped for it, so
  that the fine controller holds it before that sample's pose arrives);
* a goal is checked first: outside the workspace, not finite, beyond a coarse travel, no
  ``coarse/state`` or no ``pose`` received yet -> **rejected**, the reason logged (``/rosout``)
  and in ``/diagnostics`` (``last_rejection``); an accepted goal is published on ``move_cmd``
  (PoseStamped target, for bags and ``analyze``); a measured pose that the coarse encoders cannot
  reach with any fine stroke aborts the goal (the reason says to check scales and encoders);
* a new goal while one runs **preempts** it: the old one ends aborted ("preempted by a new goal")
  and the new plan starts from the running set-points; **cancel** freezes the coarse set-points at
  the encoders and sends the fine stage back to mid-stroke (goal canceled); a **stalled** coarse
  axis aborts the goal with the reason and leaves the same safe state;
* feedback every 50 ms: error (target - pose), fine stroke used, stage (planning, coarse,
  settling);
* ``schedule_moves`` > 0 (``micro-platform run --experiment moves``): the node runs that many
  seeded random moves itself (:func:`~micro_platform_control.dual_stage_sim.move_schedule`, seed
  ``schedule_seed``), move i at its scheduled time counted in coarse/state samples from the first
  one, each published on ``move_cmd``.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState

from micro_platform_interfaces.action import MoveTo
from micro_platform_interfaces.msg import CoarseCommand, VoltageCommand

from micro_platform_control import kinematics as kin
from micro_platform_control.coarse import load_coarse_parameters
from micro_platform_control.dual_stage import CoordinatorSettings, MoveCoordinator
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.nodes import diagnostics as diag
from micro_platform_control.nodes.conversions import (
    COMMAND_QOS,
    CONTROL_PUB_QOS,
    CONTROL_QOS,
    DIAGNOSTICS_QOS,
    NAMESPACE,
    pose_from_msg,
    pose_stamped,
    stamp_to_ns,
    volts_from_msg,
)
from micro_platform_control.nodes.parameters import declare_parameters
from micro_platform_control.nodes.runner import run_node
from micro_platform_control.params.tables import COORDINATOR

__all__ = ['CoordinatorNode', 'main', 'COARSE_NAMES']

#: JointState names of the coarse axes.
COARSE_NAMES: tuple[str, str, str] = ('coarse_1', 'coarse_2', 'coarse_3')
_FEEDBACK_PERIOD_S = 0.05
_STAGE_NAMES = {
    'planning': 'planning',
    'coarse': 'coarse',
    'settling': 'settling',
    'offload': 'settling',
    'done': 'settling',
    'aborted': 'settling',
    'idle': 'planning',
}


class CoordinatorNode(Node):
    """The coordinator node (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__('coordinator', **kwargs)
        declare_parameters(self, COORDINATOR)  # start-up values validated: bad ones stop the node
        rate = float(self.get_parameter('rate_hz').value)
        path = str(self.get_parameter('coarse_parameters').value) or None
        axis, limits = load_coarse_parameters(path)
        settings = CoordinatorSettings(
            settle_timeout_s=float(self.get_parameter('settle_timeout_s').value)
        )
        self.coordinator = MoveCoordinator(
            1.0 / rate, coarse=axis, limits=limits, settings=settings
        )
        self._dt_ns = int(round(1e9 / rate))
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        # sim time: poses (the last good one as of each stamp) and voltages by stamp, the coarse
        # samples waiting for them, the stamp stepped last and its answer
        self._pose_at: dict[int, np.ndarray] = {}
        self._volts_at: dict[int, np.ndarray] = {}
        self._pending: list[tuple[JointState, np.ndarray]] = []
        self._stepped_ns: int | None = None
        self._last_cmd: CoarseCommand | None = None
        self._pose: np.ndarray | None = None
        self._volts = np.full(3, settings.voltage_bias)
        self._enc: np.ndarray | None = None
        self._idle_hold: np.ndarray | None = None
        self._goal: ServerGoalHandle | None = None
        self._finished: Future | None = None
        self._last_feedback = 0.0
        self.samples = 0
        self.poses = 0
        self.rejected = 0
        self.last_rejection = ''
        self.last_outcome = ''
        self._schedule = None
        n_moves = int(self.get_parameter('schedule_moves').value)
        if n_moves > 0:
            from micro_platform_control.dual_stage_sim import move_schedule

            self._schedule = move_schedule(
                n_moves, seed=int(self.get_parameter('schedule_seed').value), limits=limits
            )
        self._next_move = 0
        self._cmd_pub = self.create_publisher(
            CoarseCommand, 'coarse/position_cmd', CONTROL_PUB_QOS
        )
        self._ref_pub = self.create_publisher(PoseStamped, 'move/reference', COMMAND_QOS)
        self._move_pub = self.create_publisher(PoseStamped, 'move_cmd', COMMAND_QOS)
        self._diag_pub = self.create_publisher(
            diag.DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS
        )
        self.create_subscription(PoseStamped, 'pose', self._on_pose, CONTROL_QOS)
        self.create_subscription(VoltageCommand, 'fine/voltage_cmd', self._on_volts, CONTROL_QOS)
        self.create_subscription(JointState, 'coarse/state', self._on_coarse, CONTROL_QOS)
        self._server = ActionServer(
            self,
            MoveTo,
            'move_to',
            execute_callback=self._execute,
            goal_callback=self._on_goal,
            handle_accepted_callback=self._on_accepted,
            cancel_callback=lambda _goal: CancelResponse.ACCEPT,
        )
        self.create_timer(
            1.0, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    # -- inputs -----------------------------------------------------------------------------------
    def _on_pose(self, msg: PoseStamped) -> None:
        try:
            self._pose = pose_from_msg(msg.pose)
            self.poses += 1
        except InvalidInputError:
            # a NaN pose (invalid scales) keeps the last good one; the kinematics node reports it
            pass
        if self._sim_time and self._pose is not None:
            _keep(self._pose_at, stamp_to_ns(msg.header.stamp), self._pose)
            self._step_pending()

    def _on_volts(self, msg: VoltageCommand) -> None:
        try:
            stamp_ns, self._volts = volts_from_msg(msg)
        except InvalidInputError:
            return
        if self._sim_time:
            _keep(self._volts_at, stamp_ns, self._volts)
            self._step_pending()

    # -- goals ------------------------------------------------------------------------------------
    def _target(self, goal: Any) -> np.ndarray:
        return pose_from_msg(goal.target, what='target')

    def _on_goal(self, goal: Any) -> GoalResponse:
        try:
            reason = self.coordinator.check_goal(self._target(goal))
            tol = np.asarray(goal.tolerance, dtype=float)
            if reason is None and (not np.all(np.isfinite(tol)) or np.any(tol < 0)):
                reason = f'tolerance must be 3 finite values >= 0, got {tol.tolist()}'
            if reason is None and self._enc is None:
                reason = 'no coarse/state received yet: the coarse axes are not running'
            if reason is None and self._pose is None:
                reason = 'no pose received yet: the scales (kinematics node) are not running'
        except InvalidInputError as exc:
            reason = str(exc)
        if reason is not None:
            self.rejected += 1
            self.last_rejection = reason
            self.get_logger().warning(f'move_to goal rejected: {reason}')
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _on_accepted(self, goal_handle: ServerGoalHandle) -> None:
        if self._goal is not None and self._finished is not None and not self._finished.done():
            self._finished.set_result(('aborted', 'preempted by a new goal'))
        goal_handle.execute()

    async def _execute(self, goal_handle: ServerGoalHandle) -> MoveTo.Result:
        target = self._target(goal_handle.request)
        assert self._enc is not None
        plan = self.coordinator.begin(target, self._enc, tolerance=goal_handle.request.tolerance)
        self._goal = goal_handle
        finished = Future()
        self._finished = finished
        self._move_pub.publish(pose_stamped(target, self.get_clock().now().nanoseconds))
        self.get_logger().info(
            f'move_to accepted: target {np.round(target * [1e3, 1e3, 180 / math.pi], 6).tolist()} '
            f'(mm, mm, deg), coarse plan {plan.duration_s:.3f} s'
        )
        outcome, message = await finished
        result = MoveTo.Result()
        error = target - (self._pose if self._pose is not None else target)
        result.final_error = [float(v) for v in error]
        result.move_time_s = float(self.coordinator.move_time_s or 0.0)
        result.settle_time_s = float(self.coordinator.settle_time_s or 0.0)
        result.success = outcome == 'succeeded'
        result.message = message
        self.last_outcome = f'{outcome}: {message}' if message else outcome
        if outcome == 'succeeded':
            goal_handle.succeed()
        elif outcome == 'canceled':
            goal_handle.canceled()
        else:
            goal_handle.abort()
        if self._goal is goal_handle:
            self._goal = None
        return result

    # -- the per-sample step ----------------------------------------------------------------------
    def _on_coarse(self, msg: JointState) -> None:
        try:
            order = [list(msg.name).index(n) for n in COARSE_NAMES]
            enc = np.array([msg.position[i] for i in order], dtype=float)
        except (ValueError, IndexError):
            self.get_logger().warning(
                f'coarse/state without {", ".join(COARSE_NAMES)}: ignored',
                throttle_duration_sec=1.0,
            )
            return
        if not np.all(np.isfinite(enc)):
            return
        if not self._sim_time:
            self._step(msg, enc, self._pose, self._volts)
            return
        self._pending.append((msg, enc))
        self._step_pending()

    def _step_pending(self) -> None:
        """Sim time: step the waiting coarse samples, in order, once each has its pose and the
        voltages of the sample before (each awaited once that topic has delivered anything)."""
        while self._pending:
            msg, enc = self._pending[0]
            stamp_ns = stamp_to_ns(msg.header.stamp)
            if stamp_ns == self._stepped_ns and self._last_cmd is not None:
                self._pending.pop(0)  # a repeated sample: the same answer, no step
                self._cmd_pub.publish(self._last_cmd)
                continue
            if self._pose_at and stamp_ns not in self._pose_at:
                return
            prev = self._stepped_ns
            if (
                self._volts_at
                and prev is not None
                and prev < stamp_ns
                and prev not in self._volts_at
            ):
                return
            self._pending.pop(0)
            pose = self._pose_at.get(stamp_ns, self._pose)
            volts = self._volts_at.get(prev, self._volts) if prev is not None else self._volts
            self._stepped_ns = stamp_ns
            self._step(msg, enc, pose, volts)

    def _step(
        self, msg: JointState, enc: np.ndarray, pose_in: np.ndarray | None, volts: np.ndarray
    ) -> None:
        """One coordinator step for coarse sample ``msg`` (encoders ``enc``) with its pose and
        applied voltages."""
        self._enc = enc
        self.samples += 1
        coord = self.coordinator
        goal, finished = self._goal, self._finished
        if self._schedule is not None and goal is None:
            self._run_schedule(enc, msg)
        if self._idle_hold is None:
            self._idle_hold = enc.copy()
        if (
            goal is not None
            and finished is not None
            and not finished.done()
            and goal.is_cancel_requested
        ):
            coord.abort('cancelled', enc)
            finished.set_result(
                ('canceled', 'cancelled by the client: coarse held, fine stage at mid-stroke')
            )
        # no pose yet (only before a goal: goals wait for one): where the coarse axes put the
        # platform with the fine stage at mid-stroke
        pose = pose_in if pose_in is not None else kin.forward_closed_form(np.zeros(3), enc)
        if (
            coord.plan is None and coord.stage == 'idle'
        ):  # never commanded: hold where the axes were first seen
            self._answer(msg, self._idle_hold, np.zeros(3), None)
            return
        out = coord.step(enc, pose, volts)
        self._answer(msg, out.coarse_position_m, out.coarse_velocity_m_s, out.next_planned_pose)
        if goal is None or finished is None or finished.done():
            return
        if out.stage == 'done':
            finished.set_result(('succeeded', ''))
        elif out.stage == 'aborted':
            finished.set_result(('aborted', coord.reason))
        now = time.monotonic()
        if now - self._last_feedback >= _FEEDBACK_PERIOD_S:
            self._last_feedback = now
            fb = MoveTo.Feedback()
            fb.error = (
                [float(v) for v in (coord.target - pose)]
                if coord.target is not None
                else [0.0] * 3
            )
            fb.fine_stroke_used = float(out.stroke_used)
            fb.stage = _STAGE_NAMES.get(out.stage, out.stage)
            goal.publish_feedback(fb)

    def _answer(
        self, msg: JointState, position: np.ndarray, velocity: np.ndarray, ahead: np.ndarray | None
    ) -> None:
        """One coarse set-point per coarse/state sample, stamped with it (the lockstep simulator
        waits for it).

        The fine reference goes out first and one sample ahead (stamped for the next sample): it is
        then in the fine controller's queue before that sample's pose, which exists only once this
        set-point arrived.
        """
        if ahead is not None:
            self._ref_pub.publish(pose_stamped(ahead, stamp_to_ns(msg.header.stamp) + self._dt_ns))
        cmd = CoarseCommand()
        cmd.header.stamp = msg.header.stamp
        cmd.header.frame_id = 'platform_base'
        cmd.position = [float(v) for v in position]
        cmd.velocity = [float(v) for v in velocity]
        self._cmd_pub.publish(cmd)
        self._last_cmd = cmd

    def _run_schedule(self, enc: np.ndarray, msg: JointState) -> None:
        """Start the scheduled move whose time has come (sample count since the first coarse/state
        sample)."""
        sched = self._schedule
        assert sched is not None
        if self._next_move >= len(sched.targets):
            return
        t = (self.samples - 1) * self.coordinator.dt_s
        if t + 1e-9 * self.coordinator.dt_s < sched.start_s[self._next_move]:
            return
        target = np.asarray(sched.targets[self._next_move])
        self.coordinator.begin(target, enc)
        self._move_pub.publish(pose_stamped(target, stamp_to_ns(msg.header.stamp)))
        self._next_move += 1
        self.get_logger().info(f'scheduled move {self._next_move}/{len(sched.targets)} started')

    def _publish_diagnostics(self) -> None:
        coord = self.coordinator
        level = (
            diag.WARN if coord.stage == 'aborted' else (diag.OK if self.samples else diag.STALE)
        )
        text = (
            coord.reason
            if coord.stage == 'aborted'
            else (coord.stage if self.samples else 'waiting for coarse/state')
        )
        values = {
            'samples': self.samples,
            'poses': self.poses,
            'stage': coord.stage,
            'goals_rejected': self.rejected,
            'scheduled_moves_started': self._next_move,
            'last_rejection': self.last_rejection,
            'last_outcome': self.last_outcome,
            'offloads': coord.offload_count,
        }
        st = diag.status(self.get_fully_qualified_name(), level, text, values)
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), [st]))


#: Sim time: poses and voltages kept by stamp for the pairing (a few samples are ever pending).
_KEPT = 64


def _keep(table: dict[int, np.ndarray], stamp_ns: int, value: np.ndarray) -> None:
    """``table[stamp_ns] = value``, the oldest entries dropped beyond :data:`_KEPT`."""
    table[stamp_ns] = value
    while len(table) > _KEPT:
        del table[min(table)]


def main(args: list[str] | None = None) -> int:
    """Run the node (Jazzy idiom)."""
    return run_node(CoordinatorNode, name='coordinator', args=args)


if __name__ == '__main__':
    raise SystemExit(main())
