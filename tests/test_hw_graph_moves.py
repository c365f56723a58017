"""The dual stage through the hardware bridge and the device emulator (hardware in the loop), real
processes.

Graph: device_emulator (lockstep, with its coarse drives: ``--coarse --coarse-nonideal``) over UDP
127.0.0.1, hardware_bridge (trigger ``command``, device clock, ``coarse_axes``), kinematics,
fine_controller (hinf, 1 kHz), coordinator and recorder, as ``micro-platform run --hardware
emulator --experiment moves --clock lockstep`` starts them
(:func:`micro_platform_bringup.hw_run.run_hw_graph`).

1. The move schedule (its first 3 moves, ``N_MOVES``) through HIL, measured with ``micro-platform
   analyze --json``, against the simulator run of the same schedule
   (:func:`micro_platform_control.dual_stage_sim.run_moves`, lockstep, the same coarse model and
   non-idealities, fine stage without hysteresis or scale noise as in the graph's simulator).
   Compared by :func:`micro_platform_control.analysis.move_agreement.compare_move_tables` with the
   emulator's tolerance: every move ends inside the band (20 nm, 20 nm, 1 urad), as in the
   simulator; the final errors agree within one scale count of the emulator (5 nm for x, y; for
   alpha two counts of s3 - s2 over the scale radius, 0.32 urad), because the emulator's scales
   quantise to 5 nm and the simulator's do not; the settle times agree within 5 ms (the 20 nm band
   is 4 counts wide, so the last band entry can move by a few samples when the pose crosses it
   slowly; measured: within +/-2 ms on the 31 moves of the 50-move run before its fault,
   docs/dual_stage.md section 9); the stroke peaks within 0.01 (measured: 0.001).
2. A stalled coarse axis (emulator fault ``--coarse-stall 3``) aborts the ``move_to`` goal (an
   rclpy action client) with the reason, and the fine stage ends at its safe voltage (5 V, the
   bias, the bridge's safe voltage in HIL).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.graph

CLI = [
    sys.executable,
    '-c',
    'import sys; from micro_platform_control.cli import main; sys.exit(main(sys.argv[1:]))',
]
BAND = np.array([20e-9, 20e-9, 1e-6])
#: The first moves of the graph's schedule (the corner, the full diagonal, one random move): the
#: longest coarse travel and the largest fine stroke of the schedule, at a third of its run time on
#: a shared machine.
N_MOVES = 3


def _domain():  # noqa: ANN202
    from micro_platform_bringup.graph import free_domain_id

    ids = list(range(170, 220))  # the hardware suites' ROS_DOMAIN_ID range
    shift = (os.getpid() + 7) % len(ids)
    return free_domain_id(ids[shift:] + ids[:shift])


def test_hil_moves_agree_with_the_simulator(tmp_path: Path) -> None:
    """Per move: final error inside the band and within one scale count of the simulator's; settle
    time within 5 ms of the simulator's; no voltage at the amplifier limits in the whole run (0
    saturated samples); no bad frame on the link, no rejected coarse command."""
    from micro_platform_bringup.hw_run import run_hw_graph
    from micro_platform_control.analysis.move_agreement import (
        MoveRow,
        compare_move_tables,
        emulator_tolerance,
    )
    from micro_platform_control.dual_stage_sim import (
        GRAPH_SETTLE_WINDOW_S,
        move_schedule,
        run_moves,
    )

    domain, lock = _domain()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    try:
        res = run_hw_graph(
            controller='hinf',
            out=tmp_path / 'hil',
            mode='hil',
            experiment='moves',
            timeout_s=1500.0,
            moves=N_MOVES,
            log=lambda m: None,
            domain_id=domain,
        )
    finally:
        lock.close()
    assert res['emulator']['bad_frames'] == 0 and res['emulator']['auth_failures'] == 0
    assert (
        res['bridge'].get('coarse_rejected') == '0'
        and res['bridge'].get('coarse_readback_mismatches') == '0'
    )
    out = subprocess.run(
        [*CLI, 'analyze', str(tmp_path / 'hil'), '--json'],
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    hil = json.loads(out.stdout)['moves']
    from micro_platform_control.analysis.run import load_run

    volts = load_run(tmp_path / 'hil', need_volts=True).volts  # the whole run, start-up included
    assert volts.size and np.all((volts > 0.0) & (volts < 10.0)), (
        'the fine stage reached its amplifier limits'
    )
    schedule = move_schedule(N_MOVES)
    ref = run_moves(
        list(schedule.targets),
        fine_nonideal=False,
        coarse_nonideal=True,
        settle_window_s=GRAPH_SETTLE_WINDOW_S,
    )
    assert len(hil) == len(schedule.targets) == len(ref.moves)
    for move in hil:
        assert np.all(np.abs(move['final_error']) <= BAND), move
        assert move['fine_stroke_peak'] < 1.0  # never at the amplifier limits
    # per move: final error within one scale count, settle within 5 ms, the same saturated samples
    # (none, checked above on the whole run), stroke peak within 0.01 (module docstring)
    agreement = compare_move_tables(
        [MoveRow.from_dict(m) for m in hil],
        [MoveRow.from_record(m) for m in ref.moves],
        tolerance=emulator_tolerance(),
        labels=('hil', 'simulator'),
    )
    print('\n'.join(agreement.format()))
    assert agreement.ok, agreement.failures


def test_hil_stalled_coarse_axis_aborts_the_goal_and_leaves_the_fine_stage_safe(
    tmp_path: Path,
) -> None:
    """Emulator fault: coarse axis 3 jammed from the start. A 10 deg goal is accepted, then aborted
    with "coarse axis 3 stalled"; afterwards the coarse set-points are held (velocity 0) and the
    fine voltages come back to the safe 5 V within 0.05 V (the fine reference is mid-stroke: X_f =
    0 needs V = bias)."""
    from action_msgs.msg import GoalStatus
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.action import ActionClient

    from graph_helpers import Probe, coordinator_has_samples, start_graph
    from micro_platform_bringup.hw_run import HIL_MOVES_EMULATOR_ARGS, hw_specs
    from micro_platform_control.nodes.conversions import CONTROL_QOS, DIAGNOSTICS_QOS, pose_to_msg
    from micro_platform_hw.emulator_process import start_emulator
    from micro_platform_interfaces.action import MoveTo
    from micro_platform_interfaces.msg import CoarseCommand, VoltageCommand

    domain, lock = _domain()
    emu = start_emulator(
        '--stepping',
        'lockstep',
        *HIL_MOVES_EMULATOR_ARGS,
        '--coarse-stall',
        '3',
        '--coarse-stall-after-s',
        '0',
        max_run_s=600,
    )
    specs = hw_specs(
        address=emu.address,
        controller='hinf',
        out=tmp_path / 'bag',
        mode='hil',
        experiment='moves',
        bridge_params={'link_key_file': emu.key_file},
        moves=0,
    )  # goals from the action client only
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path / 'logs')
    probe = Probe(domain)
    client = ActionClient(probe.node, MoveTo, 'move_to')
    poses = probe.collect(PoseStamped, 'pose', CONTROL_QOS)  # the bridge waits for this reader too
    volts = probe.collect(VoltageCommand, 'fine/voltage_cmd', CONTROL_QOS)
    cmds = probe.collect(CoarseCommand, 'coarse/position_cmd', CONTROL_QOS)
    diag = probe.collect(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)

    def bridge_values() -> dict[str, str]:
        for msg in reversed(diag.messages):
            for st in msg.status:
                if st.name.endswith('/hardware_bridge'):
                    return {kv.key: kv.value for kv in st.values}
        return {}

    try:
        probe.wait_for(client.server_is_ready, timeout_s=120.0, what='the move_to action server')
        probe.wait_for(
            lambda: len(poses) > 50, timeout_s=120.0, what='the HIL loop running (pose samples)'
        )
        # goals are rejected until the coordinator has both coarse/state and pose
        probe.wait_for(
            lambda: coordinator_has_samples(diag.messages),
            timeout_s=60.0,
            what='the coordinator receiving coarse/state and pose (its diagnostics)',
        )
        goal = MoveTo.Goal()
        goal.target = pose_to_msg((0.0, 0.0, math.radians(10.0)))
        goal.tolerance = [0.0, 0.0, 0.0]
        future = client.send_goal_async(goal)
        probe.wait_for(future.done, timeout_s=60.0, what='the goal response')
        handle = future.result()
        assert handle.accepted
        result = handle.get_result_async()
        probe.wait_for(result.done, timeout_s=300.0, what='the goal result')
        res = result.result()
        assert res.status == GoalStatus.STATUS_ABORTED, res.result.message
        assert res.result.message.startswith('coarse axis 3 stalled'), res.result.message
        n = len(volts)
        probe.wait_for(
            lambda: len(volts) > n + 400, timeout_s=300.0, what='0.4 s of samples after the abort'
        )
        tail = np.array([m.volts for m in volts.messages[-50:]])
        assert np.all(np.abs(tail - 5.0) <= 0.05), (tail[-1], bridge_values())
        n_diag = len(diag)
        probe.wait_for(
            lambda: len(diag) > n_diag + 3,
            timeout_s=30.0,
            what='bridge diagnostics after the abort',
        )
        values = bridge_values()
        assert values.get('state') == 'RUNNING', (
            values
        )  # no fault: the fine stage is held by its law
        applied = np.array(json.loads(values['output_v']))
        assert np.all(np.abs(applied - 5.0) <= 0.05), values
        held = cmds.messages[-20:]
        assert all(np.all(np.asarray(m.velocity) == 0.0) for m in held)
        assert all(
            np.array_equal(np.asarray(m.position), np.asarray(held[0].position)) for m in held
        )
    except AssertionError as exc:
        logs = '\n'.join(f'--- {n}:\n{graph.log_text(n)[-1500:]}' for n in graph.procs)
        raise AssertionError(f'{exc}\n{logs}') from None
    finally:
        client.destroy()
        probe.close()
        graph.stop()
        emu.stop()
        lock.close()
