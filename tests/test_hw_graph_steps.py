"""The paper's step experiment on the hardware bridge (item 4): emulator + bridge + the graph's
nodes.

One HIL run (``hw_run --mode hil``: emulator in lockstep over UDP 127.0.0.1, bridge triggered by
commands, device clock on /clock, kinematics / fine_controller / experiment / recorder as real
processes), analysed with ``micro-platform analyze --json``, against the latency model (the offline
closed loop, which the lockstep simulator graph reproduces to 1e-9, tests/test_graph_lockstep.py)
with zero extra delay.

Tolerances: the scales quantise to 5 nm per count, i.e. 0.5 % of the 1 um steps (a measured peak
can be off by half a count = 0.25 %); alpha comes from two quantised scales over the scale radius,
so its overshoot can be off by up to 2 counts of (s3 - s2) over the step; the 2 % settling band is
4 counts wide, so the last band entry can move by a sample or two (2 ms). The Index is compared at
5 %.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from micro_platform_control.kinematics import ScaleGeometry

pytestmark = pytest.mark.graph

CLI = [
    sys.executable,
    '-c',
    'import sys; from micro_platform_control.cli import main; sys.exit(main(sys.argv[1:]))',
]


def test_hil_step_experiment_matches_the_simulator(tmp_path) -> None:  # noqa: ANN001
    """HIL bag metrics == offline closed loop (the simulator's) within the quantisation of the
    scales."""
    from micro_platform_bringup.hw_run import run_hw_graph
    from micro_platform_hw.latency_model import first_step_table
    from micro_platform_control.experiments import load_schedule

    from micro_platform_bringup.graph import free_domain_id

    ids = list(range(170, 220))  # this suite's ROS_DOMAIN_ID range
    shift = os.getpid() % len(ids)
    domain, lock = free_domain_id(ids[shift:] + ids[:shift])
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    try:
        res = run_hw_graph(
            controller='hinf',
            out=tmp_path / 'hil',
            mode='hil',
            timeout_s=150.0,
            log=lambda m: None,
            domain_id=domain,
        )
    finally:
        lock.close()
    # (the device watchdog may trip after the bridge has exited and before the emulator is stopped:
    # not checked)
    assert res['emulator']['bad_frames'] == 0
    assert all(code == 0 for code in res['exit_codes'].values()), res['exit_codes']
    out = subprocess.run(
        [*CLI, 'analyze', str(tmp_path / 'hil'), '--json'],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    analysis = json.loads(out.stdout)
    ref = first_step_table(load_schedule(res['schedule_file']), controller='hinf', delay_samples=0)
    step = {
        ax: next(s for s in analysis['steps'] if s['axis'] == ax) for ax in ('x', 'y', 'alpha')
    }
    alpha_step = abs(step['alpha']['step_size'])
    alpha_tol_pct = 2 * 5e-9 / ScaleGeometry().radius_m / alpha_step * 100
    logs = tmp_path / '.hil.logs'
    context = (
        f'analysis {analysis}, reference {ref}, bridge log:\n'
        f'{(logs / "hardware_bridge.log").read_text(errors="replace")[-2000:]}'
    )
    for i, ax in enumerate(('x', 'y', 'alpha')):
        tol = 0.6 if ax != 'alpha' else max(0.6, alpha_tol_pct)
        assert step[ax]['overshoot_pct'] == pytest.approx(ref['overshoot_pct'][i], abs=tol), (
            ax,
            context,
        )
        assert step[ax]['settling_time_s'] == pytest.approx(
            ref['settling_time_s'][i], abs=0.0021
        ), (ax, context)
    index = next(iter(analysis['index'].values()))
    assert index == pytest.approx(ref['index'], rel=0.05)
