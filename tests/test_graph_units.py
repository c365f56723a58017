"""Unit tests of the graph's helpers without processes: fine stroke, conversions, schedules, spec
parsing."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from micro_platform_control.errors import InvalidInputError
from micro_platform_control.nodes.conversions import (
    ns_to_stamp,
    pose_from_msg,
    pose_to_msg,
    scales_from_msg,
    scales_msg,
    stamp_to_ns,
    volts_from_msg,
    voltage_msg,
)
from micro_platform_control.nodes.diagnostics import WindowStats
from micro_platform_control.nodes.stroke import FineStroke
from micro_platform_control.plant import identified_dc_gain
from micro_platform_control.experiments import load_schedule, schedule_for
from micro_platform_sim.plant_simulator import parse_count_spec


def test_fine_stroke_x_limit_is_the_closed_form() -> None:
    """x alone: x = g (V1 - V2), g = 621.9 mm / 49750 per V (eq. 9), |V1 - V2| <= 10 V, so |x| <=
    10 V * g."""
    stroke = FineStroke.nominal()
    np.testing.assert_allclose(stroke.dc_gain, identified_dc_gain(units='si'), rtol=1e-12)
    g = 621.9e-3 / 49750.0  # eq. (9) numerator 621.9 mm/V -> m/V
    limit = (
        10.0 * g
    )  # V1 = 5 + x/(2g) and V2 = 5 - x/(2g) reach 10 V and 0 V at x = 10 V * g (125 um)
    assert stroke.violation([limit * (1 - 1e-9), 0, 0]) is None
    msg = stroke.violation([limit * (1 + 1e-6), 0, 0])
    assert msg is not None and 'V1' in msg and 'outside the fine stroke' in msg
    np.testing.assert_allclose(stroke.steady_volts([limit, 0, 0]), [10.0, 0.0, 5.0], atol=1e-9)


def test_pose_quaternion_round_trip_and_rejections() -> None:
    """alpha about x <-> (sin(a/2), 0, 0, cos(a/2)); NaN fields and other rotation axes are
    rejected by name."""
    for alpha in (0.0, 1e-5, -0.7, 0.87):
        msg = pose_to_msg((1e-6, -2e-6, alpha))
        assert msg.orientation.x == pytest.approx(math.sin(alpha / 2))
        assert msg.orientation.w == pytest.approx(math.cos(alpha / 2))
        np.testing.assert_allclose(pose_from_msg(msg), [1e-6, -2e-6, alpha], rtol=0, atol=1e-15)
    bad = pose_to_msg((0.0, 0.0, 0.0))
    bad.position.y = math.nan
    with pytest.raises(InvalidInputError, match='position field y is not finite'):
        pose_from_msg(bad)
    tilted = pose_to_msg((0.0, 0.0, 0.0))
    tilted.orientation.z, tilted.orientation.w = math.sin(0.1), math.cos(0.1)
    with pytest.raises(InvalidInputError, match='rotation about x only'):
        pose_from_msg(tilted)


def test_scales_voltage_and_stamp_conversions() -> None:
    """Exact integer-ns stamps; scales matched by name; voltage commands keep their stamp, checked
    for finiteness."""
    for t in (0, 1, 999_999_999, 1_000_000_000, 1_797_000_000_123_456_789):
        assert stamp_to_ns(ns_to_stamp(t)) == t
    msg = scales_msg([1e-6, 2e-6, 3e-6], 5)
    msg.name, msg.position = ['scale_3', 'scale_1', 'scale_2'], [3e-6, 1e-6, 2e-6]
    np.testing.assert_array_equal(scales_from_msg(msg), [1e-6, 2e-6, 3e-6])
    t_ns = 1_797_000_000_123_456_789  # the answered sample's stamp travels exactly
    stamp, volts = volts_from_msg(voltage_msg([1.0, 2.0, 3.0], t_ns))
    assert stamp == t_ns
    np.testing.assert_array_equal(volts, [1.0, 2.0, 3.0])
    with pytest.raises(InvalidInputError, match='V2 is not finite'):
        volts_from_msg(voltage_msg([1.0, math.inf, 2.0], 0))


def test_window_stats_match_numpy_percentiles() -> None:
    """p50/p99/max over the last `window` samples equal numpy's on the same samples."""
    rng = np.random.default_rng(3)
    data = rng.exponential(1e-3, 5000)
    st = WindowStats(2000)
    for v in data:
        st.add(float(v))
    last = data[-2000:]
    s = st.summary()
    assert s['p50'] == pytest.approx(np.percentile(last, 50)) and s['p99'] == pytest.approx(
        np.percentile(last, 99)
    )
    assert s['max'] == last.max() and st.count == 5000


