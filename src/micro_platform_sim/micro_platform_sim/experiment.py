"""experiment node: publishes a step schedule on ``pose_cmd`` and exits when it is over (SPEC section 3).

The schedule is :func:`micro_platform_control.experiments.paper_steps` by default (parameter
``experiment: steps``, ``simultaneous`` for the three-axis variant) or read from a YAML file
(``experiment_file``, format in :func:`load_schedule`). Each command is a ``PoseStamped`` (frame
``platform_base``) stamped with the time at which it takes effect, on the graph clock: ``t0 + t_s`` with
``t0 = 0`` under ``use_sim_time`` (the lockstep simulator starts at 0) and ``t0 = now`` otherwise. The whole
schedule is published at once, reliable + transient_local (depth >= its length), after ``min_subscribers``
subscribers matched; it then reports ``schedule_delivered: true`` and the number of ``commands`` on
``/diagnostics`` (the lockstep simulator waits until the controller reports having received that many). It
exits once the
graph clock passes ``t0 + duration_s``.

``experiment: sine_dwell`` is the identification run instead (paper Sec. III.C): no pose commands; the node
answers every ``pose`` sample (in the controller's place) with the voltages of :class:`micro_platform_control.analysis.sine_dwell.
SineDwellPlan` at the sample's time on ``fine/voltage_cmd`` (the fine controller must not run), one command per
sample like the controller, so the lockstep simulator pairs them the same way. The plan's defaults can be
overridden with ``sine_dwell_plan`` (JSON object of its fields, e.g. a short plan for tests).

A step can also be sent by hand, e.g.
``ros2 topic pub --once /platform/pose_cmd geometry_msgs/msg/PoseStamped
"{header: {frame_id: platform_base}, pose: {position: {x: 1.0e-6}}}"`` (stamp 0: applies at the next sample).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from micro_platform_control.errors import InvalidInputError
from micro_platform_control.experiments import StepSchedule, paper_steps
from micro_platform_control.nodes import diagnostics as diag
from micro_platform_control.nodes.conversions import COMMAND_QOS, DIAGNOSTICS_QOS, pose_stamped
from micro_platform_control.nodes.runner import run_node

__all__ = ['ExperimentNode', 'load_schedule', 'schedule_for', 'main', 'EXPERIMENTS']

#: Built-in experiments (parameter ``experiment``); sine_dwell drives the voltages itself (no controller).
EXPERIMENTS = ('steps', 'simultaneous', 'sine_dwell')


def load_schedule(path: str | Path) -> StepSchedule:
    """Read a step schedule from YAML.

    Format (SI: s, m, rad)::

        name: my-steps            # optional
        duration_s: 0.5
        initial_pose: [0, 0, 0]   # optional
        commands:
          - {t_s: 0.01, pose: [1.0e-6, 0.0, 0.0]}
          - {t_s: 0.2,  pose: [1.0e-6, 1.0e-6, 0.0]}

    Raises
    ------
    InvalidInputError
        Unreadable file, malformed YAML or a field missing or of the wrong kind (the message names it).
    """
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding='utf-8'))
    except OSError as exc:
        raise InvalidInputError(f'cannot read experiment file {p}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise InvalidInputError(f'experiment file {p} is not valid YAML: {exc}') from None
    if not isinstance(data, dict):
        raise InvalidInputError(f'experiment file {p}: expected a mapping with duration_s and commands')
    try:
        rows = [(float(c['t_s']), *[float(v) for v in c['pose']]) for c in data['commands']]
        duration = float(data['duration_s'])
        initial = [float(v) for v in data.get('initial_pose', (0.0, 0.0, 0.0))]
    except KeyError as exc:
        raise InvalidInputError(f'experiment file {p}: missing field {exc.args[0]!r}') from None
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f'experiment file {p}: malformed command or number ({exc})') from None
    if any(len(r) != 4 for r in rows) or len(initial) != 3:
        raise InvalidInputError(f'experiment file {p}: every pose needs 3 values (x m, y m, alpha rad)')
    return StepSchedule.from_rows(rows, duration_s=duration, name=str(data.get('name', p.stem)),
                                  initial_pose=initial)


def sine_dwell_plan(options_json: str = '') -> Any:
    """The identification plan of ``experiment: sine_dwell``: analysis.sine_dwell defaults, overridden by
    ``options_json`` (parameter ``sine_dwell_plan``, a JSON object of SineDwellPlan fields, e.g.
    ``{"frequencies_hz": [10, 30, 60], "dwell_cycles": 3}``).

    Raises
    ------
    InvalidInputError
        Not a JSON object, an unknown field (named), or a field SineDwellPlan rejects.
    """
    import dataclasses
    import json

    from micro_platform_control.analysis.sine_dwell import SineDwellPlan

    try:
        options = json.loads(options_json) if options_json.strip() else {}
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f'sine_dwell_plan is not valid JSON: {exc}') from None
    if not isinstance(options, dict):
        raise InvalidInputError(f'sine_dwell_plan must be a JSON object, got {options_json!r}')
    known = {f.name for f in dataclasses.fields(SineDwellPlan)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise InvalidInputError(f'sine_dwell_plan: unknown field(s) {unknown}; known: {sorted(known)}')
    for key in ('frequencies_hz', 'channels'):
        if key in options:
            options[key] = tuple(options[key])
    return SineDwellPlan(**options)


def schedule_for(experiment: str, experiment_file: str = '') -> StepSchedule:
    """The schedule a given ``experiment`` / ``experiment_file`` parameter pair selects."""
    if experiment_file:
        return load_schedule(experiment_file)
    if experiment == 'steps':
        return paper_steps()
    if experiment == 'simultaneous':
        return paper_steps(simultaneous=True)
    if experiment == 'sine_dwell':  # no pose commands; the run lasts as long as the plan
        return StepSchedule(commands=(), duration_s=float(sine_dwell_plan().duration_s), name='sine-dwell')
    raise InvalidInputError(f'unknown experiment {experiment!r}; use one of {list(EXPERIMENTS)} or experiment_file')


class ExperimentNode(Node):
    """The experiment node (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('experiment', **kwargs)
        self.declare_parameter('experiment', 'steps', ParameterDescriptor(
            description=f'built-in experiment: one of {list(EXPERIMENTS)}', read_only=True))
        self.declare_parameter('experiment_file', '', ParameterDescriptor(
            description='YAML step schedule (overrides experiment)', read_only=True))
        self.declare_parameter('sine_dwell_plan', '', ParameterDescriptor(
            description='sine_dwell: JSON object of SineDwellPlan fields overriding its defaults', read_only=True))
        self.declare_parameter('min_subscribers', 1, ParameterDescriptor(
            description='pose_cmd subscribers to wait for before publishing', read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=100, step=1)]))
        self.schedule = schedule_for(str(self.get_parameter('experiment').value),
                                     str(self.get_parameter('experiment_file').value))
        self.min_subscribers = int(self.get_parameter('min_subscribers').value)
        self.use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._pub = self.create_publisher(PoseStamped, 'pose_cmd', COMMAND_QOS)
        self.plan = None
        if self.get_parameter('experiment').value == 'sine_dwell' and not self.get_parameter('experiment_file').value:
            self._setup_sine_dwell()
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.t0_ns: int | None = None
        self.delivered = False
        self.done = False
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.01, self._step, clock=steady)
        self.create_timer(0.2, self._publish_diagnostics, clock=steady)
        self.get_logger().info(f'experiment {self.schedule.name}: {len(self.schedule.commands)} commands over '
                               f'{self.schedule.duration_s:g} s')

    # -- sine dwell: answer every pose sample with the plan's volts (the controller is not running) ----------
    def _setup_sine_dwell(self) -> None:
        from std_msgs.msg import Float64MultiArray

        from micro_platform_control.nodes.conversions import CONTROL_PUB_QOS, CONTROL_QOS

        self.plan = sine_dwell_plan(str(self.get_parameter('sine_dwell_plan').value))
        self.schedule = StepSchedule(commands=(), duration_s=float(self.plan.duration_s), name='sine-dwell')
        self._volt_pub = self.create_publisher(Float64MultiArray, 'fine/voltage_cmd', CONTROL_PUB_QOS)
        # paced by pose (after kinematics), exactly where the controller sits: kinematics stays in the loop
        self.create_subscription(PoseStamped, 'pose', self._on_sample, CONTROL_QOS)
        self.delivered = True  # nothing to deliver on pose_cmd

    def _on_sample(self, msg: Any) -> None:
        from micro_platform_control.nodes.conversions import stamp_to_ns, voltage_msg

        t_ns = stamp_to_ns(msg.header.stamp)
        if self.t0_ns is None:
            self.t0_ns = 0 if self.use_sim_time else t_ns
        t_s = (t_ns - self.t0_ns) * 1e-9
        self._volt_pub.publish(voltage_msg(self.plan.volts_at(t_s)))  # one answer per sample, also at the end
        if t_s >= self.plan.duration_s and not self.done:
            self.done = True
            self.get_logger().info('sine dwell finished')

    def _step(self) -> None:
        if self.done or self.plan is not None:
            return
        if self.t0_ns is None:
            if self._pub.get_subscription_count() < self.min_subscribers:
                return
            self.t0_ns = 0 if self.use_sim_time else self.get_clock().now().nanoseconds
            for cmd in self.schedule.commands:
                self._pub.publish(pose_stamped(cmd.pose, self.t0_ns + int(round(cmd.t_s * 1e9))))
            self.delivered = True
            self.get_logger().info(f'schedule published ({len(self.schedule.commands)} commands)')
            self._publish_diagnostics()
            return
        if self.get_clock().now().nanoseconds >= self.t0_ns + int(round(self.schedule.duration_s * 1e9)):
            self.done = True
            self.get_logger().info('experiment finished')

    def _publish_diagnostics(self) -> None:
        values = {'experiment': self.schedule.name, 'commands': len(self.schedule.commands),
                  'voltage_subscribers': (self._volt_pub.get_subscription_count() if self.plan is not None else 0),
                  'duration_s': self.schedule.duration_s,
                  'schedule_delivered': str(self.delivered).lower(), 'finished': str(self.done).lower()}
        st = diag.status(self.get_fully_qualified_name(), diag.OK, 'schedule delivered' if self.delivered
                         else 'waiting for subscribers', values)
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), [st]))


def main(args: list[str] | None = None) -> int:
    """Run until the schedule is over (exit 0), Ctrl-C, or a bad schedule (exit 2, one line)."""
    return run_node(ExperimentNode, name='experiment', args=args, until_done=True)

if __name__ == '__main__':
    raise SystemExit(main())
