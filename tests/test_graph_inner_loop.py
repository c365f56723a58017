"""Real time with the inner loop, as real processes: the bag of a run analyses to the predicted
Index.

Both hosts of the inner loop are run as ``micro-platform run`` starts them: the simulator
(``--clock realtime``) and the hardware bridge with the device emulator on the wall clock
(``--hardware emulator``). The bag is measured by the same analysis as ``micro-platform analyze``;
the prediction is the offline closed loop of the same law with its design delay (one sample).

Tolerance: +/-25 % on the Index, for a shared 2-core machine (load 10-20 while these were written):
the loop holds its deadlines (checked through the ``realtime`` block), but the telemetry reaches
the bag through DDS and a Python recorder at normal priority, and a sample it loses near a band
crossing moves a settling time by 1 ms of 18 (5.5 % of the Index). With telemetry published in 20
ms bursts the recorder lost 8-35 % of the samples; in 5 ms bursts, none (2510 of 2510). Measured
(load 10): simulator 0.444, bridge + emulator 0.467, against 0.433.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from graph_helpers import await_telemetry_until, start_graph, test_domain_id
from micro_platform_bringup.graph import sim_graph
from micro_platform_bringup.hw_run import shifted_schedule_file
from micro_platform_bringup.realtime_graph import (
    REALTIME_GRAPH_ENV,
    inner_loop_hw_specs,
    start_device,
)
from micro_platform_control.experiments import paper_steps
from micro_platform_control.realtime.session import predicted_index
from micro_platform_hw.emulator import EmulatorConfig

pytestmark = pytest.mark.graph

LAW = 'hinf_d1'
TOLERANCE = 0.25


def _analyse(bag) -> dict:  # noqa: ANN001
    out = subprocess.run(
        [sys.executable, '-m', 'micro_platform_control.cli', 'analyze', str(bag), '--json'],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _check(report: dict, *, scale_resolution_m: float | None = None) -> None:
    predicted = predicted_index(
        LAW,
        rate_hz=1000.0,
        schedule=paper_steps(hold_s=0.15),
        scale_resolution_m=scale_resolution_m,
    )
    index = next(iter(report['index'].values()), None)
    assert index is not None, report
    assert index == pytest.approx(predicted, rel=TOLERANCE), (index, predicted, report['realtime'])
    rt = report['realtime']
    assert rt is not None and rt['rate_hz'] == 1000.0
    assert rt['samples'] > 1000
    assert rt['deadline_misses'] <= 0.02 * rt['samples'], rt
    assert 0.0 < rt['period_jitter_p99_s'] < 1e-3, rt


def test_simulator_inner_loop_run_analyses_to_the_predicted_index(tmp_path) -> None:  # noqa: ANN001
    domain, lock = test_domain_id()
    schedule = shifted_schedule_file(tmp_path / 'schedule.yaml', shift_s=1.0)
    bag = tmp_path / 'bag'
    specs = sim_graph(
        controller=LAW,
        out=bag,
        clock_mode='realtime',
        experiment_file=str(schedule),
        inner_loop=True,
        fifo_priority=50,
        extra_params={'plant_simulator': {'duration_s': paper_steps().duration_s + 2.0}},
    )
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path / 'logs')
    try:
        assert graph.wait_for_exit('plant_simulator', timeout_s=120.0) == 0, graph.log_text(
            'plant_simulator'
        )
        graph.wait_for_exit('experiment', timeout_s=30.0)
    finally:
        graph.stop()
        lock.close()
    _check(_analyse(bag))


def _bridge_run(tmp_path) -> dict:  # noqa: ANN001
    """One run of the real-time bridge graph against the emulator; its bag's analysis."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    domain, lock = test_domain_id()
    schedule = shifted_schedule_file(tmp_path / 'schedule.yaml', shift_s=1.0)
    bag = tmp_path / 'bag'
    address, stop_device, key_file = start_device('emulator', max_run_s=180.0, fifo_priority=50)
    try:
        specs = inner_loop_hw_specs(
            address=address,
            controller=LAW,
            out=bag,
            experiment_file=str(schedule),
            fifo_priority=50,
            bridge_params={'link_key_file': key_file},
        )
        graph = start_graph(
            specs, domain_id=domain, log_dir=tmp_path / 'logs', env=REALTIME_GRAPH_ENV
        )
        try:
            assert graph.wait_for_exit('experiment', timeout_s=120.0) == 0, graph.log_text(
                'hardware_bridge'
            )
            await_telemetry_until(domain, time.time())
            graph.stop_node(
                'recorder', timeout_s=30.0
            )  # the bag ends here, after the recorder's backlog
        finally:
            graph.stop()
            lock.close()
    finally:
        stop_device()
    return _analyse(bag)


def test_bridge_inner_loop_with_the_emulator_analyses_to_the_predicted_index(tmp_path) -> None:  # noqa: ANN001
    """Through the emulator the loop reads whole 5 nm counts of its scales, so the prediction does
    too (0.4524 instead of 0.4333; tests/test_realtime_device_path.py).

    A deadline miss here is the host's (the emulator runs SCHED_FIFO and the bare loop misses at
    the same moments): the late frame reaches the device after its next sample instant, so the
    plant holds the previous codes one sample longer and the answer repeats or skips a sample;
    a miss in a step's transient costs that step most of its Index. A run with more than 0.5 % of
    its samples late is a run the loop did not hold (22-94 misses of 3300-3600 gave 0.68-0.94),
    not a wrong Index: up to three runs are made and the first that held is judged; the test
    fails if none did, with the late counts.
    """
    attempts = []
    for attempt in range(3):
        report = _bridge_run(tmp_path / f'run{attempt}')
        rt = report['realtime']
        assert rt is not None, report
        attempts.append(rt)
        if rt['deadline_misses'] <= 0.005 * rt['samples']:
            break
    else:
        pytest.fail(f'the loop did not hold in any of 3 runs (machine loaded): {attempts}')
    _check(report, scale_resolution_m=EmulatorConfig().resolution_m)
