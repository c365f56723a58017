"""Start-up is ordered by events: a pose_cmd listener started before the graph is harmless.

A listener that subscribes ``pose_cmd`` before any node of the graph exists (what ``ros2 topic
echo`` or ``ros2 bag record`` started first look like: a volatile reliable reader) used to be taken
for the controller, so the experiment published its schedule before the controller was there and
the lockstep run never started. Now the experiment waits for the readers of the nodes it needs, by
name, with every reader on the graph matched; the controller opens its voltage publisher only once
it holds the schedule; and the simulator starts when its own endpoints are matched. Here the
listener is the test's own rclpy node (a real DDS participant); the graph is the project's launcher
(:class:`micro_platform_bringup.graph.Graph`) with five node processes. The run must complete
exactly as without the listener: every sample once, no command timeout, the schedule recorded, and
the listener receives the schedule as well.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from graph_helpers import Probe, start_graph, test_domain_id
from micro_platform_bringup.graph import Graph, sim_graph
from micro_platform_control.analysis.run import load_run
from micro_platform_control.experiments import paper_steps

pytestmark = pytest.mark.graph

#: What ``ros2 topic echo`` asks for by default: reliable, volatile, keep last 10.
ECHO_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def test_early_pose_cmd_listener_does_not_stop_the_run(tmp_path: Path) -> None:
    """Listener first, then the lockstep graph: the run completes with every sample and the whole
    schedule."""
    domain, lock = test_domain_id()
    schedule = paper_steps()
    out = tmp_path / 'bag'
    try:
        with Probe(domain, name='early_listener') as probe:
            heard = probe.collect(PoseStamped, 'pose_cmd', ECHO_QOS)
            probe.spin(0.2)  # the listener exists before any node of the graph
            graph = start_graph(
                sim_graph(controller='hinf', out=out), domain_id=domain, log_dir=tmp_path / 'logs'
            )
            try:
                # the listener takes what arrives while the run goes on (it spins as ``ros2 topic
                # echo`` does); a probe that only spins after the run held the schedule unread
                # while its writer went away
                probe.wait_for(
                    lambda: _exited(graph, 'plant_simulator'),
                    timeout_s=120.0,
                    what='the end of the run',
                )
                assert graph.procs['plant_simulator'].returncode == 0, graph.log_text(
                    'plant_simulator'
                )
                probe.wait_for(
                    lambda: _exited(graph, 'experiment'),
                    timeout_s=20.0,
                    what='the experiment to exit',
                )
                assert graph.procs['experiment'].returncode == 0, graph.log_text('experiment')
                probe.wait_for(
                    lambda: len(heard) >= len(schedule.commands),
                    timeout_s=10.0,
                    what='the schedule at the early listener',
                )
            finally:
                codes = graph.stop()
            sim_log = graph.log_text('plant_simulator')
    finally:
        lock.close()
    assert codes.get('recorder') == 0, codes
    assert 'no command for sample' not in sim_log and 'exiting' not in sim_log, sim_log[-2000:]
    run = load_run(out)
    n = int(round(schedule.duration_s / 1e-3))
    np.testing.assert_allclose(run.pose_t_s, np.arange(n) * 1e-3, atol=1e-12)  # every sample once
    np.testing.assert_allclose(run.cmd_t_s, [c.t_s for c in schedule.commands], atol=1e-12)
    assert run.volts_stamped and np.array_equal(run.volts_t_s, run.pose_t_s)


def _exited(graph: Graph, name: str) -> bool:
    """Whether node ``name`` has exited; raises if another node died first (as Graph.wait_for_exit
    does)."""
    codes = graph.poll()
    for other, code in codes.items():
        assert other == name or code in (None, 0), (
            f'{other} exited with {code}:\n{graph.log_text(other)[-2000:]}'
        )
    return codes[name] is not None
