"""Kinematics: eqs. (1)-(6), the corrected eq. (3) and J_p, the default geometry and the scale
model."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from micro_platform_control.errors import KinematicsError, UnreachablePoseError
from micro_platform_control.kinematics import (
    WORKSPACE,
    Geometry,
    ScaleGeometry,
    constraints,
    fine_jacobian,
    forward,
    inverse_coarse,
    inverse_fine,
    jacobians,
    pose_from_scales,
    scales_from_pose,
)

GEO = Geometry()


def workspace_grid(n_xy: int = 5, n_alpha: int = 11) -> list[np.ndarray]:
    """Poses covering the stated workspace, corners and edges included."""
    xs = np.linspace(*WORKSPACE['x'], n_xy)
    ys = np.linspace(*WORKSPACE['y'], n_xy)
    alphas = np.linspace(*WORKSPACE['alpha'], n_alpha)
    return [np.array(p) for p in itertools.product(xs, ys, alphas)]


def test_whole_workspace_is_reachable_and_forward_inverts_inverse() -> None:
    fine = np.array(
        [3e-6, -5e-6, 8e-6]
    )  # a few micrometres of fine stroke on top of the coarse setting
    worst = 0.0
    for pose in workspace_grid():
        coarse = inverse_coarse(pose, fine, GEO)
        np.testing.assert_allclose(constraints(pose, fine, coarse, GEO), 0.0, atol=1e-17)
        back = forward(fine, coarse, GEO)
        worst = max(worst, float(np.max(np.abs(back - pose))))
    assert worst < 1e-10  # m and rad; measured ~3e-12


def test_inverse_fine_and_inverse_coarse_are_consistent() -> None:
    pose = np.array([1e-3, -2e-3, np.deg2rad(35.0)])
    fine = np.array([1e-5, 2e-5, -1e-5])
    coarse = inverse_coarse(pose, fine, GEO)
    np.testing.assert_allclose(inverse_fine(pose, coarse, GEO), fine, atol=1e-15)


def test_no_parallel_singularity_in_the_workspace() -> None:
    dets = []
    for pose in workspace_grid():
        coarse = inverse_coarse(pose, np.zeros(3), GEO)
        jp, _ = jacobians(pose, np.zeros(3), coarse, GEO)
        dets.append(np.linalg.det(jp))
    dets = np.array(dets)
    assert np.all(np.sign(dets) == np.sign(dets[0]))
    assert np.min(np.abs(dets)) > 1e-9  # m^3: far from zero (L^3 = 1.8e-5)


def _fd(fun, x0: np.ndarray, h: float) -> np.ndarray:
    cols = []
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        cols.append((fun(x0 + e) - fun(x0 - e)) / (2 * h))
    return np.column_stack(cols)


@pytest.mark.parametrize(
    'pose',
    [
        np.zeros(3),
        np.array([2e-3, -1.5e-3, np.deg2rad(-45)]),
        np.array([-2.5e-3, 2.5e-3, np.deg2rad(50)]),
    ],
)
def test_jacobians_against_central_differences(pose: np.ndarray) -> None:
    fine = np.array([2e-6, -1e-6, 4e-6])
    coarse = inverse_coarse(pose, fine, GEO)
    jp, jq = jacobians(pose, fine, coarse, GEO)
    # J_p = (1/2) df/dp, J_q = -(1/2) df/dq; central differences of a quadratic are exact up to
    # round-off
    jp_fd = _fd(lambda p: constraints(p, fine, coarse, GEO), pose, 1e-7) / 2
    jq_fd = -_fd(lambda q: constraints(pose, q, coarse, GEO), fine, 1e-7) / 2
    np.testing.assert_allclose(jp, jp_fd, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(jq, jq_fd, rtol=1e-6, atol=1e-12)
    # J_f = J_p^-1 J_q is the derivative of forward kinematics (eq. 6)
    jf_fd = _fd(lambda q: forward(q, coarse, GEO, guess=pose), fine, 1e-8)
    np.testing.assert_allclose(fine_jacobian(pose, fine, coarse, GEO), jf_fd, rtol=1e-5, atol=1e-9)


def test_printed_jp_is_a_typo() -> None:
    """The paper prints J_p equal to J_q, which would make J_f the identity: x would follow X_f1
    alone."""
    coarse = GEO.nominal_coarse()
    jp, jq = jacobians(np.zeros(3), np.zeros(3), coarse, GEO)
    assert not np.allclose(jp, jq)
    np.testing.assert_allclose(
        np.linalg.solve(jq, jq), np.eye(3)
    )  # what the printed J_p would give
    assert fine_jacobian(np.zeros(3), np.zeros(3), coarse, GEO)[0, 0] == pytest.approx(0.5)


def test_eq3_sign_correction_gives_the_sign_pattern_of_eq9() -> None:
    """With eq. (3) as printed (-X_f2) x would follow V1 + V2; eq. (9) has x ~ V1 - V2, y ~ V1 +
    V2."""
    coarse = GEO.nominal_coarse()
    jf = fine_jacobian(np.zeros(3), np.zeros(3), coarse, GEO)
    assert jf[0, 0] > 0 > jf[0, 1] and jf[0, 0] == pytest.approx(-jf[0, 1])
    assert jf[1, 0] > 0 and jf[1, 1] > 0 and jf[1, 0] == pytest.approx(jf[1, 1])

    # the printed eq. (3) means B2 = (R3 + X_f2, ...): X_f2 -> -X_f2 in our leg 2, a column sign
    # flip
    def printed_constraints(p: np.ndarray, q: np.ndarray) -> np.ndarray:
        return constraints(p, q * np.array([1.0, -1.0, 1.0]), coarse, GEO)

    jf_printed = _fd(
        lambda q: forward(q * np.array([1.0, -1.0, 1.0]), coarse, GEO, guess=np.zeros(3)),
        np.zeros(3),
        1e-8,
    )
    assert np.allclose(printed_constraints(np.zeros(3), np.zeros(3)), 0.0, atol=1e-18)
    assert jf_printed[0, 0] == pytest.approx(
        jf_printed[0, 1], rel=1e-5
    )  # x ~ V1 + V2: contradicts eq. (9)


def test_default_geometry_reproduces_identified_ratios() -> None:
    jf = fine_jacobian(np.zeros(3), np.zeros(3), GEO.nominal_coarse(), GEO)
    assert jf[1, 0] / jf[0, 0] == pytest.approx(510.4 / 621.9, rel=1e-9)
    assert jf[2, 0] / jf[0, 0] == pytest.approx(-16.52 / 621.9 * 1e3, rel=1e-9)  # per m
    assert GEO.r1_m == pytest.approx(30.90e-3, abs=5e-6)


@pytest.mark.parametrize(
    'pose', [np.array([30e-3, 0.0, 0.0]), np.array([0.0, 0.0, np.deg2rad(120)])]
)
def test_unreachable_pose_is_rejected_naming_the_pose(pose: np.ndarray) -> None:
    with pytest.raises(
        UnreachablePoseError, match=r'pose \(x=.*mm, y=.*mm, alpha=.*deg\) is unreachable'
    ):
        inverse_coarse(pose, np.zeros(3), GEO)


def test_inverse_fine_rejects_a_pose_the_legs_cannot_close() -> None:
    with pytest.raises(UnreachablePoseError, match='leg 1 cannot close'):
        inverse_fine(np.array([0.0, 0.05, 0.0]), GEO.nominal_coarse(), GEO)


@pytest.mark.parametrize('bad', [[np.nan, 0, 0], [0, np.inf, 0], [0, 0]])
def test_non_finite_or_wrong_size_input_is_rejected(bad: list) -> None:
    with pytest.raises(KinematicsError, match='pose must be 3 finite numbers'):
        inverse_coarse(bad, np.zeros(3), GEO)


def test_scale_model_round_trip_and_bad_readings() -> None:
    scales = ScaleGeometry()
    for pose in workspace_grid(3, 7):
        np.testing.assert_allclose(
            pose_from_scales(scales_from_pose(pose, scales), scales), pose, rtol=0, atol=1e-15
        )
    with pytest.raises(KinematicsError, match='sin'):
        pose_from_scales([0.0, 0.0, 1.0], scales)
    with pytest.raises(KinematicsError, match='finite'):
        pose_from_scales([0.0, np.nan, 0.0], scales)


def test_geometry_validation() -> None:
    with pytest.raises(KinematicsError, match='link_length_m'):
        Geometry(link_length_m=-1.0)
