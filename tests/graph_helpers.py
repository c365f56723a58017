"""Shared helpers for multi-process ROS tests: private domains, node processes, a probe node,
awaiting events.

General on purpose (the hardware tests reuse them):

* :func:`test_domain_id` picks a ROS_DOMAIN_ID from a range that no participant on this host uses
  and reserves it with a lock file, so parallel test runs do not collide (the graph tests use
  120-169).
* :func:`start_graph` starts :class:`micro_platform_bringup.graph.Graph` processes on that domain.
* :class:`Probe` is the test's own rclpy node (own context, same domain, localhost discovery):
  subscribe and collect messages, look at the live graph, call services and set parameters through
  the real parameter service, and :meth:`Probe.wait_for` spins until a condition holds (events, not
  sleeps).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile

from micro_platform_bringup.graph import Graph, NodeSpec, free_domain_id
from micro_platform_bringup.lifecycle import LifecycleClient

#: What rmw reports for an endpoint whose participant (node) has not been discovered yet.
UNKNOWN_NODE = '_UNKNOWN_'

__all__ = [
    'test_domain_id',
    'start_graph',
    'Probe',
    'Collected',
    'children_of',
    'GRAPH_DOMAINS',
    'assert_configure_refused',
]

#: The domain ids of the graph tests (per the assignment of ranges between test suites).
GRAPH_DOMAINS = tuple(range(120, 170))


def test_domain_id(candidates: Sequence[int] = GRAPH_DOMAINS) -> tuple[int, Any]:
    """A free domain id from ``candidates`` (rotated by the pid so parallel runs start apart) and
    its lock."""
    cands = list(candidates)
    shift = os.getpid() % len(cands)
    return free_domain_id(cands[shift:] + cands[:shift])


test_domain_id.__test__ = False  # not a test, despite the name


def start_graph(
    specs: Sequence[NodeSpec],
    *,
    domain_id: int,
    log_dir: Path,
    env: Mapping[str, str] | None = None,
) -> Graph:
    """Start ``specs`` as processes on ``domain_id`` (logs in ``log_dir``, ``env`` added to the
    environment); stop with ``graph.stop()``."""
    graph = Graph(
        specs,
        domain_id=domain_id,
        log_dir=log_dir,
        env={'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', **dict(env or {})},
    )
    graph.start()
    return graph


def children_of(pid: int) -> list[int]:
    """Pids of every live descendant of ``pid`` (from /proc), for stray-process checks."""
    parents: dict[int, int] = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
        except OSError:
            continue
        # pid (comm) state ppid ...; comm may hold spaces/parentheses: split after the last ')'
        fields = stat[stat.rfind(')') + 2 :].split()
        if fields and fields[0] != 'Z':
            parents[int(entry.name)] = int(fields[1])
    out, frontier = [], [pid]
    while frontier:
        p = frontier.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out.extend(kids)
        frontier.extend(kids)
    return out


@dataclass
class Collected:
    """Messages received on one subscription, with the probe's steady receive times."""

    messages: list[Any] = field(default_factory=list)
    times: list[float] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.messages)


