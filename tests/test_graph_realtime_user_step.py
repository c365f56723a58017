"""The user's path in real time: the real-time graph on the simulated device, one pose_cmd step of 1 um sent
from a separate process as ``ros2 topic pub --once`` sends it, and the recorded bag.

Started with the project's launcher exactly as ``sim.launch.py clock_mode:=realtime`` and ``micro-platform run
--clock realtime`` start it (``sim_graph(inner_loop=True)``: the fine loop in the simulator's inner loop,
SCHED_FIFO, the fine_controller built in the simulator's process; the real-time graph environment).

Checked from the bag (``micro-platform analyze``): the command reaches the loop within
:data:`MAX_COMMAND_LATENCY_S` (DDS and the fine_controller's callback, off the hot path; measured as the
delay of the response's onset against the prediction's), and from then on the x step settles as the offline
closed loop of the same law with its design delay of one sample predicts (``control.table2.run_law``,
``extra_delay_samples=1``), within +/-3 ms (3 samples: the telemetry is recorded through DDS on a loaded 2-core
machine, and a loop sample skipped by a hypervisor stall near the band crossing moves the settling time by a
sample or two; the simulated device's loop itself reproduces the prediction to 1.00x, docs/benchmarks.md), the
overshoot within
2 points of the prediction, and no limit cycle: after settling, the peak-to-peak of x over the last 0.3 s is
below 2 % of the step (the settling band's width; the limit cycle seen before the inner loop was +/-120 um for
a 1 um step).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray

from graph_helpers import Probe, await_telemetry_until, start_graph, test_domain_id
from micro_platform_bringup.graph import sim_graph
from micro_platform_bringup.realtime_graph import REALTIME_GRAPH_ENV
from micro_platform_control.analysis.run import load_run
from micro_platform_control.control.laws import design_laws
from micro_platform_control.control.table2 import run_law
from micro_platform_control.experiments import StepSchedule
from micro_platform_control.nodes.conversions import CONTROL_QOS
from micro_platform_control.plant import PlantParameters

pytestmark = pytest.mark.graph

LAW = 'hinf_d1'
RATE_HZ = 1000.0
STEP_M = 1e-6
ONSET = 0.05
#: The hand-sent command reaches the loop through DDS and the fine_controller (a normal-priority Python node):
#: measured 24 ms after the recorder logged it at load 10. Bounded here, and taken out of the settling time.
MAX_COMMAND_LATENCY_S = 0.1
HERE = Path(__file__).resolve().parent


def _onset_s(t_s: np.ndarray, x_m: np.ndarray, t_cmd_s: float) -> float:
    """Time from the command to the first sample past 5 % of the step."""
    moved = (t_s >= t_cmd_s) & (x_m > ONSET * STEP_M)
    return float(t_s[moved][0] - t_cmd_s) if moved.any() else float('nan')


def _predicted() -> tuple[float, float, float]:
    """(settling time s, overshoot %, onset s) of a 1 um x step, offline, one sample of computation delay."""
    params = PlantParameters()
    laws = design_laws(loop_rate_hz=RATE_HZ, params=params, names=(LAW,))
    schedule = StepSchedule.from_rows([(0.01, STEP_M, 0.0, 0.0)], duration_s=0.4)
    run = run_law(LAW, laws, schedule=schedule, params=params, extra_delay_samples=1)
    m = run.metrics['x']
    onset = _onset_s(run.result.times_s, run.result.outputs[:, 0], 0.01)
    return float(m.settling_time_s), float(m.overshoot_pct), onset


def test_one_step_sent_by_hand_settles_as_predicted_without_limit_cycle(tmp_path: Path) -> None:
    domain, lock = test_domain_id()
    bag = tmp_path / 'bag'
    specs = sim_graph(controller=LAW, out=bag, clock_mode='realtime', rate_hz=RATE_HZ,
                      include=('plant_simulator', 'recorder'), inner_loop=True, fifo_priority=50,
                      extra_params={'plant_simulator': {'duration_s': 0.0}})
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path / 'logs', env=REALTIME_GRAPH_ENV)
    try:
        with Probe(domain) as probe:
            timing = probe.collect(Float64MultiArray, 'realtime/timing', CONTROL_QOS)
            probe.wait_for(lambda: len(timing) >= 1, timeout_s=90.0, what='the inner loop running')
        env = {**graph.env}
        # 2 subscribers: the fine_controller and the recorder (ros2 topic pub --once -w 2)
        out = subprocess.run([sys.executable, str(HERE / 'pose_cmd_once.py'), str(STEP_M), '0', '0', '2'], env=env,
                             capture_output=True, text=True, timeout=60)
        assert out.stdout.strip() == 'SENT', out.stderr
        await_telemetry_until(domain, time.time() + 0.6)     # 0.6 s of the response recorded at least
        graph.stop_node('recorder')
    finally:
        graph.stop()
        lock.close()
    report = subprocess.run([sys.executable, '-m', 'micro_platform_control.cli', 'analyze', str(bag), '--json'],
                            capture_output=True, text=True, timeout=120)
    assert report.returncode == 0, report.stderr
    steps = [s for s in json.loads(report.stdout)['steps'] if s['axis'] == 'x']
    assert len(steps) == 1, report.stdout
    settling, overshoot, onset = _predicted()
    step = steps[0]
    run = load_run(str(bag))
    t_cmd = step['t_cmd_s']
    latency = _onset_s(run.pose_t_s, run.pose[:, 0], t_cmd) - onset   # command path: sent -> in the loop
    tail = run.pose[(run.pose_t_s > t_cmd + 0.3) & (run.pose_t_s <= t_cmd + 0.6), 0]
    p2p = float(np.ptp(tail)) if tail.size else float('nan')
    summary = (f'settling {step["settling_time_s"]} s from the command, {latency * 1e3:.1f} ms of it the command '
               f'path (predicted {settling:.4f} s from the loop\'s taking it), overshoot {step["overshoot_pct"]} % '
               f'(predicted {overshoot:.2f}), peak-to-peak after settling {p2p * 1e9:.1f} nm over {tail.size} '
               f'samples; {json.loads(report.stdout)["realtime"]}')
    print(summary)
    assert step['settling_time_s'] is not None, summary
    assert 0.0 <= latency < MAX_COMMAND_LATENCY_S, summary
    assert step['settling_time_s'] - latency == pytest.approx(settling, abs=3e-3), summary
    assert step['overshoot_pct'] == pytest.approx(overshoot, abs=2.0), summary
    assert tail.size > 250, summary
    assert p2p < 0.02 * STEP_M, summary
