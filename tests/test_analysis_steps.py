"""Step finding and metrics from bags, against closed-form second-order responses (independent
references).

Reference: the unit step response of wn^2/(s^2 + 2 zeta wn s + wn^2) has overshoot exp(-pi zeta /
sqrt(1 - zeta^2)); its 2 % settling time and 10-90 % rise time are found here on a 1 us grid of the
same closed form. The bags sample it at dt = 0.1 ms, so the measured settling time is late by at
most one sample (tolerance dt), the sampled peak is low by at most (1/2) max|y''| (dt/2)^2 (< 0.02
% points for wn = 300 rad/s), and the interpolated crossings are within dt.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import analysis_bagfactory as fac
from micro_platform_control.analysis.report import analyse_run, analysis_json
from micro_platform_control.analysis.run import alpha_from_quaternion, load_run
from micro_platform_control.errors import BagError

WN, ZETA, DT = 300.0, 0.5, 1e-4
STEPS = ((0.01, 0, 1e-6), (0.16, 1, -1e-6), (0.31, 2, 3.49e-5), (0.46, 0, -2e-6))


def _closed_form_references(band: float = 0.02) -> tuple[float, float, float]:
    """Overshoot (%), settling (s), rise (s) of the closed form (see module docstring)."""
    overshoot = 100.0 * math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA**2))
    t = np.arange(0.0, 0.15, 1e-6)
    y = fac.second_order_step(t, wn=WN, zeta=ZETA)
    settling = float(t[np.flatnonzero(np.abs(y - 1) > band)[-1] + 1])
    rise = float(t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)])
    return overshoot, settling, rise


@pytest.fixture(scope='module')
def step_bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same run written by rosbags (directory, no run metadata) and by mcap-ros2 (bare file,
    metadata)."""
    d = tmp_path_factory.mktemp('steps')
    series = fac.step_run_series(dt_s=DT, wn=WN, zeta=ZETA, steps=STEPS, duration_s=0.61)
    return {
        'rosbags': fac.write_rosbags(d / 'rosbags_run', series),
        'mcap': fac.write_mcap_ros2(
            d / 'mcap_run.mcap',
            series,
            metadata={'micro_platform_run': {'controller': 'hinf', 'gains': '...'}},
        ),
    }


@pytest.mark.parametrize('writer', ['rosbags', 'mcap'])
def test_metrics_match_closed_form_both_writers(step_bags: dict[str, Path], writer: str) -> None:
    """Every step (either direction, two on x) has the closed-form overshoot, settling and rise
    time."""
    overshoot, settling, rise = _closed_form_references()
    a = analyse_run(load_run(step_bags[writer]))
    assert [(r.step.axis, r.step.t_cmd_s) for r in a.results] == [(ax, t) for t, ax, _ in STEPS]
    sizes = [r.metrics.step_size for r in a.results]
    np.testing.assert_allclose(sizes, [s for _, _, s in STEPS], rtol=1e-9)
    for r in a.results:
        m = r.metrics
        assert m.overshoot_pct == pytest.approx(overshoot, abs=0.02)
        assert settling - 1e-6 <= m.settling_time_s <= settling + DT + 1e-9
        assert m.rise_time_s == pytest.approx(rise, abs=DT)
        assert abs(m.steady_state_error) < 1e-9 * abs(m.step_size)
    assert a.run.controller == ('hinf' if writer == 'mcap' else None)


def test_old_format_bag_analyses_like_a_stamped_one(tmp_path: Path) -> None:
    """A bag of the earlier contract (header-less Float64MultiArray voltage commands) gives the
    same steps and Index as the same run with stamped VoltageCommands; the stamped one times its
    commands by their stamp."""
    new = load_run(
        fac.write_rosbags(tmp_path / 'new', fac.step_run_series(dt_s=DT, wn=WN, zeta=ZETA))
    )
    old = load_run(
        fac.write_rosbags(
            tmp_path / 'old', fac.step_run_series(dt_s=DT, wn=WN, zeta=ZETA, old_volts=True)
        )
    )
    assert new.volts_stamped and not old.volts_stamped
    np.testing.assert_array_equal(old.volts, new.volts)
    a_new, a_old = analyse_run(new), analyse_run(old)
    assert [
        (r.step.axis, r.metrics.overshoot_pct, r.metrics.settling_time_s) for r in a_old.results
    ] == [(r.step.axis, r.metrics.overshoot_pct, r.metrics.settling_time_s) for r in a_new.results]
    assert a_old.index == a_new.index


