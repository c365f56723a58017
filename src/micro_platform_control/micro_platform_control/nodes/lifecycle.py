"""Lifecycle plumbing shared by the managed nodes (fine_controller, plant_simulator).

Both follow the same pattern (docs/architecture.md, "Lifecycle"): parameters are declared in
``__init__``; ``on_configure`` reads and checks them and builds what the node computes with (laws,
plant); a refused value is a FAILED transition with one log line ``configure failed: <reason naming
the value>`` and the node stays unconfigured (the process keeps running, so ``ros2 lifecycle set
<node> configure`` can be tried again after a parameter change); ``on_activate`` creates the inputs
and outputs of the running node and its timers, and ``on_deactivate`` / ``on_cleanup`` /
``on_shutdown`` destroy them again. :class:`Owned` keeps the entities one state created, so leaving
the state destroys exactly those.

In-process companions (the fine_controller built inside the real-time inner loop's host process)
are brought up by their host with :func:`bring_up`. :func:`refuse_unavailable_transitions` makes a
``change_state`` request for a transition the current state does not offer a refusal (``success:
false``) instead of an exception that ends the process (rclpy 7.1 raises from its service callback
for a transition id that is not available; ``ros2 lifecycle set`` checks first, other clients need
not).
"""

from __future__ import annotations

from typing import Any

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from rclpy.timer import Timer

from micro_platform_control.errors import ControllerError, MicroPlatformError

__all__ = [
    'Owned',
    'configure_failed',
    'bring_up',
    'refuse_unavailable_transitions',
    'CONFIGURE_ERRORS',
]

#: What a bad parameter, schedule or file raises while a node configures (turned into a FAILED
#: transition).
CONFIGURE_ERRORS = (MicroPlatformError, ValueError, TypeError)


class Owned:
    """The timers, publishers and subscriptions one lifecycle state created (destroyed
    together)."""

    def __init__(self, node: LifecycleNode) -> None:
        self._node = node
        self._items: list[Any] = []

    def __call__(self, entity: Any) -> Any:
        """Keep ``entity`` (returned unchanged, so ``self._pub =
        owned(self.create_publisher(...))``)."""
        self._items.append(entity)
        return entity

    def release(self) -> None:
        """Destroy every kept entity, newest first."""
        node = self._node
        while self._items:
            entity = self._items.pop()
            if isinstance(entity, Timer):
                node.destroy_timer(entity)
            elif isinstance(entity, Publisher):
                node.destroy_publisher(entity)
            elif isinstance(entity, Subscription):
                node.destroy_subscription(entity)

    def __len__(self) -> int:
        return len(self._items)


def configure_failed(node: LifecycleNode, exc: BaseException) -> TransitionCallbackReturn:
    """Log ``configure failed: <exc>`` (one line), remember it as ``node.configure_problem``;
    FAILURE."""
    text = str(exc) or type(exc).__name__
    setattr(node, 'configure_problem', text)
    node.get_logger().error(f'configure failed: {text}; the node stays unconfigured')
    return TransitionCallbackReturn.FAILURE


def bring_up(node: LifecycleNode) -> None:
    """Configure and activate ``node`` in this process (the host of an in-process companion).

    Raises
    ------
    ControllerError
        Configure or activate did not succeed (the message is the node's own reason).
    """
    if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
        raise ControllerError(
            f'{node.get_name()}: configure failed: '
            f'{getattr(node, "configure_problem", "") or "see the log"}'
        )
    if node.trigger_activate() != TransitionCallbackReturn.SUCCESS:
        raise ControllerError(
            f'{node.get_name()}: activate failed: '
            f'{getattr(node, "configure_problem", "") or "see the log"}'
        )


def refuse_unavailable_transitions(node: LifecycleNode) -> None:
    """Answer a ``change_state`` request for an unavailable transition with ``success: false`` and
    a warning.

    rclpy's own handler raises RCLError ("Transition is not registered") from the service callback,
    which ends the node's process; the state machine is unchanged when it does, so refusing is
    exact.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    service = getattr(
        node, '_service_change_state', None
    )  # rclpy's ChangeState service of the node
    if service is None:
        return
    handle = service.callback

    def guarded(request: Any, response: Any) -> Any:
        try:
            return handle(request, response)
        except _rclpy.RCLError:
            state = node._state_machine.current_state[1]
            node.get_logger().warning(
                f'change_state: transition {request.transition.id} '
                f'{request.transition.label!r} is not available in state {state!r}; refused'
            )
            response.success = False
            return response

    service.callback = guarded
