"""experiment node: publishes a step schedule on ``pose_cmd`` and exits when it is over (SPEC
section 3).

The schedule is :func:`micro_platform_control.experiments.paper_steps` by default (parameter
``experiment: steps``, ``simultaneous`` for the three-axis variant) or read from a YAML file
(``experiment_file``, format in :func:`micro_platform_control.experiments.load_schedule`). Each
command is a ``PoseStamped`` (frame ``platform_base``) stamped with the time at which it takes
effect, on the graph clock: ``t0 + t_s`` with ``t0 = 0`` under ``use_sim_time`` (the lockstep
simulator starts at 0) and ``t0 = now`` otherwise. The whole schedule is published at once,
reliable + transient_local (depth >= its length, so a late transient-local reader still gets it),
as soon as the nodes named in ``wait_for_nodes`` (default ``fine_controller``) have a ``pose_cmd``
reader on the graph and every reader the graph shows is matched by this writer. Other listeners
(``ros2 topic echo``, ``ros2 bag record`` started before the graph) are harmless: they are neither
needed nor mistaken for the controller. It exits once the graph clock passes ``t0 + duration_s``.

``experiment: sine_dwell`` is the identification run instead (paper Sec. III.C): no pose commands;
the node answers every ``pose`` sample (in the controller's place) with the voltages of
:class:`micro_platform_control.analysis.sine_dwell. SineDwellPlan` at the sample's time on
``fine/voltage_cmd`` (the fine controller must not run), one command per sample stamped with the
sample's stamp, like the controller. The plan's defaults can be overridden with the parameters
``sine_dwell.<field>`` (e.g. ``sine_dwell.dwell_cycles``; a short plan for tests).

A step can also be sent by hand, e.g. ``ros2 topic pub --once /platform/pose_cmd
geometry_msgs/msg/PoseStamped "{header: {frame_id: platform_base}, pose: {position: {x:
1.0e-6}}}"`` (stamp 0: applies at the next sample).
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from micro_platform_control.analysis.sine_dwell import SineDwellPlan
from micro_platform_control.experiments import (
    EXPERIMENTS,
    StepSchedule,
    load_schedule,
    schedule_for,
    sine_dwell_plan,
)
from micro_platform_control.nodes import diagnostics as diag
from micro_platform_control.nodes.conversions import (
    COMMAND_QOS,
    DIAGNOSTICS_QOS,
    NAMESPACE,
    pose_stamped,
)
from micro_platform_control.nodes.parameters import declare_parameters
from micro_platform_control.nodes.runner import run_node
from micro_platform_control.params.tables import EXPERIMENT, SINE_DWELL_PREFIX

__all__ = ['ExperimentNode', 'load_schedule', 'schedule_for', 'main', 'EXPERIMENTS']


class ExperimentNode(Node):
    """The experiment node (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__('experiment', **kwargs)
        self._values = declare_parameters(
            self, EXPERIMENT
        )  # start-up values validated: bad ones stop the node
        self.schedule = schedule_for(
            str(self.get_parameter('experiment').value),
            str(self.get_parameter('experiment_file').value),
        )
        self.wait_for_nodes = sorted(
            {str(n) for n in self.get_parameter('wait_for_nodes').value if n}
        )
        self.use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._pub = self.create_publisher(PoseStamped, 'pose_cmd', COMMAND_QOS)
        self.plan: SineDwellPlan | None = None
        if (
            self.get_parameter('experiment').value == 'sine_dwell'
            and not self.get_parameter('experiment_file').value
        ):
            self._setup_sine_dwell()
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.t0_ns: int | None = None
        self.delivered = False
        self.done = False
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.01, self._step, clock=steady)
        self.create_timer(0.2, self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f'experiment {self.schedule.name}: {len(self.schedule.commands)} commands over '
            f'{self.schedule.duration_s:g} s'
        )

    # -- sine dwell: answer every pose sample with the plan's volts (the controller is not running)
    def _setup_sine_dwell(self) -> None:
        from micro_platform_interfaces.msg import VoltageCommand

        from micro_platform_control.nodes.conversions import CONTROL_PUB_QOS, CONTROL_QOS

        plan = sine_dwell_plan(
            {
                k[len(SINE_DWELL_PREFIX) :]: v
                for k, v in self._values.items()
                if k.startswith(SINE_DWELL_PREFIX)
            }
        )
        self.plan = plan
        self.schedule = StepSchedule(
            commands=(), duration_s=float(plan.duration_s), name='sine-dwell'
        )
        self._volt_pub = self.create_publisher(VoltageCommand, 'fine/voltage_cmd', CONTROL_PUB_QOS)
        # paced by pose (after kinematics), exactly where the controller sits: kinematics stays in
        # the loop
        self.create_subscription(PoseStamped, 'pose', self._on_sample, CONTROL_QOS)
        self.delivered = True  # nothing to deliver on pose_cmd

    def _on_sample(self, msg: Any) -> None:
        from micro_platform_control.nodes.conversions import stamp_to_ns, voltage_msg

        t_ns = stamp_to_ns(msg.header.stamp)
        if self.t0_ns is None:
            self.t0_ns = 0 if self.use_sim_time else t_ns
        t_s = (t_ns - self.t0_ns) * 1e-9
        plan = self.plan
        assert plan is not None  # this subscription exists only with a plan
        self._volt_pub.publish(
            voltage_msg(plan.volts_at(t_s), t_ns)
        )  # one answer per sample, also at the end
        if t_s >= plan.duration_s and not self.done:
            self.done = True
            self.get_logger().info('sine dwell finished')

    def _step(self) -> None:
        if self.done or self.plan is not None:
            return
        if self.t0_ns is None:
            if self.waiting_for():
                return
            self.t0_ns = 0 if self.use_sim_time else self.get_clock().now().nanoseconds
            for cmd in self.schedule.commands:
                self._pub.publish(pose_stamped(cmd.pose, self.t0_ns + int(round(cmd.t_s * 1e9))))
            self.delivered = True
            self.get_logger().info(f'schedule published ({len(self.schedule.commands)} commands)')
            self._publish_diagnostics()
            return
        if self.get_clock().now().nanoseconds >= self.t0_ns + int(
            round(self.schedule.duration_s * 1e9)
        ):
            self.done = True
            self.get_logger().info('experiment finished')

    def waiting_for(self) -> str:
        """What the schedule still waits for ('' once every needed reader is matched; module
        docstring)."""
        readers = self.get_subscriptions_info_by_topic(self._pub.topic_name)
        present = {
            info.node_name for info in readers if info.node_namespace == self.get_namespace()
        }
        missing = [n for n in self.wait_for_nodes if n not in present]
        if missing:
            return f'pose_cmd readers of {missing}'
        matched = self._pub.get_subscription_count()
        if matched < len(readers):
            return f'matching {len(readers)} pose_cmd readers (matched {matched})'
        return ''

    def _publish_diagnostics(self) -> None:
        values = {
            'experiment': self.schedule.name,
            'commands': len(self.schedule.commands),
            'voltage_subscribers': (
                self._volt_pub.get_subscription_count() if self.plan is not None else 0
            ),
            'duration_s': self.schedule.duration_s,
            'schedule_delivered': str(self.delivered).lower(),
            'finished': str(self.done).lower(),
        }
        st = diag.status(
            self.get_fully_qualified_name(),
            diag.OK,
            'schedule delivered' if self.delivered else 'waiting for subscribers',
            values,
        )
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), [st]))


def main(args: list[str] | None = None) -> int:
    """Run until the schedule is over (exit 0), Ctrl-C, or a bad schedule (exit 2, one line)."""
    return run_node(ExperimentNode, name='experiment', args=args, until_done=True)


if __name__ == '__main__':
    raise SystemExit(main())