def test_index_uses_first_step_per_axis(step_bags: dict[str, Path]) -> None:
    """Index = (1/6)(sum OS/10 + sum Ts/0.02) over the first x, y and alpha steps, from the closed
    form."""
    overshoot, settling, _ = _closed_form_references()
    a = analyse_run(load_run(step_bags['mcap']))
    expected = (3 * overshoot / 10 + 3 * settling / 0.02) / 6
    assert a.index == pytest.approx(expected, abs=(3 * 0.02 / 10 + 3 * DT / 0.02) / 6)
    first = {r.step.axis: r.metrics for r in reversed(a.results)}
    manual = (
        sum(first[i].overshoot_pct for i in range(3)) / 10
        + sum(first[i].settling_time_s for i in range(3)) / 0.02
    ) / 6
    assert a.index == pytest.approx(manual, rel=1e-12)


def test_json_is_exactly_spec_section5(step_bags: dict[str, Path]) -> None:
    """Keys and types of the --json object are those of SPEC section 5; the index is keyed by
    controller/bag."""
    analyses = [analyse_run(load_run(p)) for p in step_bags.values()]
    obj = analysis_json(analyses)
    assert set(obj) == {'steps', 'index', 'moves', 'realtime'}
    assert obj['realtime'] is None  # no inner-loop timing in these bags
    assert obj['moves'] == []  # step runs have no dual-stage moves
    keys = {
        'bag',
        'controller',
        'axis',
        't_cmd_s',
        'step_size',
        'overshoot_pct',
        'settling_time_s',
        'rise_time_s',
        'steady_state_error',
    }
    assert all(set(s) == keys for s in obj['steps'])
    assert {s['axis'] for s in obj['steps']} == {'x', 'y', 'alpha'}
    assert set(obj['index']) == {'rosbags_run', 'hinf'}
    json.dumps(obj, allow_nan=False)


@pytest.mark.parametrize('sign, scale', [(1.0, 1.0), (-1.0, 1.0), (1.0, 3.7), (-1.0, 0.2)])
def test_any_quaternion_sign_and_norm(tmp_path: Path, sign: float, scale: float) -> None:
    """q and -q, normalised or not, give the same alpha and the same metrics."""
    series = fac.step_run_series(dt_s=1e-3, wn=WN, zeta=ZETA, quat_sign=sign, quat_scale=scale)
    run = load_run(fac.write_rosbags(tmp_path / 'b', series))
    ref = load_run(
        fac.write_rosbags(tmp_path / 'ref', fac.step_run_series(dt_s=1e-3, wn=WN, zeta=ZETA))
    )
    np.testing.assert_allclose(run.pose[:, 2], ref.pose[:, 2], atol=1e-15)
    assert not run.warnings


def test_alpha_wrap_and_off_axis_rejection() -> None:
    """alpha is wrapped to (-pi, pi]; a quaternion with a y/z part, or zero, is invalid."""
    a = np.array([0.3, -3.0, 3.1])
    q = np.column_stack([np.sin(a / 2), 0 * a, 0 * a, np.cos(a / 2)])
    alpha, ok = alpha_from_quaternion(np.vstack([q, -q, [[0.1, 0.05, 0, 0.99]], [[0, 0, 0, 0]]]))
    np.testing.assert_allclose(alpha[:6], np.concatenate([a, a]), atol=1e-12)
    assert ok.tolist() == [True] * 6 + [False, False]


def test_off_axis_pose_samples_are_skipped_with_warning(tmp_path: Path) -> None:
    """Pose messages rotated about y are skipped (warning), the rest are analysed."""
    series = fac.step_run_series(dt_s=1e-3)
    poses = series['/platform/pose'][1]
    t, _ = poses[5]
    poses[5] = (t, fac.pose_msg(t, 0.0, 0.0, 0.0, quat=(0.0, 0.2, 0.0, 0.98)))
    run = load_run(fac.write_rosbags(tmp_path / 'b', series))
    assert run.pose.shape[0] == len(poses) - 1
    assert any('not a rotation about x' in w for w in run.warnings)


def test_namespace_autodetect_and_option(tmp_path: Path) -> None:
    """A bag under /stage is found automatically; --namespace picks one of several."""
    series = fac.step_run_series(dt_s=1e-3, ns='/stage')
    run = load_run(fac.write_rosbags(tmp_path / 'a', series))
    assert run.namespace == '/stage' and run.cmd.shape[0] == 3
    both = {**series, **fac.step_run_series(dt_s=1e-3, ns='/other')}
    p = fac.write_rosbags(tmp_path / 'b', both)
    with pytest.raises(BagError, match='several pose_cmd topics'):
        load_run(p)
    assert load_run(p, namespace='other').namespace == '/other'


def test_missing_topic_is_named(tmp_path: Path) -> None:
    """A bag without /platform/pose says which topic is missing and what the bag has."""
    series = fac.step_run_series(dt_s=1e-3)
    del series['/platform/pose']
    with pytest.raises(
        BagError, match=r'missing topic\(s\) /platform/pose .*the bag has: /platform/fine'
    ):
        load_run(fac.write_rosbags(tmp_path / 'b', series))


