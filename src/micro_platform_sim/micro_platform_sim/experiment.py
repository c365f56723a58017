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

A step can also be sent by hand, e.g.
``ros2 topic pub --once /platform/pose_cmd geometry_msgs/msg/PoseStamped
"{header: {frame_id: platform_base}, pose: {position: {x: 1.0e-6}}}"`` (stamp 0: applies at the next sample).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from micro_platform_control.errors import InvalidInputError, MicroPlatformError
from micro_platform_control.experiments import StepSchedule, paper_steps
from micro_platform_control.nodes import diagnostics as diag
from micro_platform_control.nodes.conversions import COMMAND_QOS, DIAGNOSTICS_QOS, pose_stamped

__all__ = ['ExperimentNode', 'load_schedule', 'schedule_for', 'main', 'EXPERIMENTS']

#: Built-in experiments (parameter ``experiment``).
EXPERIMENTS = ('steps', 'simultaneous')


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


def schedule_for(experiment: str, experiment_file: str = '') -> StepSchedule:
    """The schedule a given ``experiment`` / ``experiment_file`` parameter pair selects."""
    if experiment_file:
        return load_schedule(experiment_file)
    if experiment == 'steps':
        return paper_steps()
    if experiment == 'simultaneous':
        return paper_steps(simultaneous=True)
    raise InvalidInputError(f'unknown experiment {experiment!r}; use one of {list(EXPERIMENTS)} or experiment_file')


class ExperimentNode(Node):
    """The experiment node (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('experiment', **kwargs)
        self.declare_parameter('experiment', 'steps', ParameterDescriptor(
            description=f'built-in experiment: one of {list(EXPERIMENTS)}', read_only=True))
        self.declare_parameter('experiment_file', '', ParameterDescriptor(
            description='YAML step schedule (overrides experiment)', read_only=True))
        self.declare_parameter('min_subscribers', 1, ParameterDescriptor(
            description='pose_cmd subscribers to wait for before publishing', read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=100, step=1)]))
        self.schedule = schedule_for(str(self.get_parameter('experiment').value),
                                     str(self.get_parameter('experiment_file').value))
        self.min_subscribers = int(self.get_parameter('min_subscribers').value)
        self.use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._pub = self.create_publisher(PoseStamped, 'pose_cmd', COMMAND_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.t0_ns: int | None = None
        self.delivered = False
        self.done = False
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.01, self._step, clock=steady)
        self.create_timer(0.2, self._publish_diagnostics, clock=steady)
        self.get_logger().info(f'experiment {self.schedule.name}: {len(self.schedule.commands)} commands over '
                               f'{self.schedule.duration_s:g} s')

    def _step(self) -> None:
        if self.done:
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
                  'duration_s': self.schedule.duration_s,
                  'schedule_delivered': str(self.delivered).lower(), 'finished': str(self.done).lower()}
        st = diag.status(self.get_fully_qualified_name(), diag.OK, 'schedule delivered' if self.delivered
                         else 'waiting for subscribers', values)
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), [st]))


def main(args: list[str] | None = None) -> int:
    """Run until the schedule is over (exit 0), Ctrl-C, or a bad schedule (exit 2, one line)."""
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = ExperimentNode()
        while rclpy.ok() and not node.done:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except MicroPlatformError as exc:
        print(f'experiment: {exc}', flush=True)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    raise SystemExit(main())
