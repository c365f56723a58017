"""Package tests of micro_platform_control (``colcon test``): the ROS-free core against closed
forms."""

import math

import numpy as np

from micro_platform_control.experiments import paper_steps
from micro_platform_control.kinematics import pose_from_scales, scales_from_pose
from micro_platform_control.metrics import paper_index


def test_scales_round_trip_is_exact_to_round_off() -> None:
    """s1 = x, s2 = y, s3 = y + r sin(alpha) and back (1e-15 relative: only the asin round
    trip)."""
    pose = np.array([1.2e-6, -0.7e-6, math.radians(0.002)])
    back = pose_from_scales(scales_from_pose(pose))
    np.testing.assert_allclose(back, pose, rtol=1e-12, atol=1e-18)


def test_paper_schedule_and_index() -> None:
    """The paper's three single-axis steps; eq. (12) on known numbers: (1/6)(3 * 10/10 + 3 *
    0.02/0.02) = 1."""
    schedule = paper_steps()
    assert [c.pose for c in schedule.commands][0] == (1e-6, 0.0, 0.0)
    assert paper_index([10.0, 10.0, 10.0], [0.02, 0.02, 0.02]) == 1.0
