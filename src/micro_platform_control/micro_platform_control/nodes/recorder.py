"""recorder node: records the graph's topics into a rosbag2 bag directory (SPEC section 6).

Wiring only; the file format is :class:`micro_platform_control.bag.writer.BagWriter`. Every topic
is taken as serialized CDR (``raw=True`` subscriptions, no decode/encode) and written with log time
= this node's clock (the simulated time under ``use_sim_time``); the publish time is set to the log
time.

Parameters: ``out`` (bag directory, required, must not exist or be empty), ``topics`` (names
relative to the namespace or absolute; default the contract's five), ``run.*`` (the run's
description stored as the MCAP metadata record ``micro_platform_run``: ``run.controller``,
``run.loop_rate_hz``, ``run.clock_mode``, ``run.experiment``, ``run.seed``, ``run.params`` and
``run.gains`` (text as the launcher wrote it); values left at their "not recorded" default are left
out; the recorder adds ``software_version`` and ``recorder_started_ns`` itself), ``flush_period_s``
(steady time; every period the chunk in progress is flushed, so a kill loses at most that much or
one chunk), ``max_bag_size_bytes`` and ``max_bag_duration_s`` (split the bag into files of at most
that size or recorded duration, as ``ros2 bag record --max-bag-size/--max-bag-duration`` do; 0 = no
limit; splitting also keeps the writer's memory flat over a long recording).

QoS: reliable subscriptions (volatile, so they match every publisher of the topic) with deep
queues; each channel's ``offered_qos_profiles`` is the publishers' QoS as seen on the live graph
when the topic is added. Topics of the contract have known types and are subscribed at start; other
topics are subscribed once their type shows up on the graph. On shutdown every message still queued
in the subscriptions' reader caches is taken and recorded (:mod:`.drain`: a reliable publisher
counts a message as delivered once it is queued there), then the bag is closed (summary, rosbag2
record, final metadata.yaml).
"""

from __future__ import annotations

import functools
import importlib
import time
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

import micro_platform_control
from micro_platform_control.bag.writer import BagWriter, qos_profile_dict
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.nodes.conversions import NAMESPACE, keep_last
from micro_platform_control.nodes.parameters import declare_parameters
from micro_platform_control.nodes.drain import drain_subscriptions
from micro_platform_control.nodes.runner import run_node
from micro_platform_control.params.tables import DEFAULT_TOPICS as _TABLE_TOPICS
from micro_platform_control.params.tables import RECORDER, RUN_PREFIX

__all__ = ['Recorder', 'main', 'DEFAULT_TOPICS', 'CONTRACT_TYPES', 'run_metadata']

#: What ``micro-platform run`` records (SPEC section 3).
DEFAULT_TOPICS = list(_TABLE_TOPICS)
#: Known types of the contract's topics (by their name relative to the namespace, or absolute).
CONTRACT_TYPES = {
    'pose_cmd': 'geometry_msgs/msg/PoseStamped',
    'pose': 'geometry_msgs/msg/PoseStamped',
    'scales': 'sensor_msgs/msg/JointState',
    'fine/voltage_cmd': 'micro_platform_interfaces/msg/VoltageCommand',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    '/clock': 'rosgraph_msgs/msg/Clock',
    'move_cmd': 'geometry_msgs/msg/PoseStamped',
    'coarse/state': 'sensor_msgs/msg/JointState',
    'coarse/position_cmd': 'micro_platform_interfaces/msg/CoarseCommand',
    # the inner loop's timing (nodes/inner_loop_host.py)
    'realtime/timing': 'std_msgs/msg/Float64MultiArray',
}

#: 10 s at 1 kHz per topic: the recorder is a normal-priority Python process; under load it falls
#: seconds behind the real-time loop's telemetry (3 topics at 1 kHz), and a KEEP_LAST reader cache
#: drops what it cannot hold.
_RECORD_QOS = keep_last(10_000, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
_CLOCK_RECORD_QOS = keep_last(100, ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)


def get_message(type_name: str) -> Any:
    """The Python class of a ROS message type ``pkg/msg/Type`` (rosidl_runtime_py is not on
    PyPI)."""
    parts = type_name.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise InvalidInputError(f'message type must look like pkg/msg/Type, got {type_name!r}')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError):
        raise InvalidInputError(f'message type {type_name} is not installed') from None


def _software_version() -> str:
    return getattr(micro_platform_control, '__version__', None) or _dist_version()


def _dist_version() -> str:
    try:
        from importlib.metadata import version

        return version('micro_platform_control')
    except Exception:  # not installed (source tree): the setup.py version
        return '0.1.0+source'


