"""Moves in analyze (SPEC section 5 ``moves`` block): closed-form settling, and a simulated
dual-stage run written to a bag by rosbags and read back by ``micro-platform analyze --json``: same
figures as the offline experiment."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import analysis_bagfactory as fac
from micro_platform_control.analysis.moves import move_metrics, parse_move_band
from micro_platform_control.dual_stage_sim import run_moves
from micro_platform_control.errors import InvalidInputError

T0_NS = 1_700_000_000 * 10**9


def test_move_settling_time_matches_the_closed_form() -> None:
    """y = target - d exp(-t/tau) on every axis: the last entry into |e| <= band is at tau ln(d /
    band), rounded up to the next sample (1 ms)."""
    dt, tau = 1e-3, 0.05
    t = np.arange(0, 1.0, dt)
    d = np.array([2e-6, -3e-6, 1e-4])
    target = np.array([1e-3, -1e-3, 0.2])
    y = target - np.outer(np.exp(-t / tau), d)
    m = move_metrics(t, y, t_cmd_s=0.0, target=target, start=target - d)
    expected = max(tau * math.log(abs(di) / b) for di, b in zip(d, (20e-9, 20e-9, 1e-6)))
    assert expected <= m.settle_time_s < expected + dt + 1e-12
    np.testing.assert_allclose(m.distance, d)
    assert np.all(np.abs(m.final_error) < 1e-12)
    assert m.fine_stroke_peak is None
    never = move_metrics(t, y + [0, 0, 1e-5], t_cmd_s=0.0, target=target, start=target - d)
    assert never.settle_time_s is None


def test_move_band_option_parsing() -> None:
    assert parse_move_band('5e-8') == (5e-8, 5e-8, 1e-6)
    assert parse_move_band('1e-8,2e-8,3e-6') == (1e-8, 2e-8, 3e-6)
    for bad in ('', 'x', '1,2', '-1e-8', 'nan'):
        with pytest.raises(InvalidInputError, match='--move-band'):
            parse_move_band(bad)


def _stamp(ns: int) -> object:
    return fac._T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)


@pytest.fixture(scope='module')
def moves_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """Two chained moves simulated offline, recorded as a node graph would (pose, move_cmd, volts,
    coarse)."""
    run = run_moves(
        [
            np.array([1e-3, -5e-4, math.radians(10.0)]),
            np.array([1.2e-3, -4e-4, math.radians(8.0)]),
        ],
        settle_window_s=0.2,
    )
    dt_ns = int(round(run.dt_s * 1e9))
    poses, moves, volts, coarse = [], [], [], []
    for k, t in enumerate(run.times_s):
        ns = T0_NS + k * dt_ns
        poses.append((ns, fac.pose_msg(ns, *run.pose[k])))
        volts.append((ns, fac.array_msg(run.volts[k])))
        header = fac._T['std_msgs/msg/Header'](stamp=_stamp(ns), frame_id='platform_base')
        coarse.append(
            (
                ns,
                fac._T['sensor_msgs/msg/JointState'](
                    header=header,
                    name=['coarse_1', 'coarse_2', 'coarse_3'],
                    position=run.coarse_encoder_m[k],
                    velocity=np.zeros(3),
                    effort=np.zeros(0),
                ),
            )
        )
    for k in run.move_starts:
        ns = T0_NS + k * dt_ns
        moves.append((ns, fac.pose_msg(ns, *run.targets[k])))
    bag = fac.write_rosbags(
        tmp_path_factory.mktemp('moves') / 'dual_stage',
        {
            '/platform/pose': (fac.POSE_T, poses),
            '/platform/move_cmd': (fac.POSE_T, moves),
            '/platform/fine/voltage_cmd': (fac.ARRAY_T, volts),
            '/platform/coarse/state': ('sensor_msgs/msg/JointState', coarse),
        },
    )
    return bag, run


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    code = 'import sys; from micro_platform_control.cli import main; sys.exit(main())'
    return subprocess.run(
        [sys.executable, '-c', code, *args], capture_output=True, text=True, timeout=120
    )


def test_analyze_plots_the_moves(
    moves_bag: tuple[Path, object], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--plots writes the moves figure (rendering it is most of this test's time: slow tier)."""
    bag, _ = moves_bag
    code, _, stderr = _in_process(capsys, 'analyze', str(bag), '--plots', str(tmp_path / 'plots'))
    assert code == 0, stderr
    assert (tmp_path / 'plots' / 'dual_stage_moves.png').stat().st_size > 10_000


def _in_process(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """The same entry point as the console script, without a new interpreter (imports are paid
    once)."""
    from micro_platform_control.cli import main

    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_analyze_json_moves_match_the_offline_experiment(
    moves_bag: tuple[Path, object], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, run = moves_bag
    code, stdout, stderr = _in_process(capsys, 'analyze', str(bag), '--json')
    assert code == 0, stderr
    obj = json.loads(stdout)
    assert obj['steps'] == [] and obj['index'] == {}
    assert len(obj['moves']) == 2
    keys = {
        'bag',
        't_cmd_s',
        'target',
        'distance',
        'final_error',
        'settle_time_s',
        'fine_stroke_peak',
    }
    for got, ref in zip(obj['moves'], run.moves):
        assert set(got) == keys and got['bag'] == 'dual_stage'
        m = ref.metrics
        assert got['t_cmd_s'] == pytest.approx(m.t_cmd_s, abs=1e-9)
        # the bag stores float64 poses and ns stamps: the same samples, so the same figures
        assert got['settle_time_s'] == pytest.approx(m.settle_time_s, abs=1e-9)
        np.testing.assert_allclose(got['final_error'], m.final_error, rtol=0, atol=1e-15)
        np.testing.assert_allclose(got['distance'], m.distance, rtol=0, atol=1e-15)
        assert got['fine_stroke_peak'] == pytest.approx(m.fine_stroke_peak, rel=1e-12)
        assert np.all(np.abs(got['final_error']) <= [20e-9, 20e-9, 1e-6])
    code, stdout, _ = _in_process(capsys, 'analyze', str(bag))
    assert code == 0 and 'moves (band 20 nm, 20 nm, 1 urad' in stdout
    # a tighter band than the run reaches: the moves do not settle (null), with a warning per move
    code, stdout, stderr = _in_process(
        capsys, 'analyze', str(bag), '--json', '--move-band', '1e-12,1e-12,1e-12'
    )
    assert code == 0
    assert [m['settle_time_s'] for m in json.loads(stdout)['moves']] == [None, None]
    assert stderr.count('does not settle') == 2
    bad = _cli(
        'analyze', str(bag), '--move-band', 'wide'
    )  # a real process: one line, no traceback
    assert bad.returncode != 0 and 'Traceback' not in bad.stderr and '--move-band' in bad.stderr
