"""Launch actions shared by the launch files (imports ``launch``: only for a ROS 2 install, not the
core)."""

from __future__ import annotations

from typing import Any, Iterable

from launch.actions import EmitEvent, LogInfo, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit, OnProcessStart
from launch.events import Shutdown

__all__ = ['RunEnd', 'NodeDied', 'BringUp']


class NodeDied(RuntimeError):
    """A node of the launch exited when it should not have: the launch shuts down and exits 1."""


class RunEnd:
    """When the launch ends: once every node that ends by itself has exited cleanly, or when any
    node dies.

    Parameters
    ----------
    finishing : iterable of str
        Names of the nodes that end by themselves when the run is over (the experiment; in lockstep
        also the simulator, which flushes its last reports first). Empty: only a node exiting ends
        the launch.

    Every node gets :meth:`on_exit_of`. A clean exit (0) of a finishing node is expected; when the
    last one has gone, ``Shutdown("run finished")`` stops the rest (the recorder closes its bag)
    and ``ros2 launch`` exits 0. Any other exit, or any exit of another node, is a node dying: the
    handler raises :class:`NodeDied` ("<name> exited with code N"), which launch reports, turns
    into a shutdown of every other node and an exit status of 1, so a script can tell a failed run.
    Exits during the shutdown itself are ignored.
    """

    def __init__(self, finishing: Iterable[str]) -> None:
        self.waiting = set(finishing)

    def on_exit_of(self, action: Any, name: str) -> RegisterEventHandler:
        """The OnProcessExit handler of node ``name`` started by ``action``."""

        def on_exit(event: Any, context: Any) -> list[Any]:
            if context.is_shutdown:
                return []
            code = event.returncode
            if code != 0 or name not in self.waiting:
                raise NodeDied(f'{name} exited with code {code}; shutting down the launch')
            self.waiting.discard(name)
            if self.waiting:
                return []
            return [
                LogInfo(msg='run finished: shutting down the launch'),
                EmitEvent(event=Shutdown(reason='run finished')),
            ]

        return RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit))


class BringUp:
    """Configure every lifecycle node of the launch, then activate them all, as ``graph.Graph``
    does.

    Event-ordered, through the same services as ``ros2 lifecycle set``: once a node's process has
    started, a ``ChangeState(configure)`` (launch_ros waits for the node's ``change_state``
    service); when the last of them reports configuring -> inactive, ``ChangeState(activate)`` to
    every one. So no node starts its run (the simulator's ``start_timeout_s`` counts from its
    activation) while another still designs its laws. A failed configure (configuring ->
    unconfigured: the node logged ``configure failed: <reason>``) raises :class:`NodeDied`, so the
    launch shuts every node down and exits 1. Later transitions (by hand) are left alone.
    """

    def __init__(self) -> None:
        self._actions: dict[str, Any] = {}
        self._configured: set[str] = set()
        self._activated = False

    def manage(self, action: Any, name: str) -> list[Any]:
        """The event handlers that bring up ``action`` (a ``launch_ros.actions.LifecycleNode``)
        named ``name``."""
        from launch_ros.event_handlers import OnStateTransition
        from lifecycle_msgs.msg import Transition

        self._actions[name] = action

        def configured(context: Any) -> list[Any]:
            self._configured.add(name)
            if self._activated or self._configured != set(self._actions):
                return []
            self._activated = True
            return [_change(a, Transition.TRANSITION_ACTIVATE) for a in self._actions.values()]

        def refused(context: Any) -> list[Any]:
            if context.is_shutdown:
                return []
            raise NodeDied(
                f'{name}: configure failed (reason in its log above); shutting down the launch'
            )

        started = OnProcessStart(
            target_action=action, on_start=[_change(action, Transition.TRANSITION_CONFIGURE)]
        )
        done = OnStateTransition(
            target_lifecycle_node=action,
            start_state='configuring',
            goal_state='inactive',
            entities=[OpaqueFunction(function=configured)],
        )
        failed = OnStateTransition(
            target_lifecycle_node=action,
            start_state='configuring',
            goal_state='unconfigured',
            entities=[OpaqueFunction(function=refused)],
        )
        return [
            RegisterEventHandler(started),
            RegisterEventHandler(done),
            RegisterEventHandler(failed),
        ]


def _change(action: Any, transition_id: int) -> EmitEvent:
    from launch.events import matches_action
    from launch_ros.events.lifecycle import ChangeState

    return EmitEvent(
        event=ChangeState(
            lifecycle_node_matcher=matches_action(action), transition_id=transition_id
        )
    )