def run_metadata(values: dict[str, Any]) -> dict[str, str]:
    """The ``micro_platform_run`` record from the ``run.*`` parameters (those left at their default
    are left out)."""
    unset = RECORDER.defaults()
    return {
        name[len(RUN_PREFIX) :]: str(value)
        for name, value in values.items()
        if name.startswith(RUN_PREFIX) and value != unset[name]
    }


class Recorder(Node):
    """The recorder node (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__('recorder', **kwargs)
        values = declare_parameters(self, RECORDER)
        out = str(values['out'])
        if not out:
            raise InvalidInputError(
                'recorder needs the parameter out (bag directory), e.g. -p out:=bags/run1'
            )
        run_meta = run_metadata(values)
        self.bag = BagWriter(
            Path(out),
            max_bag_size_bytes=int(self.get_parameter('max_bag_size_bytes').value),
            max_bag_duration_s=float(self.get_parameter('max_bag_duration_s').value),
        )
        run_meta.setdefault('software_version', _software_version())
        run_meta['recorder_started_ns'] = str(self.get_clock().now().nanoseconds)
        self.bag.add_metadata('micro_platform_run', run_meta)
        self._pending: dict[str, str | None] = {}
        for name in self.get_parameter('topics').value:
            full = self.resolve_topic_name(name)
            known = CONTRACT_TYPES.get(name) or CONTRACT_TYPES.get(full)
            self._pending[full] = known
        self._subs: dict[str, Any] = {}
        self.received = 0
        self.drained = 0  # of them, taken at close from the reader caches (module drain)
        self._closed = False
        self.get_logger().info(f'recording {sorted(self._pending)} into {out}')
        self._subscribe_known()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.1, self._discover, clock=steady)
        self.create_timer(
            float(self.get_parameter('flush_period_s').value), self.bag.flush, clock=steady
        )

    def _subscribe_known(self) -> None:
        for topic, type_name in list(self._pending.items()):
            if type_name is not None:
                self._subscribe(topic, type_name)

    def _discover(self) -> None:
        if not any(t is None for t in self._pending.values()):
            return
        graph = dict(self.get_topic_names_and_types())
        for topic, type_name in list(self._pending.items()):
            if type_name is None and graph.get(topic):
                self._subscribe(topic, graph[topic][0])

    def _subscribe(self, topic: str, type_name: str) -> None:
        msg_type = get_message(type_name)
        qos = _CLOCK_RECORD_QOS if topic == '/clock' else _RECORD_QOS
        self._subs[topic] = self.create_subscription(
            msg_type, topic, functools.partial(self._on_message, topic, type_name), qos, raw=True
        )
        del self._pending[topic]

    def _offered_qos(self, topic: str) -> list[dict[str, Any]]:
        profiles: list[dict[str, Any]] = []
        if (
            not self.context.ok()
        ):  # a topic first seen while draining at shutdown: the graph cannot be asked
            return profiles
        for info in self.get_publishers_info_by_topic(topic):
            q = info.qos_profile
            profiles.append(
                qos_profile_dict(
                    reliability=q.reliability.name.lower(),
                    durability=q.durability.name.lower(),
                    history=q.history.name.lower(),
                    depth=int(q.depth),
                    liveliness=q.liveliness.name.lower(),
                )
            )
        return profiles

    def _on_message(self, topic: str, type_name: str, data: bytes) -> None:
        log_ns = self.get_clock().now().nanoseconds
        if not self.bag.has_topic(topic):
            self.bag.add_topic(topic, type_name, offered_qos_profiles=self._offered_qos(topic))
        self.bag.write(topic, data, log_time_ns=log_ns, publish_time_ns=log_ns)
        self.received += 1

    def close(self) -> None:
        """Record every message still queued in the subscriptions, then finish the bag
        (idempotent)."""
        if not self._closed:
            self.drained = drain_subscriptions(self._subs.values())
            self._closed = True
        self.bag.close()


def _close(node: Recorder) -> None:
    started = time.monotonic()
    node.close()
    print(
        f'recorder: bag closed ({node.received} messages, {node.drained} of them drained at '
        'shutdown, '
        f'{time.monotonic() - started:.3f} s)',
        flush=True,
    )


def main(args: list[str] | None = None) -> int:
    """Record until Ctrl-C / SIGTERM / external shutdown, then close the bag (Jazzy idiom)."""
    # rclpy's handlers turn SIGINT and SIGTERM into an external shutdown
    return run_node(Recorder, name='recorder', args=args, before_destroy=_close)


if __name__ == '__main__':
    raise SystemExit(main())
