"""kinematics node: ``scales`` -> ``pose``, plus forward/inverse kinematics and Jacobian services.

Wiring only; the formulas are :mod:`micro_platform_control.kinematics`:

* each ``scales`` sample (JointState, m) becomes one ``pose`` (PoseStamped, frame
  ``platform_base``) with the same stamp, by
  :func:`~micro_platform_control.kinematics.pose_from_scales` (x = s1, y = s2, alpha = asin((s3 -
  s2)/r)). Exactly one pose answers each scales sample: readings that are not finite or not
  consistent (|sin(alpha)| > 1, missing names) give a pose of NaNs, which the controller answers
  with a held output (it never integrates it), and are counted and reported;
* services ``forward_kinematics``, ``inverse_kinematics`` and ``jacobian``
  (``micro_platform_interfaces/srv/*``; eqs. 2-6) when that package is built
  (scripts/setup.d/10_interfaces.sh in a pip-only venv; colcon on a real Jazzy install); without it
  the node runs the topics only and says so.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from micro_platform_control import kinematics as kin
from micro_platform_control.errors import InvalidInputError, KinematicsError
from micro_platform_control.nodes import diagnostics as diag
from micro_platform_control.nodes.conversions import (
    CONTROL_PUB_QOS,
    CONTROL_QOS,
    DIAGNOSTICS_QOS,
    FRAME_BASE,
    NAMESPACE,
    pose_from_msg,
    pose_to_msg,
    scales_from_msg,
)
from micro_platform_control.nodes.parameters import declare_parameters
from micro_platform_control.nodes.runner import run_node
from micro_platform_control.params.tables import KINEMATICS

try:  # the rosidl package is optional at run time (module docstring)
    from micro_platform_interfaces.srv import ForwardKinematics, InverseKinematics, Jacobian
except ImportError:  # pragma: no cover - depends on the environment
    ForwardKinematics = InverseKinematics = Jacobian = None

__all__ = ['KinematicsNode', 'main']

_NAN_POSE = np.full(3, math.nan)


class KinematicsNode(Node):
    """The kinematics node (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__('kinematics', **kwargs)
        self._geometry = kin.Geometry()
        self._scales = kin.ScaleGeometry()
        self._samples = 0
        declare_parameters(self, KINEMATICS)
        self._start_readers = int(self.get_parameter('start_pose_readers').value)
        self._deferred: JointState | None = None
        self._invalid = 0
        self._last_problem = ''
        self._pub = self.create_publisher(PoseStamped, 'pose', CONTROL_PUB_QOS)
        self._sub = self.create_subscription(JointState, 'scales', self._on_scales, CONTROL_QOS)
        self._diag_pub = self.create_publisher(
            diag.DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS
        )
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self.create_timer(0.005, self._publish_deferred, clock=steady)
        self.services_available = ForwardKinematics is not None
        if self.services_available:
            self.create_service(ForwardKinematics, 'forward_kinematics', self._forward)
            self.create_service(InverseKinematics, 'inverse_kinematics', self._inverse)
            self.create_service(Jacobian, 'jacobian', self._jacobian)
        else:
            self.get_logger().warning(
                'micro_platform_interfaces is not built: kinematics services are off '
                '(run scripts/setup.sh, or colcon build on a Jazzy install)'
            )

    def _publish_deferred(self) -> None:
        if (
            self._deferred is not None
            and self._pub.get_subscription_count() >= self._start_readers
        ):
            msg, self._deferred = self._deferred, None
            self._on_scales(msg)

    def _on_scales(self, msg: JointState) -> None:
        if self._samples == 0 and self._pub.get_subscription_count() < self._start_readers:
            self._deferred = msg  # published once every reader (the recorder too) can take it
            return
        self._samples += 1
        out = PoseStamped()
        out.header.stamp = msg.header.stamp
        out.header.frame_id = FRAME_BASE
        try:
            pose = kin.pose_from_scales(scales_from_msg(msg), self._scales)
        except (InvalidInputError, KinematicsError) as exc:
            pose = _NAN_POSE
            self._invalid += 1
            self._last_problem = f'invalid scales sample: {exc}'
            self.get_logger().warning(self._last_problem, throttle_duration_sec=1.0)
        out.pose = pose_to_msg(pose)
        self._pub.publish(out)

    # -- services (any error becomes success=False with the message) ------------------------------
    def _coarse(self, request: Any) -> np.ndarray:
        if request.use_nominal_coarse:
            return self._geometry.nominal_coarse()
        return np.asarray(request.coarse, dtype=float)

    def _forward(self, request: Any, response: Any) -> Any:
        try:
            pose = kin.forward(
                np.asarray(request.fine, dtype=float),
                np.asarray(request.coarse, dtype=float),
                self._geometry,
            )
            response.pose.header.stamp = self.get_clock().now().to_msg()
            response.pose.header.frame_id = FRAME_BASE
            response.pose.pose = pose_to_msg(pose)
            response.success, response.message = True, ''
        except (InvalidInputError, KinematicsError) as exc:
            response.success, response.message = False, str(exc)
        return response

    def _inverse(self, request: Any, response: Any) -> Any:
        try:
            pose = pose_from_msg(request.pose, what='pose')
            response.fine = kin.inverse_fine(pose, self._coarse(request), self._geometry).tolist()
            response.success, response.message = True, ''
        except (InvalidInputError, KinematicsError) as exc:
            response.success, response.message = False, str(exc)
        return response

    def _jacobian(self, request: Any, response: Any) -> Any:
        try:
            pose = pose_from_msg(request.pose, what='pose')
            fine, coarse = np.asarray(request.fine, dtype=float), self._coarse(request)
            jp, jq = kin.jacobians(pose, fine, coarse, self._geometry)
            response.fine_jacobian = (
                kin.fine_jacobian(pose, fine, coarse, self._geometry).reshape(-1).tolist()
            )
            response.jp, response.jq = jp.reshape(-1).tolist(), jq.reshape(-1).tolist()
            response.success, response.message = True, ''
        except (InvalidInputError, KinematicsError) as exc:
            response.success, response.message = False, str(exc)
        return response

    def _publish_diagnostics(self) -> None:
        level = diag.WARN if self._last_problem else (diag.OK if self._samples else diag.STALE)
        text = self._last_problem or ('running' if self._samples else 'waiting for scales')
        values = {
            'samples': self._samples,
            'invalid_samples': self._invalid,
            'scales_publishers': self._sub.get_publisher_count(),
            'pose_subscribers': self._pub.get_subscription_count(),
            'services': str(self.services_available).lower(),
        }
        self._last_problem = ''
        st = diag.status(self.get_fully_qualified_name(), level, text, values)
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), [st]))


def main(args: list[str] | None = None) -> int:
    """Run the node (Jazzy idiom)."""
    return run_node(KinematicsNode, name='kinematics', args=args)


if __name__ == '__main__':
    raise SystemExit(main())
