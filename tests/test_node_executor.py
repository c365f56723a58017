"""The executor of every node process (nodes/executor.py): the SingleThreadedExecutor by default;
the EventsExecutor on request where rclpy has it (rclpy 7.1.3 of a Jazzy built from source has no
``rclpy.experimental``)."""

from __future__ import annotations

import sys

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from micro_platform_control.nodes.executor import EVENTS_EXECUTOR_ENV, make_executor


@pytest.fixture()
def default_context_up():  # noqa: ANN201
    """rclpy initialised on the default context for the test (make_executor uses it)."""
    started = not rclpy.ok()
    if started:
        rclpy.init(context=None)
    yield
    if started:
        rclpy.shutdown()


def test_single_threaded_executor_by_default(
    default_context_up: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without the request every node spins on the SingleThreadedExecutor."""
    monkeypatch.delenv(EVENTS_EXECUTOR_ENV, raising=False)
    executor = make_executor()
    try:
        assert type(executor) is SingleThreadedExecutor
    finally:
        executor.shutdown()


def test_events_executor_on_request_where_rclpy_has_it(
    default_context_up: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With ``rclpy.experimental`` (the PyPI Jazzy wheels) and the request, the EventsExecutor."""
    pytest.importorskip('rclpy.experimental')
    monkeypatch.setenv(EVENTS_EXECUTOR_ENV, '1')
    executor = make_executor()
    try:
        assert type(executor).__name__ == 'EventsExecutor'
        assert type(executor) is not SingleThreadedExecutor
    finally:
        executor.shutdown()


def test_single_threaded_executor_where_rclpy_has_no_events_executor(
    default_context_up: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An rclpy without ``rclpy.experimental`` gets the SingleThreadedExecutor even on request,
    not an ImportError (the node process would die at start)."""
    monkeypatch.setenv(EVENTS_EXECUTOR_ENV, '1')
    monkeypatch.setitem(sys.modules, 'rclpy.experimental', None)  # import now raises ImportError
    executor = make_executor()
    try:
        assert type(executor) is SingleThreadedExecutor
        assert isinstance(executor.context, Context)
    finally:
        executor.shutdown()
