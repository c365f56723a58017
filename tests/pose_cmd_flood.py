"""Flood ``/platform/pose_cmd`` (a helper process of test_graph_flood.py, not a test).

    python tests/pose_cmd_flood.py RATE_HZ SECONDS [TOPIC]

TOPIC defaults to pose_cmd; another name (nobody listening) gives the same publisher's load without
the flood reaching anyone.

Publishes PoseStamped at up to RATE_HZ (best effort of one Python process) with stamps 10..20 s in
the future (so nothing comes due and an unbounded queue would grow), then prints ``SENT n RATE``
and exits.
"""

from __future__ import annotations

import sys
import time

import rclpy
from geometry_msgs.msg import PoseStamped

from micro_platform_control.nodes.conversions import COMMAND_QOS


def main() -> int:
    rate, seconds = float(sys.argv[1]), float(sys.argv[2])
    topic = sys.argv[3] if len(sys.argv) > 3 else 'pose_cmd'
    rclpy.init()
    node = rclpy.create_node('pose_cmd_flood', namespace='/platform')
    pub = node.create_publisher(PoseStamped, topic, COMMAND_QOS)
    end_wait = time.monotonic() + 30.0
    while (
        topic == 'pose_cmd' and pub.get_subscription_count() == 0 and time.monotonic() < end_wait
    ):
        rclpy.spin_once(node, timeout_sec=0.05)
    print('FLOODING', flush=True)
    msg = PoseStamped()
    msg.header.frame_id = ''
    n = 0
    t0 = time.monotonic()
    period = 1.0 / rate
    while (now := time.monotonic()) - t0 < seconds:
        target = int((now - t0) / period) + 1
        while n < target:
            stamp_ns = time.time_ns() + 10_000_000_000 + (n % 10_000) * 1_000_000
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            msg.pose.position.x = 1e-6 * (n % 7)
            msg.pose.orientation.w = 1.0
            pub.publish(msg)
            n += 1
    elapsed = time.monotonic() - t0
    print(f'SENT {n} {n / elapsed:.0f}', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
