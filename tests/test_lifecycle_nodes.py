"""fine_controller and plant_simulator are lifecycle nodes: transitions as ``ros2 lifecycle set``
makes them.

Real node processes (started unmanaged, so that the test drives every transition), and the test's
own rclpy node calling their ``change_state`` / ``get_state`` services (lifecycle_msgs). What must
hold:

* a refused law (unstable at ``rate_hz``) or a bad parameter fails ``configure``; the node stays
  ``unconfigured``, the process keeps running, the log names the value; after a fix it configures;
* configure -> activate -> deactivate -> activate works, and the states mean what they say: the
  active controller answers a pose sample with a command stamped with it, the inactive one has no
  voltage writer and answers nothing; the active simulator publishes samples, the inactive one
  none.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from micro_platform_interfaces.msg import VoltageCommand
from sensor_msgs.msg import JointState

from graph_helpers import Probe, assert_configure_refused, start_graph, test_domain_id
from micro_platform_bringup.graph import Graph, NodeSpec
from micro_platform_control.nodes.conversions import (
    CONTROL_PUB_QOS,
    CONTROL_QOS,
    pose_stamped,
    stamp_to_ns,
)

pytestmark = pytest.mark.graph

CONTROLLER = '/platform/fine_controller'
#: An empty window after the output stopped: 0.5 s is 500 periods of the 1 kHz loop (nothing may
#: arrive).
QUIET_WINDOW_S = 0.5


@pytest.fixture
def domain() -> Iterator[int]:
    domain_id, lock = test_domain_id()
    try:
        yield domain_id
    finally:
        lock.close()


def _unmanaged(name: str, module: str, params: dict, *, domain_id: int, log_dir: Path) -> Graph:
    """One node process the launcher does not bring up (``lifecycle=False``): the test drives
    it."""
    return start_graph([NodeSpec(name, module, params)], domain_id=domain_id, log_dir=log_dir)


def test_unstable_law_fails_configure_and_the_node_stays_unconfigured(
    domain: int, tmp_path: Path
) -> None:
    """The paper's PID at 1 kHz is refused at configure; with controller:=hinf the same process
    configures."""
    graph = _unmanaged(
        'fine_controller',
        'micro_platform_control.nodes.fine_controller',
        {'rate_hz': 1000.0, 'controller': 'pid'},
        domain_id=domain,
        log_dir=tmp_path,
    )
    try:
        with Probe(domain) as probe:
            assert_configure_refused(
                probe,
                graph,
                'fine_controller',
                "controller 'pid' is unstable at 1000 Hz on the nominal plant",
            )
            assert probe.change_state(CONTROLLER, 'activate') is False  # not from unconfigured
            result = probe.set_parameters(CONTROLLER, {'controller': 'hinf'})[0]
            assert result.successful, result.reason
            assert probe.change_state(CONTROLLER, 'configure') is True
            assert probe.lifecycle_state(CONTROLLER) == 'inactive'
    finally:
        codes = graph.stop()
    assert codes['fine_controller'] == 0, graph.log_text('fine_controller')


def test_controller_configure_activate_deactivate_activate(domain: int, tmp_path: Path) -> None:
    """Active: one command per pose sample, stamped with it. Inactive: no voltage writer, no
    answer."""
    graph = _unmanaged(
        'fine_controller',
        'micro_platform_control.nodes.fine_controller',
        {'rate_hz': 1000.0, 'controller': 'hinf'},
        domain_id=domain,
        log_dir=tmp_path,
    )
    try:
        with Probe(domain) as probe:
            answers = probe.collect(VoltageCommand, 'fine/voltage_cmd', CONTROL_QOS)
            volts_sub = list(probe.node.subscriptions)[-1]
            pose_pub = probe.node.create_publisher(PoseStamped, 'pose', CONTROL_PUB_QOS)

            def answered(t_ns: int) -> bool:
                return any(stamp_to_ns(m.header.stamp) == t_ns for m in answers.messages)

            def sample_answered(t_ns: int) -> None:
                probe.wait_for(
                    lambda: (
                        pose_pub.get_subscription_count() >= 1
                        and volts_sub.get_publisher_count() >= 1
                    ),
                    timeout_s=30.0,
                    what='the active controller matched (pose reader, voltage writer)',
                )
                pose_pub.publish(pose_stamped(np.zeros(3), t_ns))
                probe.wait_for(
                    lambda: answered(t_ns),
                    timeout_s=10.0,
                    what=f'the answer to the sample at {t_ns} ns',
                )

            assert probe.lifecycle_state(CONTROLLER) == 'unconfigured'
            assert probe.change_state(CONTROLLER, 'configure') is True
            assert probe.lifecycle_state(CONTROLLER) == 'inactive'
            assert probe.change_state(CONTROLLER, 'activate') is True
            assert probe.lifecycle_state(CONTROLLER) == 'active'
            sample_answered(1_000_000)

            assert probe.change_state(CONTROLLER, 'deactivate') is True
            assert probe.lifecycle_state(CONTROLLER) == 'inactive'
            probe.wait_for(
                lambda: (
                    volts_sub.get_publisher_count() == 0 and pose_pub.get_subscription_count() == 0
                ),
                timeout_s=10.0,
                what='the inactive controller without voltage writer and pose reader',
            )
            pose_pub.publish(pose_stamped(np.zeros(3), 2_000_000))
            probe.spin(QUIET_WINDOW_S)
            assert not answered(2_000_000)

            assert probe.change_state(CONTROLLER, 'activate') is True
            assert probe.lifecycle_state(CONTROLLER) == 'active'
            sample_answered(3_000_000)
            assert all(0.0 <= v <= 10.0 for m in answers.messages for v in m.volts)
            assert 'configure failed' not in graph.log_text('fine_controller')
    finally:
        codes = graph.stop()
    assert codes['fine_controller'] == 0, graph.log_text('fine_controller')


def test_simulator_bad_parameter_fails_configure_and_activation_starts_and_stops_the_samples(
    domain: int, tmp_path: Path
) -> None:
    """clock_mode:=sometimes is refused at configure (named in the log). A realtime simulator
    publishes samples only while active, and resumes after deactivate -> activate."""
    specs = [
        NodeSpec(
            'bad_simulator', 'micro_platform_sim.plant_simulator', {'clock_mode': 'sometimes'}
        ),
        NodeSpec(
            'plant_simulator',
            'micro_platform_sim.plant_simulator',
            {'clock_mode': 'realtime', 'rate_hz': 200.0, 'duration_s': 0.0},
        ),
    ]
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path)
    sim = '/platform/plant_simulator'
    try:
        with Probe(domain) as probe:
            assert_configure_refused(
                probe,
                graph,
                'bad_simulator',
                "parameter clock_mode = 'sometimes' is not one of 'realtime', 'lockstep'",
            )
            samples = probe.collect(JointState, 'scales', CONTROL_QOS)
            assert probe.change_state(sim, 'configure') is True
            assert probe.change_state(sim, 'activate') is True
            probe.wait_for(
                lambda: len(samples) >= 20, timeout_s=30.0, what='samples of the active simulator'
            )

            assert probe.change_state(sim, 'deactivate') is True
            assert probe.lifecycle_state(sim) == 'inactive'
            probe.spin(QUIET_WINDOW_S)  # what was in flight at the transition arrives
            stopped_at = len(samples)
            probe.spin(QUIET_WINDOW_S)  # 100 periods at 200 Hz
            assert len(samples) == stopped_at, 'the inactive simulator published samples'

            assert probe.change_state(sim, 'activate') is True
            probe.wait_for(
                lambda: len(samples) >= stopped_at + 20,
                timeout_s=30.0,
                what='samples after re-activation',
            )
            assert probe.change_state(sim, 'deactivate') is True
            assert probe.change_state(sim, 'cleanup') is True
            assert probe.lifecycle_state(sim) == 'unconfigured'
    finally:
        codes = graph.stop()
    assert codes == {'bad_simulator': 0, 'plant_simulator': 0}, (
        graph.log_text('plant_simulator'),
        graph.log_text('bad_simulator'),
    )
