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

import functools
import os
import time
from typing import Any, Callable, Literal, Mapping, Sequence

from micro_platform_control.errors import MicroPlatformError

__all__ = ['LifecycleError', 'LifecycleClient', 'TRANSITIONS', 'TRANSITION_GOALS']

#: Transition label -> lifecycle_msgs/msg/Transition id (the ones ``ros2 lifecycle set`` takes).
TRANSITIONS: Mapping[str, int] = {
    'configure': 1,
    'cleanup': 2,
    'activate': 3,
    'deactivate': 4,
    'shutdown': 5,
}

#: Transition label -> the primary state it ends in when it succeeds.
TRANSITION_GOALS: Mapping[str, str] = {
    'configure': 'inactive',
    'cleanup': 'unconfigured',
    'activate': 'active',
    'deactivate': 'inactive',
    'shutdown': 'finalized',
}

#: The intermediate states a node reports while a transition runs (lifecycle_msgs/msg/State).
_TRANSITION_STATES = frozenset(
    ('configuring', 'cleaningup', 'shuttingdown', 'activating', 'deactivating', 'errorprocessing')
)

#: A service response not here this long after its request is asked for again (or, for a
#: transition, looked up with get_state): DDS can drop the reply to a client whose reply reader the
#: server has not matched yet, and a lost reply must not hang the launcher for its whole timeout.
RESEND_AFTER_S = 15.0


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
        """Call one service; a request unanswered after :data:`RESEND_AFTER_S` is sent again (the
        callers' requests are idempotent: get_state, or change_state guarded by
        :meth:`change_state`)."""
        client = self._client(node_fqn, service)
        deadline = time.monotonic() + timeout_s
        what = f'{node_fqn}/{service}'
        self._wait(client.service_is_ready, deadline=deadline, alive=alive, what=what)
        while True:
            future = client.call_async(request)
            attempt_end = min(deadline, time.monotonic() + RESEND_AFTER_S)
            try:
                self._wait(future.done, deadline=attempt_end, alive=alive, what=what)
            except LifecycleError:
                if time.monotonic() >= deadline or alive():
                    raise
                client.remove_pending_request(future)
                continue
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
        deadline = time.monotonic() + timeout_s
        future = self._request_transition(node_fqn, transition, deadline=deadline, alive=alive)
        return self._await_transition(node_fqn, transition, future, deadline=deadline, alive=alive)

    def _request_transition(
        self, node_fqn: str, transition: str, *, deadline: float, alive: Callable[[], str]
    ) -> Any:
        from lifecycle_msgs.srv import ChangeState

        client = self._client(node_fqn, 'change_state')
        self._wait(
            client.service_is_ready,
            deadline=deadline,
            alive=alive,
            what=f'{node_fqn}/change_state',
        )
        request = ChangeState.Request()
        request.transition.id = TRANSITIONS[transition]
        return client.call_async(request)

    def _await_transition(
        self,
        node_fqn: str,
        transition: str,
        future: Any,
        *,
        deadline: float,
        alive: Callable[[], str],
    ) -> bool:
        """The reply to a change_state request; True if the transition succeeded.

        A reply not here after :data:`RESEND_AFTER_S` is looked up with get_state (answered once
        a running transition ended, as the node serves its services in turn): the goal state means
        the transition happened and its reply was lost; a transition state (``configuring``, ...)
        means it still runs; any other state means the request or a refusal's reply was lost, and
        the request goes out again (a refused transition is refused again).
        """
        client = self._client(node_fqn, 'change_state')
        what = f'{node_fqn}/change_state {transition}'
        while True:
            attempt_end = min(deadline, time.monotonic() + RESEND_AFTER_S)
            try:
                self._wait(future.done, deadline=attempt_end, alive=alive, what=what)
                return bool(future.result().success)
            except LifecycleError:
                if time.monotonic() >= deadline or alive():
                    raise
            state = self.get_state(
                node_fqn, timeout_s=max(1.0, deadline - time.monotonic()), alive=alive
            )
            if future.done():
                return bool(future.result().success)
            if state in _TRANSITION_STATES:  # still running (a node serving get_state meanwhile)
                continue
            client.remove_pending_request(future)
            if state == TRANSITION_GOALS[transition]:
                return True
            future = self._request_transition(node_fqn, transition, deadline=deadline, alive=alive)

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
        for transition in ('configure', 'activate'):
            deadline = time.monotonic() + timeout_s
            futures = {
                fqn: self._request_transition(
                    fqn, transition, deadline=deadline, alive=functools.partial(alive, fqn)
                )
                for fqn in node_fqns
            }
            for fqn, future in futures.items():
                ok = self._await_transition(
                    fqn, transition, future, deadline=deadline, alive=functools.partial(alive, fqn)
                )
                if not ok:
                    raise LifecycleError(f'{fqn}: {transition} failed')