def test_a_topic_present_without_messages_is_named_as_empty_not_missing(tmp_path: Path) -> None:
    """A pose_cmd channel with no message (a recorder that subscribed after a one-message command
    was sent) is reported as empty, with what to do, not as missing; a topic that is truly absent
    in the same bag is still named as missing."""
    series = fac.step_run_series(dt_s=1e-3)
    series['/platform/pose_cmd'] = (series['/platform/pose_cmd'][0], [])
    with pytest.raises(BagError) as err:
        load_run(fac.write_rosbags(tmp_path / 'empty', series))
    message = str(err.value)
    assert 'no message on /platform/pose_cmd' in message
    assert '-w 2' in message and 'missing topic' not in message
    del series['/platform/pose']
    with pytest.raises(BagError) as err:
        load_run(fac.write_rosbags(tmp_path / 'both', series))
    message = str(err.value)
    assert 'missing topic(s) /platform/pose ' in message
    assert 'no message on /platform/pose_cmd' in message


def test_first_command_restating_rest_pose_and_hand_sent_stamp_zero(tmp_path: Path) -> None:
    """A first command equal to the resting pose is no step; a stamp-0 command takes effect at its
    log time."""
    t0 = 10**12
    dt = 1e-3
    t = np.arange(300) * dt
    y = 2e-6 * fac.second_order_step(t - 0.1, wn=WN, zeta=ZETA)
    poses = [
        (t0 + int(tk * 1e9), fac.pose_msg(t0 + int(tk * 1e9), yk, 0.0, 0.0))
        for tk, yk in zip(t, y)
    ]
    cmds = [
        (t0 + int(0.05e9), fac.pose_msg(t0 + int(0.05e9), 0.0, 0.0, 0.0)),
        (t0 + int(0.1e9), fac.pose_msg(0, 2e-6, 0.0, 0.0)),
    ]  # hand-sent: stamp 0
    p = fac.write_rosbags(
        tmp_path / 'b',
        {'/platform/pose_cmd': (fac.POSE_T, cmds), '/platform/pose': (fac.POSE_T, poses)},
    )
    a = analyse_run(load_run(p))
    assert [
        (r.step.axis_name, round(r.step.t_cmd_s, 9), r.step.initial, r.step.target)
        for r in a.results
    ] == [('x', 0.1, 0.0, 2e-6)]
    assert a.index is None and 'no step on axis y, alpha' in a.index_note


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    code = 'import sys; from micro_platform_control.cli import main; sys.exit(main())'
    return subprocess.run(
        [sys.executable, '-c', code, *args], capture_output=True, text=True, timeout=120
    )


def test_cli_analyze_json_and_bad_bags(step_bags: dict[str, Path], tmp_path: Path) -> None:
    """One good bag and three bad ones: JSON for the good one, one line per bad one, exit 2, no
    traceback."""
    (tmp_path / 'empty.mcap').write_bytes(b'')
    (tmp_path / 'text.mcap').write_text('not a bag\n')
    wrong = fac.write_rosbags(
        tmp_path / 'wrong',
        {
            '/platform/pose_cmd': ('std_msgs/msg/String', [(1, fac.string_msg('go'))]),
            '/platform/pose': (fac.POSE_T, [(1, fac.pose_msg(1, 0, 0, 0))]),
        },
    )
    proc = _cli(
        'analyze',
        str(step_bags['mcap']),
        str(tmp_path / 'empty.mcap'),
        str(tmp_path / 'text.mcap'),
        str(wrong),
        '--json',
    )
    assert proc.returncode == 2
    assert 'Traceback' not in proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ': error: ' in ln]
    assert len(errors) == 3
    assert (
        'empty' in errors[0]
        and 'not an MCAP file' in errors[1]
        and 'std_msgs/msg/String' in errors[2]
    )
    obj = json.loads(proc.stdout)
    assert len(obj['steps']) == 4 and list(obj['index']) == ['hinf']


def test_cli_analyze_text_plots_and_truncated(step_bags: dict[str, Path], tmp_path: Path) -> None:
    """Text table and a PNG for two bags; a truncated bag is analysed up to the cut with a warning
    (exit 0)."""
    data = Path(step_bags['mcap']).read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[: int(len(data) * 0.9)])
    proc = _cli('analyze', str(step_bags['rosbags']), str(cut), '--plots', str(tmp_path / 'plots'))
    assert proc.returncode == 0, proc.stderr
    assert 'Table II style' in proc.stdout and 'rosbags_run' in proc.stdout
    assert 'file ends early' in proc.stderr
    png = tmp_path / 'plots' / 'step_responses.png'
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