def test_schedule_files_and_bad_ones(tmp_path: Path) -> None:
    """A YAML schedule loads; malformed files give one clear InvalidInputError naming the
    problem."""
    good = tmp_path / 'g.yaml'
    good.write_text('duration_s: 0.3\ncommands:\n  - {t_s: 0.01, pose: [1.0e-6, 0, 0]}\n')
    sched = load_schedule(good)
    assert sched.duration_s == 0.3 and sched.commands[0].pose == (1e-6, 0.0, 0.0)
    cases = {
        'missing.yaml': None,
        'notyaml.yaml': 'a: [1,',
        'nolist.yaml': 'duration_s: 1\n',
        'short.yaml': 'duration_s: 1\ncommands: [{t_s: 0, pose: [1, 2]}]\n',
        'nan.yaml': 'duration_s: 1\ncommands: [{t_s: 0, pose: [.nan, 0, 0]}]\n',
    }
    for name, text in cases.items():
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        with pytest.raises(InvalidInputError):
            load_schedule(path)
    with pytest.raises(InvalidInputError, match='unknown experiment'):
        schedule_for('sine_dwel')


def test_wait_spec_parsing() -> None:
    """'topic:count' entries; malformed ones are rejected."""
    assert parse_count_spec(['scales:2', 'pose', '']) == [('scales', 2), ('pose', 1)]
    for bad in (['scales:x'], [':2']):
        with pytest.raises(InvalidInputError):
            parse_count_spec(bad)


def test_sine_dwell_graph_replaces_the_controller() -> None:
    """experiment sine_dwell: no fine_controller; the simulator waits for the experiment's voltage
    writer (its own matched reader) and runs for the plan's duration (the run itself:
    micro-platform run --experiment sine_dwell)."""
    from micro_platform_control.analysis.sine_dwell import SineDwellPlan
    from micro_platform_bringup.graph import sim_graph

    specs = {s.name: s for s in sim_graph(experiment='sine_dwell', out='/tmp/unused')}
    assert set(specs) == {'plant_simulator', 'kinematics', 'experiment', 'recorder'}
    sim = specs['plant_simulator'].params
    assert sim['duration_s'] == pytest.approx(SineDwellPlan().duration_s)
    assert sim['wait_publishers'] == ['fine/voltage_cmd:1'] and sim['wait_subscribers'] == [
        'scales:2'
    ]
    assert not any(k.startswith('wait_report') for k in sim)  # no handshake over /diagnostics


def test_lockstep_graph_gates_the_controller_on_its_schedule() -> None:
    """In lockstep the controller answers only once it holds the whole schedule; the experiment
    waits for the controller's and the recorder's pose_cmd readers by name (an early listener does
    not count)."""
    from micro_platform_bringup.graph import sim_graph
    from micro_platform_control.experiments import paper_steps

    specs = {s.name: s for s in sim_graph(out='/tmp/unused')}
    assert (
        specs['fine_controller'].params['start_after_commands'] == len(paper_steps().commands) == 3
    )
    assert specs['experiment'].params['wait_for_nodes'] == ['fine_controller', 'recorder']
    realtime = {s.name: s for s in sim_graph(out='/tmp/unused', clock_mode='realtime')}
    assert realtime['fine_controller'].params['start_after_commands'] == 0
