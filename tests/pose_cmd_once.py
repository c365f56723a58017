"""Publish one pose_cmd, as ``ros2 topic pub --once`` does (a helper process of the tests, not a
test).

    python tests/pose_cmd_once.py X_M Y_M ALPHA_RAD [SUBSCRIBERS [LEAD_S]]

One ``geometry_msgs/PoseStamped`` on ``/platform/pose_cmd`` with the default QoS (reliable,
volatile, depth 10) and a zero stamp (in force at the controller's next sample; with LEAD_S,
stamped that far ahead of the wall clock: in force at that instant), once SUBSCRIBERS (default 1)
have matched, as ``ros2 topic pub --once -w N`` (bounded wait); then prints ``SENT`` and exits.
"""

from __future__ import annotations

import math
import sys
import time

import rclpy
from geometry_msgs.msg import PoseStamped


def main() -> int:
    x, y, alpha = (float(v) for v in sys.argv[1:4])
    wanted = int(sys.argv[4]) if len(sys.argv) > 4 else 1
    lead_s = float(sys.argv[5]) if len(sys.argv) > 5 else None
    rclpy.init()
    node = rclpy.create_node('pose_cmd_once', namespace='/platform')
    pub = node.create_publisher(PoseStamped, 'pose_cmd', 10)
    end = time.monotonic() + 30.0
    while pub.get_subscription_count() < wanted and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    msg = PoseStamped()
    msg.header.frame_id = 'platform_base'
    if lead_s is not None:
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(
            time.time_ns() + int(lead_s * 1e9), 1_000_000_000
        )
    msg.pose.position.x, msg.pose.position.y = x, y
    msg.pose.orientation.x, msg.pose.orientation.w = math.sin(alpha / 2.0), math.cos(alpha / 2.0)
    pub.publish(msg)
    end = (
        time.monotonic() + 1.0
    )  # as ros2 topic pub: stay a moment so that a reliable sample is delivered
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print('SENT', flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
