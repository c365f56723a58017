"""The launcher's lifecycle client survives a lost reply (DDS can drop the reply to a client whose
reply reader the server has not matched yet).

Real rclpy services on a test domain: ``/platform/mute/change_state`` is served by a node that is
never spun (its requests are never answered: a lost reply), ``/platform/mute/get_state`` by a
node spun in a thread, answering the state the test sets. ``RESEND_AFTER_S`` is shortened so
that the lookup happens within the test.
"""

from __future__ import annotations

import threading
from typing import Iterator

import pytest
import rclpy
from lifecycle_msgs.msg import State
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from graph_helpers import test_domain_id
from micro_platform_bringup import lifecycle
from micro_platform_bringup.lifecycle import LifecycleClient, LifecycleError

pytestmark = pytest.mark.graph


class _MuteNode:
    """change_state never answered; get_state answers ``self.label``."""

    def __init__(self, domain_id: int) -> None:
        self.label = 'inactive'
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.deaf = rclpy.create_node(
            'mute_transitions', namespace='/platform', context=self.context
        )
        self.deaf.create_service(ChangeState, '/platform/mute/change_state', lambda req, res: res)
        self.node = rclpy.create_node('mute_state', namespace='/platform', context=self.context)
        self.node.create_service(GetState, '/platform/mute/get_state', self._get_state)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)  # the deaf node is never spun
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _get_state(
        self, _request: GetState.Request, response: GetState.Response
    ) -> GetState.Response:
        response.current_state = State(label=self.label)
        return response

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:
            pass  # close() shut the context down

    def close(self) -> None:
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        self.deaf.destroy_node()


@pytest.fixture
def mute(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[_MuteNode, LifecycleClient]]:
    monkeypatch.setattr(lifecycle, 'RESEND_AFTER_S', 0.5)
    domain_id, lock = test_domain_id()
    node = _MuteNode(domain_id)
    client = LifecycleClient(domain_id)
    try:
        yield node, client
    finally:
        client.close()
        node.close()
        lock.close()


def test_a_lost_reply_to_a_transition_that_happened_is_read_from_get_state(
    mute: tuple[_MuteNode, LifecycleClient],
) -> None:
    _node, client = mute
    assert client.change_state('/platform/mute', 'configure', timeout_s=30.0) is True


def test_a_transition_whose_state_never_arrives_ends_at_its_deadline_naming_it(
    mute: tuple[_MuteNode, LifecycleClient],
) -> None:
    """get_state keeps saying 'unconfigured': the request is sent again every RESEND_AFTER_S,
    and the deadline ends the wait with the node and the transition named."""
    node, client = mute
    node.label = 'unconfigured'
    with pytest.raises(LifecycleError, match=r'/platform/mute/change_state configure: no answer'):
        client.change_state('/platform/mute', 'configure', timeout_s=3.0)
