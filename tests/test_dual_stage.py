"""The dual-stage core: closed-form kinematics, the pose-dependent fine plant, the jerk-limited
planner and the coordinator's decisions (goals, preemption, stall, stroke governor), against
independent references."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from micro_platform_control import kinematics as kin
from micro_platform_control.coarse import (
    CoarseAxisParameters,
    TrajectoryLimits,
    load_coarse_parameters,
)
from micro_platform_control.dual_stage import (
    CoordinatorSettings,
    MoveCoordinator,
    SCurve,
    actuator_mixing,
    fine_output_matrix,
    fine_plant_at,
    nominal_equivalent_map,
    plan_coarse,
)
from micro_platform_control.dual_stage_sim import random_moves, run_moves
from micro_platform_control.errors import InvalidInputError, UnreachablePoseError
from micro_platform_control.plant import PlantParameters

GEO = kin.Geometry()
DEG = math.pi / 180.0
LIMITS = TrajectoryLimits(0.025, 0.25, 5.0)


def _workspace_grid() -> list[np.ndarray]:
    ws = kin.WORKSPACE
    return [
        np.array([x, y, a])
        for x in np.linspace(*ws['x'], 3)
        for y in np.linspace(*ws['y'], 3)
        for a in np.linspace(*ws['alpha'], 5)
    ]


def test_closed_form_forward_kinematics_matches_newton_over_the_workspace() -> None:
    rng = np.random.default_rng(4)
    worst = 0.0
    for pose in _workspace_grid():
        fine = rng.uniform(-100e-6, 100e-6, 3)
        coarse = kin.inverse_coarse(pose, fine, GEO)
        closed = kin.forward_closed_form(fine, coarse, GEO)
        newton = kin.forward(fine, coarse, GEO, guess=pose + 1e-5)
        worst = max(worst, float(np.max(np.abs(closed - pose) * [1, 1, GEO.r1_m])))
        np.testing.assert_allclose(closed, newton, rtol=0, atol=1e-12)
    assert worst < 1e-12  # IK -> FK round trip, alpha as an arc at R1 (m)
    with pytest.raises(UnreachablePoseError):
        kin.forward_closed_form(np.zeros(3), [0.1, 0.0, 0.0], GEO)


def test_coarse_jacobian_matches_finite_differences_and_replaces_a_fine_displacement() -> None:
    pose = np.array([1e-3, -2e-3, 30 * DEG])
    fine = np.zeros(3)
    coarse = kin.inverse_coarse(pose, fine, GEO)
    jc = kin.coarse_jacobian(pose, fine, coarse, GEO)
    h = 1e-7
    fd = np.column_stack(
        [
            (
                kin.forward_closed_form(fine, coarse + h * e, GEO)
                - kin.forward_closed_form(fine, coarse - h * e, GEO)
            )
            / (2 * h)
            for e in np.eye(3)
        ]
    )
    np.testing.assert_allclose(
        jc, fd, rtol=0, atol=1e-7 * np.max(np.abs(jc))
    )  # central-difference error ~h^2
    # the offload rule: fine displacement q, coarse moved by dc_i = (J_q)_ii / w_i q_i, fine back
    # to 0: same pose
    q = np.array([3e-6, -2e-6, 4e-6])
    coarse_q = kin.inverse_coarse(pose, q, GEO)
    _, jq = kin.jacobians(pose, q, coarse_q, GEO)
    w = pose[1] - coarse_q + np.array([0.0, 0.0, GEO.r1_m * math.sin(pose[2])])
    moved = kin.forward_closed_form(np.zeros(3), coarse_q + np.diag(jq) / w * q, GEO)
    assert (
        np.max(np.abs(moved - pose) * [1, 1, GEO.r1_m]) < 1e-9
    )  # second order in q: (4 um)^2 / 26 mm


def test_fine_plant_is_eq9_at_the_nominal_pose_and_the_mechanism_elsewhere() -> None:
    c0 = PlantParameters().output_matrix
    np.testing.assert_allclose(fine_output_matrix(np.zeros(3)), c0, rtol=1e-12, atol=1e-12)
    assert fine_plant_at(np.zeros(3)).dc_gain == pytest.approx(
        PlantParameters().dc_gain, rel=1e-12
    )
    mixing = actuator_mixing()
    for pose in (np.array([2.5e-3, 2.5e-3, 50 * DEG]), np.array([-2.5e-3, 1e-3, -50 * DEG])):
        coarse = kin.inverse_coarse(pose, np.zeros(3), GEO)
        h = 1e-8
        # independent reference: derivative of the truth FK(M q, Y_c) with respect to the piezo
        # displacements
        fd = np.column_stack(
            [
                (
                    kin.forward_closed_form(mixing @ (h * e), coarse, GEO)
                    - kin.forward_closed_form(mixing @ (-h * e), coarse, GEO)
                )
                / (2 * h)
                for e in np.eye(3)
            ]
        )
        cp = fine_output_matrix(pose)
        np.testing.assert_allclose(cp, fd, rtol=0, atol=1e-6 * np.max(np.abs(cp)))
        # scheduling: N_p C_p = C_0 (the law sees the nominal plant)
        np.testing.assert_allclose(
            nominal_equivalent_map(pose) @ cp, c0, rtol=0, atol=1e-10 * np.max(np.abs(c0))
        )
    # the plant does change: the alpha gain of V3 at +50 deg is 0.23 of the nominal one
    g = fine_plant_at((0.0, 0.0, 50 * DEG)).dc_gain
    assert g[2, 2] / PlantParameters().dc_gain[2, 2] == pytest.approx(0.2284, abs=1e-3)


@pytest.mark.parametrize('distance, regime', [(0.05, 'cruise'), (2e-3, 'accel'), (1e-6, 'jerk')])
def test_s_curve_duration_matches_the_closed_form_and_respects_the_limits(
    distance: float, regime: str
) -> None:
    v, a, j = LIMITS.velocity_max_m_s, LIMITS.acceleration_max_m_s2, LIMITS.jerk_max_m_s3
    prof = SCurve(distance, LIMITS)
    if regime == 'cruise':
        expected = distance / v + v / a + a / j
    elif regime == 'jerk':
        expected = 4.0 * (distance / (2.0 * j)) ** (1.0 / 3.0)
    else:  # acceleration limit reached, velocity not: v_p from d = v_p (v_p / a + a / j)
        vp = (-a * a / j + math.sqrt((a * a / j) ** 2 + 4 * distance * a)) / 2
        expected = 2 * (vp / a + a / j)
        assert prof.peak_velocity_m_s == pytest.approx(vp, rel=1e-9)
    assert prof.duration_s == pytest.approx(expected, rel=1e-9)
    t = np.linspace(0, prof.duration_s, 4001)
    pva = np.array([prof.evaluate(ti) for ti in t])
    assert pva[-1, 0] == distance and pva[0, 0] == 0.0
    assert np.max(np.abs(pva[:, 1])) <= v * (1 + 1e-9) and np.max(np.abs(pva[:, 2])) <= a * (
        1 + 1e-9
    )
    jerk = np.diff(pva[:, 2]) / np.diff(t)
    assert np.max(np.abs(jerk)) <= j * (1 + 1e-6)
    assert np.all(np.diff(pva[:, 0]) >= -1e-18)  # monotone: no overshoot of the set-point


def test_plan_is_synchronised_and_minimum_time() -> None:
    start = GEO.nominal_coarse()
    end = kin.inverse_coarse((1e-3, -2e-3, 40 * DEG), np.zeros(3), GEO)
    plan = plan_coarse(start, end, LIMITS)
    assert plan.duration_s == pytest.approx(
        SCurve(float(np.max(np.abs(end - start))), LIMITS).duration_s
    )
    mid, vel = plan.setpoint(0.5 * plan.duration_s)
    frac = (mid - start) / (end - start)
    assert np.allclose(
        frac, frac[0], rtol=1e-12
    )  # a straight line in joint space: all legs in step
    assert np.max(np.abs(vel)) <= LIMITS.velocity_max_m_s * (1 + 1e-12)
    np.testing.assert_array_equal(plan.setpoint(plan.duration_s + 1.0)[0], end)


def test_goals_outside_the_workspace_are_rejected_with_the_reason() -> None:
    coord = MoveCoordinator(1e-3)
    assert coord.check_goal((1e-3, -1e-3, 0.3)) is None
    assert 'x = 2.6 mm is outside the workspace' in coord.check_goal((2.6e-3, 0.0, 0.0))
    assert 'alpha = 60 deg is outside' in coord.check_goal((0.0, 0.0, 60 * DEG))
    assert 'not finite' in coord.check_goal((0.0, math.nan, 0.0))
    assert '3 values' in coord.check_goal((0.0, 0.0))
    narrow = MoveCoordinator(
        1e-3, coarse=CoarseAxisParameters(travel_min_m=0.0, travel_max_m=0.03)
    )
    assert 'coarse axis 3' in narrow.check_goal((0.0, 0.0, 40 * DEG))
    with pytest.raises(InvalidInputError, match='outside the workspace'):
        coord.begin((0.0, 3e-3, 0.0), GEO.nominal_coarse())
    with pytest.raises(InvalidInputError, match='tolerance'):
        coord.begin((0.0, 0.0, 0.0), GEO.nominal_coarse(), tolerance=(1e-9, -1.0, 0.0))


def test_preemption_stops_smoothly_then_plans_from_rest() -> None:
    """A new goal mid-move: the set-points decelerate along the old path (velocity continuous,
    extra deceleration at most lambda_rate * v_max), come to rest, and the new plan starts there at
    zero velocity."""
    dt = 1e-3
    coord = MoveCoordinator(dt)
    enc = GEO.nominal_coarse()
    coord.begin((0.0, 0.0, 40 * DEG), enc)
    pose, volts = np.zeros(3), np.full(3, 5.0)
    for _ in range(300):
        out = coord.step(enc, pose, volts)
        enc, pose = (
            out.coarse_position_m,
            out.planned_pose,
        )  # ideal tracking: encoders and pose follow the plan
    assert np.max(np.abs(out.coarse_velocity_m_s)) > 0.01  # cruising
    coord.begin((1e-3, 1e-3, -10 * DEG), enc)
    positions, velocities, stages = [out.coarse_position_m], [out.coarse_velocity_m_s], []
    for _ in range(400):
        o = coord.step(enc, pose, volts)
        enc, pose = o.coarse_position_m, o.planned_pose
        positions.append(o.coarse_position_m)
        velocities.append(o.coarse_velocity_m_s)
        stages.append(o.stage)
    v = np.asarray(velocities)
    accel = np.abs(np.diff(v, axis=0)) / dt
    bound = (
        LIMITS.acceleration_max_m_s2 + coord.settings.lambda_rate_per_s * LIMITS.velocity_max_m_s
    )
    assert np.max(accel) <= bound * (1 + 1e-6)
    assert stages[0] == 'planning' and 'coarse' in stages
    k = stages.index('coarse') + 1  # positions/velocities hold one sample before the preemption
    assert np.all(np.abs(v[k]) < 1e-12)  # at rest when the new plan starts
    np.testing.assert_allclose(coord.plan.start_m, positions[k], rtol=0, atol=1e-15)
    # it had come to rest: the last step of the time-scale ramp (lambda = rate * dt) times the
    # plan's speed
    assert np.max(
        np.abs(v[k - 1])
    ) <= coord.settings.lambda_rate_per_s * dt * LIMITS.velocity_max_m_s * (1 + 1e-9)
    coord.abort('cancelled', enc)
    held = coord.step(enc, pose, volts)
    assert held.stage == 'aborted' and np.array_equal(held.coarse_position_m, enc)
    assert np.all(held.coarse_velocity_m_s == 0.0)


def test_ideal_move_reaches_the_target() -> None:
    """No non-ideality: the move ends at the target to far below the band (measured < 1e-3 nm)."""
    run = run_moves(
        [np.array([1e-3, -5e-4, 20 * DEG])],
        coarse_nonideal=False,
        fine_nonideal=False,
        coarse=CoarseAxisParameters(resolution_m=0.0),
        settle_window_s=0.3,
    )
    m = run.moves[0]
    assert np.all(np.abs(m.true_final_error) <= [1e-12, 1e-12, 1e-10])
    assert m.metrics.settle_time_s is not None and m.metrics.settle_time_s <= m.bound_s
    assert m.saturated_samples == 0


def test_a_stalled_coarse_axis_aborts_and_leaves_the_fine_stage_safe() -> None:
    run = run_moves([np.array([0.0, 0.0, 40 * DEG])], stall=(2, 0.3), settle_window_s=0.3)
    assert run.abort_reason.startswith('coarse axis 3 stalled')
    # detected soon after the stall (60 um following error, then 20 ms without motion)
    t_abort = run.times_s[-1]
    assert 0.3 < t_abort < 0.3 + 0.03
    # the fine stage is sent back to mid-stroke and held there, inside the amplifier range
    rest = run_moves(
        [np.array([0.0, 0.0, 40 * DEG])],
        stall=(2, 0.3),
        settle_window_s=0.3,
        hold_after_abort_s=0.2,
    )
    tail = rest.volts[rest.times_s >= rest.times_s[-1] - 0.05]
    assert np.all((tail > 0.0) & (tail < 10.0))
    assert np.max(np.abs(tail - 5.0)) < 0.05 * 5.0


def test_a_measured_pose_the_encoders_cannot_reach_aborts_the_move_instead_of_raising() -> None:
    """A pose 15 deg from where the coarse axes are (a faulty scale, or a pose never received) has
    no fine inputs (inverse_fine raises): the running move stops with the reason, the set-points
    freeze at the encoders and the law sees no error (measurement = reference, both mid-stroke)."""
    coord = MoveCoordinator(1e-3)
    enc = kin.inverse_coarse(np.zeros(3), np.zeros(3))
    far = np.array([0.0, 0.0, -15 * DEG])
    with pytest.raises(UnreachablePoseError):
        kin.inverse_fine(far, enc)  # the premise: no fine stroke closes the legs
    coord.begin(far, enc)
    out = coord.step(enc, far, np.full(3, 5.0))
    assert out.stage == 'aborted'
    assert coord.reason.startswith('the measured pose and the coarse encoders disagree')
    assert 'leg' in coord.reason and 'check the scales and the encoders' in coord.reason
    np.testing.assert_array_equal(out.coarse_position_m, enc)
    np.testing.assert_array_equal(out.coarse_velocity_m_s, np.zeros(3))
    np.testing.assert_array_equal(out.fine_measurement, out.fine_reference)
    mid = kin.forward_closed_form(np.zeros(3), enc)
    np.testing.assert_allclose(out.planned_pose, mid, rtol=0, atol=1e-15)
    # idle (no plan) with the same disagreement: no raise, nothing to abort
    again = coord.step(enc, far, np.full(3, 5.0))
    assert again.stage == 'aborted'
    np.testing.assert_array_equal(again.fine_measurement, again.fine_reference)


def test_governor_slows_the_coarse_motion_instead_of_saturating_the_fine_stage() -> None:
    """A drive slower than the plan (20 mm/s against 25 mm/s): the following error grows during the
    cruise.

    With the governor the coarse time scale drops and no sample saturates; with the slow-down moved
    to the very top of the stroke the fine stage saturates.
    """
    axis, _ = load_coarse_parameters(nonideal=True)
    slow = dataclasses.replace(axis, velocity_max_m_s=0.020)
    target = [np.array([0.0, 0.0, 40 * DEG])]
    governed = run_moves(target, coarse=slow, settle_window_s=0.5)
    late = run_moves(
        target,
        coarse=slow,
        settle_window_s=0.5,
        settings=CoordinatorSettings(slow_above=0.98, stop_above=1.0),
    )
    assert governed.moves[0].saturated_samples == 0 and governed.moves[0].slowest_time_scale < 0.9
    assert late.moves[0].saturated_samples > 0
    assert governed.moves[0].within_band


def test_random_moves_cover_the_workspace() -> None:
    moves = random_moves(50, seed=0)
    arr = np.array(moves)
    ws = kin.WORKSPACE
    assert np.all(arr[:, 0] >= ws['x'][0]) and np.all(arr[:, 0] <= ws['x'][1])
    assert np.all(np.abs(arr[:, 2]) <= ws['alpha'][1] + 1e-15)
    d = np.abs(np.diff(np.vstack([np.zeros(3), arr]), axis=0))
    assert d[:, :2].max() == pytest.approx(5e-3) and d[:, 2].max() == pytest.approx(100 * DEG)
    assert d[:, :2].min() < 1e-4  # small moves too (log-uniform from 10 um)
    assert random_moves(50, seed=0)[17].tolist() == moves[17].tolist()  # seeded


def test_moves_experiment_graph_and_schedule() -> None:
    """`run --experiment moves`: the graph gets the coordinator and the coarse axes, no step
    experiment, and the run lasts the move schedule (each move: coarse minimum time + settle
    window, from the nominal pose)."""
    from micro_platform_bringup.graph import sim_graph
    from micro_platform_control.dual_stage_sim import GRAPH_MOVES, move_schedule
    from micro_platform_control.experiments import schedule_for

    specs = {s.name: s for s in sim_graph(experiment='moves', out='/tmp/unused_bag')}
    assert 'coordinator' in specs and 'experiment' not in specs
    assert specs['plant_simulator'].params['coarse_axes'] is True
    assert 'coarse/position_cmd:1' in specs['plant_simulator'].params['wait_publishers']
    assert specs['coordinator'].params['schedule_moves'] == GRAPH_MOVES
    assert {'move_cmd', 'coarse/state'} <= set(specs['recorder'].params['topics'])
    sched = move_schedule(GRAPH_MOVES, seed=0)
    assert schedule_for('moves').duration_s == pytest.approx(sched.duration_s)
    assert [list(t) for t in sched.targets] == [
        t.tolist() for t in random_moves(GRAPH_MOVES, seed=0)
    ]
    gaps = np.diff(np.array(list(sched.start_s) + [sched.duration_s]))
    assert np.all(gaps > 0.3) and sched.start_s[0] == pytest.approx(0.05)
    steps = {s.name for s in sim_graph(experiment='steps', out='/tmp/unused_bag')}
    assert 'coordinator' not in steps
