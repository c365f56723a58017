"""The launcher's side of the managed nodes: configure and activate them through their lifecycle
services.

The project's launcher (:class:`micro_platform_bringup.graph.Graph`) starts ``fine_controller`` and
``plant_simulator`` as lifecycle nodes (unconfigured) and brings them up with the standard services
``<node>/change_state`` and ``<node>/get_state`` (lifecycle_msgs), exactly what ``ros2 lifecycle
set`` does: every node is configured, then every node is activated (the requests of a step go out
together). Each step waits for an event (the service becomes available, the response arrives),
never for a fixed time; a node process that exits meanwhile ends the wait at once. A transition
that fails raises :class:`LifecycleError` naming the node and the transition; the node's own reason
is in its log (``configure failed: ...``), which the launcher adds to the message.
"""

from __future__ import annotations

import os
import time
from typing import Any, Callable, Literal, Mapping, Sequence

from micro_platform_control.errors import MicroPlatformError

__all__ = ['LifecycleError', 'LifecycleClient', 'TRANSITIONS']

#: Transition label -> lifecycle_msgs/msg/Transition id (the ones ``ros2 lifecycle set`` takes).
TRANSITIONS: Mapping[str, int] = {
    'configure': 1,
    'cleanup': 2,
    'activate': 3,
    'deactivate': 4,
    'shutdown': 5,
}


class LifecycleError(MicroPlatformError, RuntimeError):
    """A lifecycle transition failed, or a node's lifecycle service did not answer in time."""


class LifecycleClient:
    """An rclpy node of its own (own context) on ``domain_id`` that calls lifecycle services.

    Parameters
    ----------
    domain_id : int
        ROS_DOMAIN_ID of the graph.
    env : mapping, optional, keyword-only
        The graph's environment: its ``ROS_AUTOMATIC_DISCOVERY_RANGE`` applies if this process has
        none.
    """

    def __init__(self, domain_id: int, *, env: Mapping[str, str] | None = None) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        if env and 'ROS_AUTOMATIC_DISCOVERY_RANGE' in env:
            os.environ.setdefault(
                'ROS_AUTOMATIC_DISCOVERY_RANGE', env['ROS_AUTOMATIC_DISCOVERY_RANGE']
            )
        self._context = rclpy.Context()
        rclpy.init(context=self._context, domain_id=int(domain_id))
        self.node = rclpy.create_node(
            'launcher_lifecycle',
            namespace='/',
            context=self._context,
            enable_rosout=False,
            start_parameter_services=False,
        )
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self.node)
        self._clients: dict[tuple[str, str], Any] = {}

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        import rclpy

        self._executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self._context)

    def __enter__(self) -> LifecycleClient:
        return self

    def __exit__(self, *exc: object) -> Literal[False]:
        self.close()
        return False

    def _client(self, node_fqn: str, service: str) -> Any:
        from lifecycle_msgs.srv import ChangeState, GetState

        key = (node_fqn, service)
        if key not in self._clients:
            srv_type = {'change_state': ChangeState, 'get_state': GetState}[service]
            self._clients[key] = self.node.create_client(srv_type, f'{node_fqn}/{service}')
        return self._clients[key]

    def _wait(
        self,
        condition: Callable[[], bool],
        *,
        deadline: float,
        alive: Callable[[], str],
        what: str,
    ) -> None:
        while not condition():
            dead = alive()
            if dead:
                raise LifecycleError(f'{what}: {dead}')
            if time.monotonic() > deadline:
                raise LifecycleError(f'{what}: no answer in time')
            self._executor.spin_once(timeout_sec=0.05)

    def _call(
        self,
        node_fqn: str,
        service: str,
        request: Any,
        *,
        timeout_s: float,
        alive: Callable[[], str],
    ) -> Any:
        client = self._client(node_fqn, service)
        deadline = time.monotonic() + timeout_s
        self._wait(
            client.service_is_ready, deadline=deadline, alive=alive, what=f'{node_fqn}/{service}'
        )
        future = client.call_async(request)
        self._wait(future.done, deadline=deadline, alive=alive, what=f'{node_fqn}/{service}')
        return future.result()

    def change_state(
        self,
        node_fqn: str,
        transition: str,
        *,
        timeout_s: float = 300.0,
        alive: Callable[[], str] = lambda: '',
    ) -> bool:
        """Request ``transition`` (a key of :data:`TRANSITIONS`); True if the node made it.

        ``alive()`` returns '' while the node can still answer, else why not (its process exited);
        it ends the wait at once.
        """
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request()
        request.transition.id = TRANSITIONS[transition]
        return bool(
            self._call(node_fqn, 'change_state', request, timeout_s=timeout_s, alive=alive).success
        )

    def get_state(
        self, node_fqn: str, *, timeout_s: float = 300.0, alive: Callable[[], str] = lambda: ''
    ) -> str:
        """The node's current state label (``unconfigured``, ``inactive``, ``active``,
        ``finalized``)."""
        from lifecycle_msgs.srv import GetState

        return str(
            self._call(
                node_fqn, 'get_state', GetState.Request(), timeout_s=timeout_s, alive=alive
            ).current_state.label
        )

    def bring_up(
        self,
        node_fqns: Sequence[str],
        *,
        timeout_s: float = 300.0,
        alive: Callable[[str], str] = lambda fqn: '',
    ) -> None:
        """Configure every node, then activate every node (module docstring); the requests of one
        step go out together, so the nodes configure in parallel (the laws' design takes seconds on
        a loaded machine).

        Raises
        ------
        LifecycleError
            A transition failed (message: node and transition) or a node did not answer within
            ``timeout_s``.
        """
        from lifecycle_msgs.srv import ChangeState

        for transition in ('configure', 'activate'):
            deadline = time.monotonic() + timeout_s
            futures = {}
            for fqn in node_fqns:
                client = self._client(fqn, 'change_state')
                self._wait(
                    client.service_is_ready,
                    deadline=deadline,
                    alive=lambda: alive(fqn),
                    what=f'{fqn}/change_state',
                )
                request = ChangeState.Request()
                request.transition.id = TRANSITIONS[transition]
                futures[fqn] = client.call_async(request)
            for fqn, future in futures.items():
                self._wait(
                    future.done,
                    deadline=deadline,
                    alive=lambda: alive(fqn),
                    what=f'{fqn}/change_state',
                )
                if not future.result().success:
                    raise LifecycleError(f'{fqn}: {transition} failed')
