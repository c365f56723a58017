"""Real-time mode (wall clock, like the hardware bridge): wall-clock stamps; stale and invalid pose
samples.

Timing figures (latency, missed samples) are measured in bench/bench_graph_latency.py, never
asserted here.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from micro_platform_interfaces.msg import VoltageCommand

from graph_helpers import Probe, start_graph, test_domain_id
from micro_platform_control.nodes.conversions import (
    CONTROL_QOS,
    DIAGNOSTICS_QOS,
    pose_stamped,
    stamp_to_ns,
)
from micro_platform_bringup.graph import sim_graph

pytestmark = pytest.mark.graph


def test_realtime_simulator_stamps_with_the_wall_clock_and_the_loop_answers(tmp_path) -> None:  # noqa: ANN001
    """Scales stamped with wall-clock time, increasing; commands answer them; no /clock; status
    says realtime."""
    domain, lock = test_domain_id()
    specs = sim_graph(
        controller='h2',
        clock_mode='realtime',
        include=('plant_simulator', 'kinematics', 'fine_controller'),
        extra_params={'plant_simulator': {'duration_s': 0.0}},
    )
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path)
    try:
        with Probe(domain) as probe:
            scales = probe.collect(JointState, 'scales', CONTROL_QOS)
            volts = probe.collect(VoltageCommand, 'fine/voltage_cmd', CONTROL_QOS)
            diag = probe.collect(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
            probe.wait_for(
                lambda: len(volts) > 100 and len(scales) > 100,
                timeout_s=60.0,
                what='100 scales samples and 100 commands',
            )
            stamps = [stamp_to_ns(m.header.stamp) for m in scales.messages]
            assert all(b > a for a, b in zip(stamps, stamps[1:]))
            assert (
                abs(stamps[-1] * 1e-9 - time.time()) < 30.0
            )  # wall-clock epoch time, not simulated time
            assert not probe.node.get_publishers_info_by_topic('/clock')

            def sim_status() -> dict[str, str]:
                for m in reversed(diag.messages):
                    for st in m.status:
                        if st.name == '/platform/plant_simulator':
                            return {kv.key: kv.value for kv in st.values}
                return {}

            probe.wait_for(
                lambda: int(sim_status().get('commands_received', '0')) > 0,
                timeout_s=10.0,
                what='the simulator reporting received commands',
            )
            assert sim_status()['clock_mode'] == 'realtime'
            assert int(sim_status()['answers_timed']) > 0
    finally:
        graph.stop()
        lock.close()


def test_stale_pose_holds_and_reports_and_a_nan_sample_is_answered_with_the_hold(tmp_path) -> None:  # noqa: ANN001
    """Kill the simulator: the controller reports stale (WARN) and publishes nothing (no
    integration). A pose sample with NaN then gets exactly one answer, equal to the last applied
    output, counted as rejected."""
    domain, lock = test_domain_id()
    specs = sim_graph(
        controller='hinf',
        clock_mode='realtime',
        include=('plant_simulator', 'kinematics', 'fine_controller'),
        extra_params={
            'plant_simulator': {'duration_s': 0.0},
            'fine_controller': {'stale_timeout_s': 0.1, 'diagnostics_period_s': 0.1},
        },
    )
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path)
    try:
        with Probe(domain) as probe:
            volts = probe.collect(VoltageCommand, 'fine/voltage_cmd', CONTROL_QOS)
            diag = probe.collect(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
            pose_pub = probe.node.create_publisher(PoseStamped, 'pose', CONTROL_QOS)

            def ctl() -> tuple[bytes, dict[str, str]]:
                for m in reversed(diag.messages):
                    for st in m.status:
                        if st.name == '/platform/fine_controller':
                            return st.level, {kv.key: kv.value for kv in st.values}
                return b'', {}

            probe.wait_for(lambda: len(volts) > 100, timeout_s=60.0, what='the loop running')
            graph.procs['plant_simulator'].kill()
            graph.procs['plant_simulator'].wait(timeout=10)
            probe.wait_for(
                lambda: ctl()[1].get('stale') == 'true', timeout_s=10.0, what='stale reported'
            )
            # samples already in flight when the simulator died (kinematics' backlog on a loaded
            # machine) are still answered; wait until that stream has drained, then nothing more
            # may come while stale
            deadline = time.monotonic() + 10.0
            while True:
                n = len(volts)
                probe.spin(0.3)
                if len(volts) == n or time.monotonic() > deadline:
                    break
            level, values = ctl()
            assert level == b'\x01'  # WARN
            assert values.get('stale') == 'true'
            n = len(volts)
            probe.spin(0.5)  # 5 stale periods: nothing is published while stale
            assert len(volts) == n
            held = json.loads(values['last_output_v'])
            rejected = int(values['rejected_samples'])
            probe.wait_for(
                lambda: pose_pub.get_subscription_count() >= 1, timeout_s=10.0, what='pose matched'
            )
            pose_pub.publish(pose_stamped((math.nan, 0.0, 0.0), 0))
            probe.wait_for(
                lambda: len(volts) == n + 1, timeout_s=10.0, what='one answer to the NaN sample'
            )
            np.testing.assert_array_equal(list(volts.messages[-1].volts), held)
            probe.wait_for(
                lambda: int(ctl()[1].get('rejected_samples', '0')) == rejected + 1,
                timeout_s=10.0,
                what='the NaN sample counted',
            )
    finally:
        graph.stop()
        lock.close()