class Probe:
    """The test's own rclpy node on the graph's domain (module docstring)."""

    def __init__(
        self, domain_id: int, *, name: str = 'test_probe', namespace: str = '/platform'
    ) -> None:
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.domain_id = domain_id
        self._lifecycle_client: LifecycleClient | None = None
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        if self._lifecycle_client is not None:
            self._lifecycle_client.close()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> Probe:
        return self

    def __exit__(self, *exc: object) -> bool:
        self.close()
        return False

    # -- events -----------------------------------------------------------------------------------
    def spin(self, duration_s: float) -> None:
        """Process callbacks for ``duration_s`` (for collecting data over a window, not for
        waiting)."""
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def wait_for(
        self, condition: Callable[[], bool], *, timeout_s: float, what: str = 'condition'
    ) -> None:
        """Spin until ``condition()`` is true; AssertionError naming ``what`` after
        ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > end:
                raise AssertionError(f'timed out after {timeout_s:g} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.05)

    def collect(self, msg_type: Any, topic: str, qos: QoSProfile | int = 10) -> Collected:
        """Subscribe and keep every message (with its steady receive time)."""
        box = Collected()

        def on_msg(msg: Any) -> None:
            box.messages.append(msg)
            box.times.append(time.monotonic())

        self.node.create_subscription(msg_type, topic, on_msg, qos)
        return box

    # -- graph, parameters, services --------------------------------------------------------------
    def topic_types(self) -> dict[str, list[str]]:
        """The live graph's topics and their types."""
        return dict(self.node.get_topic_names_and_types())

    def endpoint_nodes(
        self, topic: str, *, kind: str = 'publishers', minimum: int = 1, timeout_s: float = 20.0
    ) -> list[tuple[str, str]]:
        """``(namespace, name)`` of the nodes owning ``topic``'s publishers (or
        ``kind='subscriptions'``).

        DDS announces an endpoint and the participant that owns it separately: an endpoint can be
        listed while its node is still ``_NODE_NAME_UNKNOWN_``. This waits (bounded by
        ``timeout_s``) until at least ``minimum`` endpoints are listed and every one of them has
        its node name and namespace known, then returns them sorted, so callers assert on what the
        graph really says and not on a discovery race.
        """
        info_of = {
            'publishers': self.node.get_publishers_info_by_topic,
            'subscriptions': self.node.get_subscriptions_info_by_topic,
        }[kind]

        last: list[tuple[str, str]] = []

        def all_known() -> bool:
            last[:] = sorted((i.node_namespace, i.node_name) for i in info_of(topic))
            return len(last) >= minimum and not any(
                UNKNOWN_NODE in ns or UNKNOWN_NODE in name for ns, name in last
            )

        self.wait_for(
            all_known,
            timeout_s=timeout_s,
            what=f'{minimum}+ {kind} of {topic} with their nodes known',
        )
        return list(last)

    def set_parameters(
        self, node_fqn: str, params: dict[str, Any], *, timeout_s: float = 10.0
    ) -> list[Any]:
        """Set parameters through ``<node>/set_parameters`` (the real service); returns the
        SetParametersResults."""
        from rcl_interfaces.srv import SetParameters

        client = self.node.create_client(SetParameters, f'{node_fqn}/set_parameters')
        self.wait_for(
            client.service_is_ready, timeout_s=timeout_s, what=f'{node_fqn}/set_parameters'
        )
        request = SetParameters.Request()
        request.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in params.items()]
        future = client.call_async(request)
        self.wait_for(future.done, timeout_s=timeout_s, what='the set_parameters response')
        self.node.destroy_client(client)
        return list(future.result().results)

    def change_state(self, node_fqn: str, transition: str, *, timeout_s: float = 180.0) -> bool:
        """``ros2 lifecycle set <node> <transition>``, through the launcher's own client (which
        survives a lost reply); True if it succeeded."""
        return self._lifecycle().change_state(node_fqn, transition, timeout_s=timeout_s)

    def lifecycle_state(self, node_fqn: str, *, timeout_s: float = 180.0) -> str:
        """``ros2 lifecycle get <node>``: the state's label."""
        return self._lifecycle().get_state(node_fqn, timeout_s=timeout_s)

    def _lifecycle(self) -> LifecycleClient:
        if self._lifecycle_client is None:
            self._lifecycle_client = LifecycleClient(self.domain_id)
        return self._lifecycle_client

    def call(self, srv_type: Any, name: str, request: Any, *, timeout_s: float = 10.0) -> Any:
        """Call a service and return its response."""
        client = self.node.create_client(srv_type, name)
        self.wait_for(client.service_is_ready, timeout_s=timeout_s, what=f'service {name}')
        future = client.call_async(request)
        self.wait_for(future.done, timeout_s=timeout_s, what=f'the response of {name}')
        self.node.destroy_client(client)
        return future.result()


def coordinator_has_samples(diagnostics: Sequence[Any]) -> bool:
    """True once the coordinator's diagnostics (DiagnosticArray messages) count coarse/state
    samples and poses: it refuses goals until both have arrived."""
    for msg in diagnostics:
        for st in msg.status:
            if st.name == '/platform/coordinator':
                values = {kv.key: kv.value for kv in st.values}
                if int(values.get('samples', '0')) > 0 and int(values.get('poses', '0')) > 0:
                    return True
    return False


def assert_configure_refused(probe: Probe, graph: Graph, name: str, expected: str) -> None:
    """Node ``name`` of ``graph`` (started unmanaged) refuses ``configure``: the transition fails,
    the node stays unconfigured and its process runs on, and its log has ``configure failed:
    <expected>``, no traceback."""
    fqn = f'/platform/{name}'
    assert probe.change_state(fqn, 'configure') is False
    assert probe.lifecycle_state(fqn) == 'unconfigured'
    assert graph.poll()[name] is None, graph.log_text(name)  # a failed transition, not an exit
    log = graph.log_text(name)
    assert f'configure failed: {expected}' in log, log
    assert 'Traceback' not in log, log


def await_telemetry_until(domain: int, t_s: float, *, timeout_s: float = 60.0) -> None:
    """Wait until the host has published the loop's telemetry up to ROS time ``t_s`` (a ``pose``
    stamped at or after it). The loop runs ahead of its ROS host: under load the host publishes the
    samples of its ring late, and stopping the graph at the experiment's exit cut the bag short
    (seen at load 24: the bag ended 0.8 s into a 3.3 s loop run)."""
    with Probe(domain, name='telemetry_probe') as probe:
        poses = probe.collect(PoseStamped, 'pose', 100)
        probe.wait_for(
            lambda: any(
                m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec >= t_s for m in poses.messages
            ),
            timeout_s=timeout_s,
            what=f'pose telemetry stamped after {t_s:.3f}',
        )
