"""The coarse servo-axis model: its cascade against the linear closed form, limits, non-idealities,
bad input, and identification from a bag written by an independent writer (rosbags) — the round
trip."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from micro_platform_control.analysis.coarse_bag import identify_coarse_from_bag, load_coarse
from micro_platform_control.coarse import (
    CoarseAxisParameters,
    CoarseStage,
    TrajectoryLimits,
    identify_axis,
    load_coarse_parameters,
)
from micro_platform_control.errors import BagError, InvalidInputError, ModelError

DT = 1e-3
IDEAL = CoarseAxisParameters(
    resolution_m=0.0, backlash_m=0.0, coulomb_friction_m_s2=0.0, substeps=50
)
COARSE_MSG = (
    Path(__file__).resolve().parents[1]
    / 'src'
    / 'micro_platform_interfaces'
    / 'msg'
    / 'CoarseCommand.msg'
).read_text()


def test_parameters_load_from_the_packaged_yaml_and_bad_files_are_rejected(tmp_path: Path) -> None:
    axis, traj = load_coarse_parameters()
    assert (
        axis.position_bandwidth_hz == 20.0 and axis.resolution_m == 1e-6 and axis.backlash_m == 0.0
    )
    assert traj == TrajectoryLimits(0.025, 0.25, 5.0)
    axis_ni, _ = load_coarse_parameters(nonideal=True)
    assert axis_ni.backlash_m == 2e-6 and axis_ni.coulomb_friction_m_s2 == 0.02
    # the planner stays inside the drive limits
    assert (
        traj.velocity_max_m_s < axis.velocity_max_m_s
        and traj.acceleration_max_m_s2 < axis.acceleration_max_m_s2
    )
    bad = tmp_path / 'bad.yaml'
    bad.write_text('axis:\n  bandwidth: 3\n')
    with pytest.raises(ModelError, match="unknown key.*bandwidth"):
        load_coarse_parameters(bad)
    bad.write_text('axis:\n  velocity_max_m_s: -1\n')
    with pytest.raises(ModelError, match='velocity_max_m_s'):
        load_coarse_parameters(bad)
    with pytest.raises(ModelError, match='cannot read'):
        load_coarse_parameters(tmp_path / 'missing.yaml')


def test_small_step_follows_the_linear_cascade_closed_form() -> None:
    """Unsaturated, ideal: p'' = k_v (omega_p (p_cmd - p) - p'), exact solution by the matrix
    exponential.

    Tolerance 0.3 % of the step: semi-implicit Euler at 50 substeps (h = 20 us, k_v h = 0.013) has
    a global error of order k_v h / 2 of the response; measured 0.17 %.
    """
    stage = CoarseStage(DT, IDEAL)
    step = 2e-6  # k_v omega_p step = 0.16 m/s^2 < a_max: no limit is touched
    n = 300
    pos = np.empty(n)
    for k in range(n):
        pos[k] = stage.encoder_m()[0]
        stage.advance([step] * 3, [0.0] * 3)
    wp, kv = IDEAL.omega_p, IDEAL.k_v
    a = np.array([[0.0, 1.0], [-kv * wp, -kv]])
    ref = np.array(
        [step + (scipy.linalg.expm(a * k * DT) @ np.array([-step, 0.0]))[0] for k in range(n)]
    )
    assert np.max(np.abs(pos - ref)) <= 3e-3 * step
    # about 20 Hz: the 63 % point of the dominant mode is near 1/omega_p (within 20 %, second pole
    # at k_v)
    t63 = np.flatnonzero(pos >= 0.632 * step)[0] * DT
    assert abs(t63 - 1.0 / wp) / (1.0 / wp) < 0.2


def test_large_step_runs_at_the_velocity_and_acceleration_limits() -> None:
    stage = CoarseStage(DT, IDEAL)
    v = []
    for _ in range(1500):
        stage.advance([0.02] * 3, [0.0] * 3)
        v.append(stage.velocity_m_s()[0])
    v = np.asarray(v)
    assert np.max(np.abs(v)) == pytest.approx(IDEAL.velocity_max_m_s, rel=1e-12)
    assert np.max(np.abs(np.diff(v))) / DT <= IDEAL.acceleration_max_m_s2 * (1 + 1e-9)
    assert stage.leg_m()[0] == pytest.approx(0.02, abs=1e-9)


def test_encoder_counts_backlash_and_stiction() -> None:
    par = dataclasses.replace(IDEAL, resolution_m=1e-6, backlash_m=4e-6)
    stage = CoarseStage(DT, par)
    for target in (
        100e-6,
        50e-6,
    ):  # up, then down: the leg lags the motor by half the gap on the way down
        for _ in range(400):
            stage.advance([target] * 3, [0.0] * 3)
    enc = stage.encoder_m()
    assert np.allclose(enc / 1e-6, np.round(enc / 1e-6), atol=1e-9)
    assert stage.leg_m()[0] - stage.motor[0] == pytest.approx(2e-6, abs=1e-12)
    # stiction: a drive acceleration below the friction does not move the axis
    stuck = CoarseStage(DT, dataclasses.replace(IDEAL, coulomb_friction_m_s2=0.05))
    small = 0.5 * 0.05 / (IDEAL.k_v * IDEAL.omega_p)  # k_v omega_p e = 0.025 m/s^2 < 0.05
    for _ in range(50):
        stuck.advance([small] * 3, [0.0] * 3)
    assert np.all(stuck.leg_m() == 0.0)


def test_stalled_axis_does_not_move_and_bad_set_points_are_rejected() -> None:
    stage = CoarseStage(DT, IDEAL)
    stage.stall(1)
    for _ in range(100):
        stage.advance([1e-3] * 3, [0.0] * 3)
    assert stage.leg_m()[1] == 0.0 and stage.leg_m()[0] > 5e-4
    before = stage.leg_m()
    with pytest.raises(InvalidInputError, match='finite'):
        stage.advance([np.nan, 0.0, 0.0], [0.0] * 3)
    assert np.array_equal(stage.leg_m(), before)
    with pytest.raises(ModelError, match='coulomb_friction'):
        CoarseAxisParameters(coulomb_friction_m_s2=1.0)


def _identification_run(par: CoarseAxisParameters) -> tuple[np.ndarray, ...]:
    """Steps of 10 um .. 20 mm without feedforward (linear and saturated responses), all legs
    alike."""
    stage = CoarseStage(DT, par, initial_m=(0.02, 0.02, 0.02))
    t, pos, vel, cmd = [], [], [], []
    k = 0
    for target in (
        0.02 + d for d in (20e-6, -30e-6, 50e-6, 10e-6, 0.02, -0.01, 0.0, 100e-6, 200e-6, 0.0)
    ):
        for _ in range(800):
            t.append(k * DT)
            pos.append(stage.encoder_m())
            vel.append(stage.velocity_m_s())
            cmd.append(target)
            stage.advance([target] * 3, [0.0] * 3)
            k += 1
    return np.asarray(t), np.asarray(pos), np.asarray(vel), np.asarray(cmd)


def _write_bag(
    path: Path, t: np.ndarray, pos: np.ndarray, vel: np.ndarray, cmd: np.ndarray
) -> Path:
    """coarse/state and coarse/position_cmd written by rosbags (not by the code under test)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(COARSE_MSG, 'micro_platform_interfaces/msg/CoarseCommand'))
    types = ts.types
    from rosbags.rosbag2.enums import StoragePlugin

    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    t0 = 1_700_000_000_000_000_000
    with writer:
        c_state = writer.add_connection(
            '/platform/coarse/state', 'sensor_msgs/msg/JointState', typestore=ts
        )
        c_cmd = writer.add_connection(
            '/platform/coarse/position_cmd',
            'micro_platform_interfaces/msg/CoarseCommand',
            typestore=ts,
        )
        for k in range(t.size):
            ns = t0 + int(round(t[k] * 1e9))
            stamp = types['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)
            header = types['std_msgs/msg/Header'](stamp=stamp, frame_id='platform_base')
            state = types['sensor_msgs/msg/JointState'](
                header=header,
                name=['coarse_2', 'coarse_1', 'coarse_3'],  # order by name, not by position
                position=np.array([pos[k, 1], pos[k, 0], pos[k, 2]]),
                velocity=np.array([vel[k, 1], vel[k, 0], vel[k, 2]]),
                effort=np.zeros(0),
            )
            writer.write(c_state, ns, ts.serialize_cdr(state, 'sensor_msgs/msg/JointState'))
            command = types['micro_platform_interfaces/msg/CoarseCommand'](
                header=header, position=np.full(3, cmd[k]), velocity=np.zeros(3)
            )
            writer.write(
                c_cmd, ns, ts.serialize_cdr(command, 'micro_platform_interfaces/msg/CoarseCommand')
            )
    return path


def test_identification_round_trip_through_a_bag(tmp_path: Path) -> None:
    """Simulate with known parameters, record with rosbags, identify from the bag.

    Tolerances: position bandwidth 3 % (the fit uses 1 ms samples of a loop with a 1.6 ms velocity
    lag and a 1 um encoder; measured 1.3 %), velocity limit 1 % (the plateau is v_max - a_c / k_v),
    peak acceleration 2 % of a_max + a_c (braking adds the friction to the drive limit). The
    velocity bandwidth is only a rough estimate (within 25 %): the 1 ms record barely resolves the
    velocity loop.
    """
    par, _ = load_coarse_parameters(nonideal=True)
    t, pos, vel, cmd = _identification_run(par)
    bag = _write_bag(tmp_path / 'coarse_id', t, pos, vel, cmd)
    rec = load_coarse(bag)
    np.testing.assert_allclose(rec.position_m, pos, rtol=0, atol=0)
    ids = identify_coarse_from_bag(bag)
    assert len(ids) == 3
    for ident in ids:
        assert ident.position_bandwidth_hz == pytest.approx(par.position_bandwidth_hz, rel=0.03)
        assert ident.velocity_max_m_s == pytest.approx(par.velocity_max_m_s, rel=0.01)
        assert ident.velocity_limit_reached
        assert ident.acceleration_max_m_s2 == pytest.approx(
            par.acceleration_max_m_s2 + par.coulomb_friction_m_s2, rel=0.02
        )
        assert ident.velocity_bandwidth_hz == pytest.approx(par.velocity_bandwidth_hz, rel=0.25)
        assert math.isfinite(ident.coulomb_friction_m_s2)


def test_identification_bad_input(tmp_path: Path) -> None:
    with pytest.raises(InvalidInputError, match='at least 20'):
        identify_axis(
            [0.0, 1.0],
            [0.0, 0.0],
            [0.0, 0.0],
            cmd_t_s=[0.0],
            cmd_position_m=[0.0],
            cmd_velocity_m_s=[0.0],
        )
    t = np.arange(100) * DT
    with pytest.raises(InvalidInputError, match='no unsaturated motion'):
        identify_axis(
            t,
            np.zeros(100),
            np.zeros(100),
            cmd_t_s=t,
            cmd_position_m=np.zeros(100),
            cmd_velocity_m_s=np.zeros(100),
        )
    with pytest.raises(BagError):
        identify_coarse_from_bag(tmp_path / 'nothing')
