#!/usr/bin/env python3
"""Check DDS access control for real: does a rogue enclave get to publish ``fine/voltage_cmd``?

Usage (a ROS 2 install with a security-enabled DDS, e.g. Cyclone DDS built with security; the
keystore from ``python -m micro_platform_hw.dds_security create-keystore KS``):

    ROS_SECURITY_KEYSTORE=KS ROS_SECURITY_ENABLE=true ROS_SECURITY_STRATEGY=Enforce \
        python3 scripts/dds_enforcement_probe.py --role listener --enclave
        /platform/hardware_bridge &
    ... --role talker --enclave /platform/fine_controller     (allowed: the listener receives)
    ... --role talker --enclave /platform/recorder            (denied: publisher refused or nothing arrives)

``--role listener`` prints ``RECEIVED n`` once it has n messages (or ``RECEIVED 0`` at its
timeout); ``--role talker`` prints ``PUBLISHER_CREATED`` or ``PUBLISHER_REFUSED <reason>`` and
publishes for ``--seconds``. ``--role probe`` only creates a node and prints ``NODE_OK`` or
``NODE_REFUSED <reason>`` (is security available at all?). Exit code 0 in every case that is a
finding; 2 for bad usage.
"""  # noqa: E501

from __future__ import annotations

import argparse
import sys
import time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--role', choices=('probe', 'talker', 'listener'), required=True)
    p.add_argument('--enclave', required=True)
    p.add_argument('--topic', default='/platform/fine/voltage_cmd')
    p.add_argument('--seconds', type=float, default=5.0)
    p.add_argument('--count', type=int, default=3)
    args = p.parse_args(argv)
    import rclpy
    from std_msgs.msg import Float64MultiArray

    try:
        rclpy.init(args=['--ros-args', '--enclave', args.enclave])
        # the node is named after its enclave: permissions name the node's own services
        # (~/get_parameters...)
        ns, _, name = args.enclave.rpartition('/')
        node = rclpy.create_node(name, namespace=ns or '/')
    except Exception as exc:  # noqa: BLE001 (report whatever the rmw says)
        print(
            f'NODE_REFUSED {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ""}',
            flush=True,
        )
        return 0
    if args.role == 'probe':
        print('NODE_OK', flush=True)
    elif args.role == 'talker':
        try:
            pub = node.create_publisher(Float64MultiArray, args.topic, 10)
        except Exception as exc:  # noqa: BLE001
            print(
                f'PUBLISHER_REFUSED {type(exc).__name__}: {str(exc).splitlines()[0]}', flush=True
            )
        else:
            print('PUBLISHER_CREATED', flush=True)
            msg = Float64MultiArray()
            msg.data = [9.0, 9.0, 9.0]
            end = time.monotonic() + args.seconds
            while time.monotonic() < end:
                pub.publish(msg)
                rclpy.spin_once(node, timeout_sec=0.05)
    else:
        got: list[object] = []
        node.create_subscription(Float64MultiArray, args.topic, got.append, 10)
        print('LISTENING', flush=True)
        end = time.monotonic() + args.seconds
        while time.monotonic() < end and len(got) < args.count:
            rclpy.spin_once(node, timeout_sec=0.05)
        print(f'RECEIVED {len(got)}', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
