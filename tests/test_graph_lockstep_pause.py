"""Lockstep under a stalled node: a sample never advances without its answer.

Real processes (the graph of ``micro-platform run``, lockstep, paper steps, hinf at 1 kHz); the
fine controller is stopped with SIGSTOP mid-run, as a loaded machine or a debugger stops a process:

* stopped for 1.5 s (three times the simulator's ``command_timeout_s`` of 0.5 s) and continued:
  the run still equals the offline closed loop to 1e-9 (the comparison of
  ``test_graph_lockstep.py``), and the simulator reported the wait (``command_timeouts`` >= 1,
  no late command). A simulator that advanced a sample without its answer after
  ``command_timeout_s`` (the earlier design) fails the comparison: the plant steps with a held
  voltage and the answers that follow are late.
* stopped for good: the simulator exits with code 3 after ``lockstep_abort_s`` (3 s here), naming
  the missing answer.
"""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import pytest
from rosgraph_msgs.msg import Clock as ClockMsg

from graph_helpers import Probe, start_graph, test_domain_id
from micro_platform_bringup.graph import sim_graph
from micro_platform_control.nodes.conversions import CLOCK_QOS
from test_graph_lockstep import assert_equals_offline_closed_loop, read_run_topics

pytestmark = pytest.mark.graph

#: How long the fine controller is stopped (s of wall time): 3x the simulator's 0.5 s
#: command_timeout_s.
PAUSE_S = 1.5


def _stop_controller_mid_run(graph, domain: int) -> int:  # noqa: ANN001 (Graph)
    """Wait (events: the graph clock) until the run is 10 ms of simulated time in (the first
    ``/clock`` after sample 0), then SIGSTOP the fine controller; returns its pid. Early, because
    the probe sees the clock late on a loaded machine and the paper's steps last 0.46 s: stopped
    at 0.1 s, a run once ended before the signal."""
    with Probe(domain, name='pause_probe') as probe:
        clock = probe.collect(ClockMsg, '/clock', CLOCK_QOS)
        probe.wait_for(
            lambda: any(
                m.clock.sec * 10**9 + m.clock.nanosec >= 10_000_000 for m in clock.messages
            ),
            timeout_s=240.0,
            what='the lockstep run at 10 ms of simulated time',
        )
        pid = graph.procs['fine_controller'].pid
        os.kill(pid, signal.SIGSTOP)
    return pid


def _final_simulator_status(run: dict) -> dict[str, str]:
    statuses = [
        st
        for _, m in run['/diagnostics']
        for st in m.status
        if st.name == '/platform/plant_simulator'
    ]
    return {kv.key: kv.value for kv in statuses[-1].values}


def test_a_stopped_controller_delays_the_lockstep_run_but_does_not_change_it(
    tmp_path: Path,
) -> None:
    """SIGSTOP for 1.5 s, SIGCONT: the bag still equals the offline closed loop to 1e-9."""
    domain, lock = test_domain_id()
    out = tmp_path / 'bag'
    graph = None
    try:
        graph = start_graph(sim_graph(out=out), domain_id=domain, log_dir=tmp_path / 'logs')
        pid = _stop_controller_mid_run(graph, domain)
        try:
            time.sleep(PAUSE_S)  # the stimulus: how long the process stays stopped
        finally:
            os.kill(pid, signal.SIGCONT)
        assert graph.wait_for_exit('plant_simulator', timeout_s=300.0) == 0
        log = graph.log_text('plant_simulator')
    finally:
        if graph is not None:
            graph.stop()
        lock.close()
    run = read_run_topics(out)
    assert_equals_offline_closed_loop(run)
    assert re.search(r'sample \d+ has no fine/voltage_cmd after 0\.5 s: still waiting', log), log
    final = _final_simulator_status(run)
    assert int(final['command_timeouts']) >= 1  # the pause was seen (one per waiting sample)
    assert final['late_commands'] == '0' and final['finished'] == 'true'


def test_a_controller_that_stays_stopped_ends_the_lockstep_run_naming_the_missing_answer(
    tmp_path: Path,
) -> None:
    """SIGSTOP for good: the simulator exits with code 3 after lockstep_abort_s (3 s), naming
    fine/voltage_cmd."""
    domain, lock = test_domain_id()
    graph = None
    pid = None
    try:
        specs = sim_graph(
            include=('plant_simulator', 'kinematics', 'fine_controller', 'experiment'),
            # a 5 s schedule: the stop comes long before its end, however late the probe is
            extra_params={'plant_simulator': {'lockstep_abort_s': 3.0, 'duration_s': 5.0}},
        )
        graph = start_graph(specs, domain_id=domain, log_dir=tmp_path / 'logs')
        pid = _stop_controller_mid_run(graph, domain)
        stopped_at = time.monotonic()
        code = graph.wait_for_exit('plant_simulator', timeout_s=120.0, fail_on_death=False)
        waited_s = time.monotonic() - stopped_at
        log = graph.log_text('plant_simulator')
    finally:
        if pid is not None:
            os.kill(pid, signal.SIGCONT)
        if graph is not None:
            graph.stop()
        lock.close()
    assert code == 3, log
    assert re.search(
        r'lockstep: sample \d+ got no fine/voltage_cmd within 3 s \(lockstep_abort_s\)', log
    ), log
    assert waited_s >= 3.0 - 0.5  # not before the limit (the stop came at most one sample late)
