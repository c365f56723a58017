"""The coordinator as a real process serving ``move_to``, driven by an rclpy action client
(graph_helpers.Probe).

Graph: plant_simulator with its coarse axes (realtime, 500 Hz), kinematics, coordinator; no fine
controller, so the fine stage stays at mid-stroke and the pose is what the coarse axes realise (1
um encoder counts), hence the loose tolerance of the goals here. Checked: a goal outside the
workspace is rejected with the reason on /rosout; a goal succeeds with its result; a goal preempted
by a new one ends aborted with "preempted", the new one succeeds; a cancelled goal ends canceled
with the coarse axes held; a stalled axis (fault injection in the simulator) aborts the goal with
the reason, set-points frozen and the fine reference at mid-stroke.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Log
from rclpy.action import ActionClient
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from graph_helpers import Probe, coordinator_has_samples, start_graph, test_domain_id
from micro_platform_bringup.graph import NodeSpec, config_file
from micro_platform_control import kinematics as kin
from micro_platform_control.nodes.conversions import (
    COMMAND_QOS,
    CONTROL_QOS,
    DIAGNOSTICS_QOS,
    pose_to_msg,
)
from micro_platform_interfaces.action import MoveTo
from micro_platform_interfaces.msg import CoarseCommand

pytestmark = pytest.mark.graph

RATE_HZ = 500.0
ROSOUT_QOS = QoSProfile(
    depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
LOOSE = (
    5e-6,
    5e-6,
    1e-4,
)  # coarse alone: encoder counts of 1 um (alpha: 1 um over the 30.9 mm radius)


def _specs(stall_leg: int = 0) -> list[NodeSpec]:
    sim = {
        'clock_mode': 'realtime',
        'rate_hz': RATE_HZ,
        'duration_s': 0.0,
        'coarse_axes': True,
        'command_timeout_s': 60.0,
        'coarse_stall_leg': stall_leg,
        'coarse_stall_after_s': 0.0,
    }
    return [
        NodeSpec(
            'plant_simulator',
            'micro_platform_sim.plant_simulator',
            sim,
            [config_file('plant_simulator.yaml')],
            lifecycle=True,
        ),
        NodeSpec('kinematics', 'micro_platform_control.nodes.kinematics', {}),
        NodeSpec('coordinator', 'micro_platform_control.nodes.coordinator', {'rate_hz': RATE_HZ}),
    ]


class _Graph:
    def __init__(self, tmp: Path, *, stall_leg: int = 0) -> None:
        self.domain, self.lock = test_domain_id()
        self.graph = start_graph(_specs(stall_leg), domain_id=self.domain, log_dir=tmp)
        self.probe = Probe(self.domain)
        self.client = ActionClient(self.probe.node, MoveTo, 'move_to')
        # rcl's /rosout writers keep their last 1000 messages (transient local, 10 s lifespan):
        # a reader that matches late still gets the rejection reason
        self.rosout = self.probe.collect(Log, '/rosout', ROSOUT_QOS)
        self.coarse = self.probe.collect(JointState, 'coarse/state', CONTROL_QOS)
        self.cmd = self.probe.collect(CoarseCommand, 'coarse/position_cmd', CONTROL_QOS)
        self.ref = self.probe.collect(PoseStamped, 'move/reference', COMMAND_QOS)
        self.diag = self.probe.collect(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        try:
            self.probe.wait_for(
                self.client.server_is_ready, timeout_s=60.0, what='the move_to action server'
            )
            self.probe.wait_for(
                lambda: len(self.coarse) > 20, timeout_s=60.0, what='coarse/state samples'
            )
            # the coordinator answers every coarse/state sample: once one answer is here, this
            # probe's coarse/position_cmd subscription is matched (under load that can take longer
            # than a short move)
            self.probe.wait_for(
                lambda: len(self.cmd) > 0, timeout_s=30.0, what='coarse/position_cmd samples'
            )
            self.probe.wait_for(
                lambda: coordinator_has_samples(self.diag.messages),
                timeout_s=30.0,
                what='the coordinator receiving coarse/state and pose (its diagnostics)',
            )
        except AssertionError as exc:
            logs = '\n'.join(
                f'--- {n}:\n{self.graph.log_text(n)[-1200:]}' for n in self.graph.procs
            )
            self.close()
            raise AssertionError(f'{exc}\n{logs}') from None

    def close(self) -> None:
        self.client.destroy()
        self.probe.close()
        self.graph.stop()
        self.lock.close()

    def send(self, pose: tuple[float, float, float], tolerance=LOOSE):  # noqa: ANN001, ANN201
        goal = MoveTo.Goal()
        goal.target = pose_to_msg(pose)
        goal.tolerance = list(tolerance)
        feedback: list = []
        future = self.client.send_goal_async(
            goal, feedback_callback=lambda fb: feedback.append(fb.feedback)
        )
        self.probe.wait_for(future.done, timeout_s=20.0, what='the goal response')
        return future.result(), feedback

    def result(self, handle, timeout_s: float = 60.0):  # noqa: ANN001, ANN201
        future = handle.get_result_async()
        self.probe.wait_for(future.done, timeout_s=timeout_s, what='the goal result')
        return future.result()


@pytest.fixture(scope='module')
def graph(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    g = _Graph(tmp_path_factory.mktemp('coordinator_logs'))
    try:
        yield g
    finally:
        g.close()


def test_goal_outside_the_workspace_is_rejected_with_the_reason(graph: _Graph) -> None:
    handle, _ = graph.send((3e-3, 0.0, 0.0))
    assert not handle.accepted
    graph.probe.wait_for(
        lambda: any('outside the workspace' in m.msg for m in graph.rosout.messages),
        timeout_s=10.0,
        what='the rejection reason on /rosout',
    )
    text = next(m.msg for m in graph.rosout.messages if 'outside the workspace' in m.msg)
    assert 'target x = 3 mm is outside the workspace [-2.5, 2.5] mm' in text
    nan_handle, _ = graph.send((0.0, math.nan, 0.0))
    assert not nan_handle.accepted


def test_goal_succeeds_with_its_result(graph: _Graph) -> None:
    target = (2e-4, -1e-4, math.radians(2.0))
    handle, feedback = graph.send(target)
    assert handle.accepted
    res = graph.result(handle)
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    r = res.result
    assert r.success and r.message == ''
    assert np.all(np.abs(r.final_error) <= LOOSE)
    assert 0.0 < r.move_time_s <= r.settle_time_s + 1e-9
    assert feedback and {fb.stage for fb in feedback} <= {'planning', 'coarse', 'settling'}
    assert all(0.0 <= fb.fine_stroke_used <= 1.0 for fb in feedback)
    # the coarse set-points ended at inverse_coarse(target, fine = 0); the coordinator keeps
    # answering every sample, so wait for one answer sent after the result
    seen = len(graph.cmd)
    graph.probe.wait_for(
        lambda: len(graph.cmd) > seen, timeout_s=10.0, what='a coarse set-point after the result'
    )
    last = np.asarray(graph.cmd.messages[-1].position)
    np.testing.assert_allclose(last, kin.inverse_coarse(target, np.zeros(3)), rtol=0, atol=1e-12)


def test_preempted_goal_aborts_and_the_new_one_succeeds(graph: _Graph) -> None:
    first, fb_first = graph.send((0.0, 0.0, math.radians(15.0)))
    assert first.accepted
    graph.probe.wait_for(
        lambda: any(f.stage == 'coarse' for f in fb_first),
        timeout_s=20.0,
        what='first move running',
    )
    second, _ = graph.send((1e-4, 1e-4, math.radians(1.0)))
    assert second.accepted
    res_first = graph.result(first)
    assert res_first.status == GoalStatus.STATUS_ABORTED
    assert 'preempted by a new goal' in res_first.result.message and not res_first.result.success
    res_second = graph.result(second)
    assert res_second.status == GoalStatus.STATUS_SUCCEEDED, res_second.result.message


def test_cancelled_goal_holds_the_coarse_axes(graph: _Graph) -> None:
    handle, fb = graph.send((0.0, 0.0, math.radians(-15.0)))
    assert handle.accepted
    graph.probe.wait_for(
        lambda: any(f.stage == 'coarse' for f in fb), timeout_s=20.0, what='move running'
    )
    cancel = handle.cancel_goal_async()
    graph.probe.wait_for(cancel.done, timeout_s=20.0, what='the cancel response')
    res = graph.result(handle)
    assert res.status == GoalStatus.STATUS_CANCELED
    assert 'coarse held' in res.result.message
    n = len(graph.cmd)
    graph.probe.wait_for(lambda: len(graph.cmd) > n + 20, timeout_s=10.0, what='held set-points')
    held = graph.cmd.messages[-10:]
    assert all(np.all(np.asarray(m.velocity) == 0.0) for m in held)
    assert all(np.array_equal(np.asarray(m.position), np.asarray(held[0].position)) for m in held)


def test_stalled_axis_aborts_and_leaves_the_fine_stage_safe(tmp_path: Path) -> None:
    g = _Graph(tmp_path, stall_leg=3)
    try:
        handle, _ = g.send((0.0, 0.0, math.radians(10.0)))
        assert handle.accepted, [m.msg for m in g.rosout.messages]
        res = g.result(handle)
        assert res.status == GoalStatus.STATUS_ABORTED
        assert res.result.message.startswith('coarse axis 3 stalled'), res.result.message
        n = len(g.ref)
        g.probe.wait_for(
            lambda: len(g.ref) > n + 20, timeout_s=10.0, what='references after the abort'
        )
        # set-points frozen at the encoders; the fine reference is the coarse-realised pose (fine
        # at mid-stroke)
        cmd, state = g.cmd.messages[-1], g.coarse.messages[-1]
        assert np.all(np.asarray(cmd.velocity) == 0.0)
        np.testing.assert_allclose(cmd.position, state.position, rtol=0, atol=2e-6)
        ref = g.ref.messages[-1].pose
        mid = kin.forward_closed_form(np.zeros(3), np.asarray(state.position))
        assert abs(ref.position.x - mid[0]) < 1e-9 and abs(ref.position.y - mid[1]) < 1e-9
    finally:
        g.close()


def test_move_with_the_fine_stage_settles_in_the_nanometre_band(tmp_path: Path) -> None:
    """The whole dual stage in lockstep (1 kHz): simulator with coarse axes, kinematics, fine
    controller (hinf, scheduled through coarse/state), coordinator. A move of 0.2 mm, -0.1 mm, 2
    deg ends inside the default band (20 nm, 20 nm, 1 urad) and the fine stage never reaches its
    amplifier limits."""
    rate = 1000.0
    sim = {
        'clock_mode': 'lockstep',
        'rate_hz': rate,
        'duration_s': 0.0,
        'coarse_axes': True,
        'command_timeout_s': 5.0,
        'wait_subscribers': ['scales:1'],
        'wait_publishers': ['fine/voltage_cmd:1'],
    }
    specs = [
        NodeSpec(
            'plant_simulator',
            'micro_platform_sim.plant_simulator',
            sim,
            [config_file('plant_simulator.yaml')],
            lifecycle=True,
        ),
        NodeSpec('kinematics', 'micro_platform_control.nodes.kinematics', {}, use_sim_time=True),
        NodeSpec(
            'fine_controller',
            'micro_platform_control.nodes.fine_controller',
            {'controller': 'hinf', 'rate_hz': rate},
            [config_file('fine_controller.yaml')],
            use_sim_time=True,
            lifecycle=True,
        ),
        NodeSpec(
            'coordinator',
            'micro_platform_control.nodes.coordinator',
            {'rate_hz': rate},
            use_sim_time=True,
        ),
    ]
    domain, lock = test_domain_id()
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path)
    probe = Probe(domain)
    client = ActionClient(probe.node, MoveTo, 'move_to')
    from micro_platform_interfaces.msg import VoltageCommand

    volts = probe.collect(VoltageCommand, 'fine/voltage_cmd', CONTROL_QOS)
    diag = probe.collect(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    try:
        probe.wait_for(client.server_is_ready, timeout_s=60.0, what='the move_to action server')

        probe.wait_for(
            lambda: coordinator_has_samples(diag.messages),
            timeout_s=60.0,
            what='the coordinator receiving coarse/state and pose (its diagnostics)',
        )
        # this probe's voltage subscription matched before the move (one sample is enough)
        probe.wait_for(lambda: len(volts) > 0, timeout_s=60.0, what='fine/voltage_cmd samples')
        goal = MoveTo.Goal()
        goal.target = pose_to_msg((2e-4, -1e-4, math.radians(2.0)))
        goal.tolerance = [0.0, 0.0, 0.0]  # the defaults: 20 nm, 20 nm, 1 urad
        future = client.send_goal_async(goal)
        probe.wait_for(future.done, timeout_s=30.0, what='the goal response')
        handle = future.result()
        assert handle.accepted
        n0 = len(volts)
        res_future = handle.get_result_async()
        probe.wait_for(res_future.done, timeout_s=240.0, what='the move result')
        res = res_future.result()
        assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
        assert np.all(np.abs(res.result.final_error) <= [20e-9, 20e-9, 1e-6])
        during = np.array([m.volts for m in volts.messages[n0:]])
        assert during.size and np.all((during > 0.0) & (during < 10.0))
    except AssertionError as exc:
        logs = '\n'.join(f'--- {n}:\n{graph.log_text(n)[-1500:]}' for n in graph.procs)
        raise AssertionError(f'{exc}\n{logs}') from None
    finally:
        client.destroy()
        probe.close()
        graph.stop()
        lock.close()
