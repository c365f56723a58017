"""The fine controller's pairing on the simulated clock, as a real process fed by the test's node.

In lockstep every message of a sample carries its stamp; the offline run
(``dual_stage_sim.run_moves``) answers sample k with the reference for k mapped with the coarse
positions of k. The fine_controller process (``use_sim_time``, hinf at 1 kHz) is sent samples whose
messages arrive in the worst order (pose first, then the reference, then the coarse state):

* a pose sample is answered only once its ``move/reference`` *and* its ``coarse/state`` are in,
  exactly once, stamped with the sample;
* a ``move/reference`` whose stroke, mapped with the coarse positions held when it arrives, is far
  outside the fine stroke (the coarse state of its own sample is not there yet) is not rejected.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState

from graph_helpers import Probe, start_graph, test_domain_id
from micro_platform_bringup.graph import NodeSpec, config_file
from micro_platform_control.kinematics import Geometry, forward_closed_form
from micro_platform_control.nodes.conversions import (
    COMMAND_QOS,
    CONTROL_PUB_QOS,
    CONTROL_QOS,
    ns_to_stamp,
    pose_stamped,
)
from micro_platform_interfaces.msg import VoltageCommand

pytestmark = pytest.mark.graph

DT_NS = 1_000_000
#: A coarse offset on leg 3 that no fine stroke covers (the piezo stroke is tens of um).
FAR_M = 200e-6


def _coarse_state(positions: np.ndarray, t_ns: int) -> JointState:
    msg = JointState()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.name = ['coarse_1', 'coarse_2', 'coarse_3']
    msg.position = [float(v) for v in positions]
    msg.velocity = [0.0, 0.0, 0.0]
    return msg


def test_a_pose_waits_for_its_reference_and_its_coarse_state(tmp_path: Path) -> None:
    """Pose k first: no answer until the reference and the coarse state of k are in, then one."""
    domain, lock = test_domain_id()
    spec = NodeSpec(
        'fine_controller',
        'micro_platform_control.nodes.fine_controller',
        {'controller': 'hinf', 'rate_hz': 1000.0},
        [config_file('fine_controller.yaml')],
        use_sim_time=True,
        lifecycle=True,
    )
    graph = None
    try:
        graph = start_graph([spec], domain_id=domain, log_dir=tmp_path)
        with Probe(domain, name='pairing_probe') as probe:
            node = probe.node
            pose_pub = node.create_publisher(PoseStamped, 'pose', CONTROL_PUB_QOS)
            ref_pub = node.create_publisher(PoseStamped, 'move/reference', COMMAND_QOS)
            coarse_pub = node.create_publisher(JointState, 'coarse/state', CONTROL_PUB_QOS)
            volts = probe.collect(VoltageCommand, 'fine/voltage_cmd', CONTROL_QOS)
            probe.wait_for(
                lambda: (
                    min(
                        pose_pub.get_subscription_count(),
                        ref_pub.get_subscription_count(),
                        coarse_pub.get_subscription_count(),
                    )
                    >= 1
                    and node.count_publishers('fine/voltage_cmd') >= 1
                ),
                timeout_s=120.0,
                what='the fine controller matched on every topic',
            )
            nominal = Geometry().nominal_coarse()
            here = np.zeros(3)
            # sample 1 in order: coarse state, reference, pose -> answered
            coarse_pub.publish(_coarse_state(nominal, DT_NS))
            ref_pub.publish(pose_stamped(here, DT_NS))
            pose_pub.publish(pose_stamped(here, DT_NS))
            probe.wait_for(lambda: len(volts) == 1, timeout_s=30.0, what='the answer to sample 1')
            # sample 2 in the worst order; its coarse positions are far from those of sample 1
            # (the pose of the platform at mid-stroke there: mapped with the coarse positions of
            # sample 1 it is 200 um of leg 3 away, far outside the stroke; with its own, at 0)
            far = nominal + np.array([0.0, 0.0, FAR_M])
            there = forward_closed_form(np.zeros(3), far)
            pose_pub.publish(pose_stamped(there, 2 * DT_NS))
            probe.spin(0.5)  # a window in which no answer may come
            assert len(volts) == 1, 'sample 2 answered before its reference and coarse state'
            ref_pub.publish(pose_stamped(there, 2 * DT_NS))
            probe.spin(0.5)
            assert len(volts) == 1, 'sample 2 answered before its coarse state'
            coarse_pub.publish(_coarse_state(far, 2 * DT_NS))
            probe.wait_for(lambda: len(volts) == 2, timeout_s=30.0, what='the answer to sample 2')
            probe.spin(0.2)
        log = graph.log_text('fine_controller')
    finally:
        if graph is not None:
            graph.stop()
        lock.close()
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in volts.messages]
    assert stamps == [DT_NS, 2 * DT_NS]  # one answer per sample, stamped with it
    assert 'move/reference rejected' not in log, log
    # the reference of sample 2 mapped with its own coarse positions: no error, so the law's output
    # stays near the bias (mapped with those of sample 1 it would be 200 um off: saturated)
    assert np.all(np.abs(np.asarray(volts.messages[1].volts) - 5.0) < 0.5), volts.messages[1].volts
