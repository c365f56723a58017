"""The user's path in real time: the real-time graph on the simulated device, one pose_cmd step of
1 um sent from a separate process as ``ros2 topic pub --once`` sends it, and the recorded bag.

Started with the project's launcher exactly as ``sim.launch.py clock_mode:=realtime`` and
``micro-platform run
--clock realtime`` start it (``sim_graph(inner_loop=True)``: the fine loop in the simulator's inner loop,
SCHED_FIFO, the fine_controller built in the simulator's process; the real-time graph environment).

The command is stamped 0.5 s ahead (a command stamped ahead takes effect at its stamp:
docs/interfaces.md), so that the bag holds the instant it took effect. A command stamped 0 takes
effect when the fine_controller gets it, and the analysis times it by the recorder's log time: on
this loaded machine those two differed by -70 to +24 ms (the recorder and the controller receive it
at different times), which would be measured as part of the step.

Checked from the bag (``micro-platform analyze``): the x step settles as the offline closed loop of
the same law with its design delay of one sample predicts (``control.table2.run_law``,
``extra_delay_samples=1``), within +/-3 ms (3 samples: the telemetry is recorded through DDS on a
loaded 2-core machine, and a loop sample skipped by a hypervisor stall near the band crossing moves
the settling time by a sample or two; the simulated device's loop itself reproduces the prediction
to 1.00x, docs/benchmarks.md), the overshoot within 2 points of the prediction, and no limit cycle:
after settling, the peak-to-peak of x over the last 0.3 s is below 2 % of the step (the settling
band's width; the limit cycle seen before the inner loop was +/-120 um for a 1 um step).
"""  # noqa: E501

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
LEAD_S = 0.5
HERE = Path(__file__).resolve().parent


def _predicted() -> tuple[float, float]:
    """(settling time s, overshoot %) of a 1 um x step, offline, with one sample of computation
    delay."""
    params = PlantParameters()
    laws = design_laws(loop_rate_hz=RATE_HZ, params=params, names=(LAW,))
    schedule = StepSchedule.from_rows([(0.01, STEP_M, 0.0, 0.0)], duration_s=0.4)
    m = run_law(LAW, laws, schedule=schedule, params=params, extra_delay_samples=1).metrics['x']
    return float(m.settling_time_s), float(m.overshoot_pct)


def test_one_step_sent_by_hand_settles_as_predicted_without_limit_cycle(tmp_path: Path) -> None:
    domain, lock = test_domain_id()
    bag = tmp_path / 'bag'
    specs = sim_graph(
        controller=LAW,
        out=bag,
        clock_mode='realtime',
        rate_hz=RATE_HZ,
        include=('plant_simulator', 'recorder'),
        inner_loop=True,
        fifo_priority=50,
        extra_params={
            'plant_simulator': {'duration_s': 0.0},
            # what analyze needs, as `ros2 bag record /platform/pose_cmd /platform/pose`:
            # all 1 kHz topics put a loaded recorder 10 s and more behind
            'recorder': {'topics': ['pose_cmd', 'pose', 'realtime/timing']},
        },
    )
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path / 'logs', env=REALTIME_GRAPH_ENV)
    try:
        with Probe(domain) as probe:
            timing = probe.collect(Float64MultiArray, 'realtime/timing', CONTROL_QOS)
            probe.wait_for(lambda: len(timing) >= 1, timeout_s=90.0, what='the inner loop running')
        env = {**graph.env}
        # 2 subscribers: the fine_controller and the recorder (ros2 topic pub --once -w 2)
        out = subprocess.run(
            [
                sys.executable,
                str(HERE / 'pose_cmd_once.py'),
                str(STEP_M),
                '0',
                '0',
                '2',
                str(LEAD_S),
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.stdout.strip() == 'SENT', out.stderr
        await_telemetry_until(
            domain, time.time() + LEAD_S + 0.65
        )  # 0.65 s of the response recorded
        graph.stop_node(
            'recorder', timeout_s=30.0
        )  # it may be seconds behind: let it record its backlog
    finally:
        graph.stop()
        lock.close()
    report = subprocess.run(
        [sys.executable, '-m', 'micro_platform_control.cli', 'analyze', str(bag), '--json'],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert report.returncode == 0, report.stderr
    steps = [s for s in json.loads(report.stdout)['steps'] if s['axis'] == 'x']
    assert len(steps) == 1, (report.stdout, report.stderr)
    settling, overshoot = _predicted()
    step = steps[0]
    run = load_run(str(bag))
    t_cmd = step['t_cmd_s']
    tail = run.pose[(run.pose_t_s > t_cmd + 0.3) & (run.pose_t_s <= t_cmd + 0.6), 0]
    p2p = float(np.ptp(tail)) if tail.size else float('nan')
    summary = (
        f'settling {step["settling_time_s"]} s (predicted {settling:.4f}), overshoot '
        f'{step["overshoot_pct"]} % '
        f'(predicted {overshoot:.2f}), peak-to-peak after settling {p2p * 1e9:.1f} nm over '
        f'{tail.size} '
        f'samples; {json.loads(report.stdout)["realtime"]}'
    )
    print(summary)
    assert step['settling_time_s'] is not None, summary
    assert step['settling_time_s'] == pytest.approx(settling, abs=3e-3), summary
    assert step['overshoot_pct'] == pytest.approx(overshoot, abs=2.0), summary
    assert tail.size > 250, summary
    assert p2p < 0.02 * STEP_M, summary
