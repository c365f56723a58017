"""``micro-platform run`` in lockstep: the recorded response equals the offline closed loop, no
stray processes.

One real run (five rclpy processes, real messages, a real bag) is shared by the tests of this
module.

Reference: ``control.closed_loop.simulate`` with the same schedule (paper_steps), seed (0, no
noise), law (hinf at 1 kHz) and plant; the lockstep pipeline has zero computation delay (scales_k
-> pose_k -> volts_k, then the plant advances with volts_k held), which is exactly the offline
loop. Tolerance 1e-9 relative (the brief's): both sides do the same float64 operations except the
scales round trip s3 = y + r sin(alpha) -> alpha = asin((s3 - s2)/r) in the kinematics node, whose
round-off (~1e-16 relative) the closed loop carries along; CDR transports float64 bit-exactly.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from graph_helpers import test_domain_id

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[1]


def _pose_of(msg) -> list[float]:  # noqa: ANN001 (rosbags message)
    q = msg.pose.orientation
    return [msg.pose.position.x, msg.pose.position.y, 2.0 * np.arctan2(q.x, q.w)]


@pytest.fixture(scope='module')
def lockstep_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Run ``micro-platform run --controller hinf`` as a subprocess on a private domain; read its
    bag."""
    domain, lock = test_domain_id()
    out = tmp_path_factory.mktemp('lockstep') / 'bag'
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    cmd = [
        sys.executable,
        '-c',
        'import sys; from micro_platform_control.cli import main; sys.exit(main())',
        'run',
        '--controller',
        'hinf',
        '--out',
        str(out),
        '--no-progress',
        '--timeout-s',
        '150',
    ]
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=200, cwd=ROOT)
    finally:
        lock.close()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data: dict = {'out': out, 'domain': domain, 'stdout': proc.stdout, 'stderr': proc.stderr}
    return {**data, **read_run_topics(out)}


def read_run_topics(out: Path) -> dict[str, list]:
    """(log time, message) per topic of a lockstep steps run's bag."""
    data = {}
    with AnyReader([out]) as reader:
        conns = {c.topic: c for c in reader.connections}
        for topic in (
            '/platform/pose',
            '/platform/fine/voltage_cmd',
            '/platform/scales',
            '/platform/pose_cmd',
            '/diagnostics',
        ):
            msgs = [
                (t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages(connections=[conns[topic]])
            ]
            data[topic] = msgs
    return data


def test_lockstep_recording_equals_offline_closed_loop(lockstep_run: dict) -> None:
    """Recorded pose and voltages equal closed_loop.simulate to 1e-9 relative, sample for
    sample."""
    assert_equals_offline_closed_loop(lockstep_run)


def assert_equals_offline_closed_loop(run: dict) -> None:
    """``run``'s recorded ``pose`` and ``fine/voltage_cmd`` (rosbags messages by topic) equal
    closed_loop.simulate of the paper's steps (hinf, 1 kHz, seed 0) to 1e-9 relative, every sample
    once, in order."""
    from micro_platform_control.control.closed_loop import simulate
    from micro_platform_control.control.laws import design_laws
    from micro_platform_control.control.runtime import RuntimeController
    from micro_platform_control.experiments import paper_steps
    from micro_platform_control.simulation import NonIdealities, PlantSimulator

    dt_s = 1e-3
    schedule = paper_steps()
    ctl = RuntimeController(design_laws(loop_rate_hz=1000.0), active='hinf')
    sim = PlantSimulator(dt_s=dt_s, nonideal=NonIdealities(saturate=True, seed=0))
    ref = simulate(schedule, controller=ctl, simulator=sim, dt_s=dt_s)
    n = ref.outputs.shape[0]

    poses = run['/platform/pose']
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in poses])
    np.testing.assert_array_equal(stamps, np.arange(n) * 1_000_000)  # every sample once, in order
    y = np.array([_pose_of(m) for _, m in poses])
    scale = np.max(np.abs(ref.outputs), axis=0)
    assert np.all(scale > 0)
    rel = np.max(np.abs(y - ref.outputs), axis=0) / scale
    assert np.all(rel <= 1e-9), f'pose deviates from the offline loop by {rel} (relative per axis)'

    commands = run['/platform/fine/voltage_cmd']
    volts = np.array([list(m.volts) for _, m in commands])
    assert volts.shape == (n, 3)
    # every command names the sample it answers: command k carries pose sample k's stamp
    np.testing.assert_array_equal(
        [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in commands], stamps
    )
    assert np.max(np.abs(volts - ref.volts)) <= 1e-9 * np.max(np.abs(ref.volts))


def test_lockstep_bag_is_on_the_simulated_clock_and_complete(lockstep_run: dict) -> None:
    """Log times are simulated time (recorder on use_sim_time); the schedule and diagnostics are
    recorded."""
    from micro_platform_control.experiments import paper_steps

    schedule = paper_steps()
    log_times = np.array([t for t, _ in lockstep_run['/platform/pose']])
    assert log_times.max() <= int((schedule.duration_s + 0.01) * 1e9)  # not wall-clock epoch times
    cmds = lockstep_run['/platform/pose_cmd']
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in cmds] == [
        int(round(c.t_s * 1e9)) for c in schedule.commands
    ]
    sim_status = [
        st
        for _, m in lockstep_run['/diagnostics']
        for st in m.status
        if st.name == '/platform/plant_simulator'
    ]
    final = {kv.key: kv.value for kv in sim_status[-1].values}
    assert final['finished'] == 'true'
    assert final['command_timeouts'] == '0' and final['late_commands'] == '0'
    assert int(final['samples']) == round(schedule.duration_s / 1e-3)


def test_run_leaves_no_stray_processes(lockstep_run: dict) -> None:
    """After ``micro-platform run`` returns, no process of its domain is alive."""
    tag = f'ROS_DOMAIN_ID={lockstep_run["domain"]}'.encode()
    strays = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            environ = (entry / 'environ').read_bytes().split(b'\0')
            cmdline = (entry / 'cmdline').read_bytes()
        except OSError:
            continue
        if tag in environ and b'micro_platform' in cmdline:
            strays.append((entry.name, cmdline.replace(b'\0', b' ')[:200]))
    assert strays == []


def test_replay_of_a_lockstep_bag_fits_the_model_exactly(lockstep_run: dict) -> None:
    """The simulator is the model, so replay must fit it: > 99.99 % per axis, no delay (voltages
    paired by stamp)."""
    from micro_platform_control.analysis.replay import replay_run
    from micro_platform_control.analysis.run import load_run

    result = replay_run(load_run(lockstep_run['out']))
    assert result.delay_samples == 0
    assert np.all(result.fit_pct > 99.99), result.fit_pct
