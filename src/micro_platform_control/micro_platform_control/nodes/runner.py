"""The one entry-point lifecycle of every node process (Jazzy idiom), so each node's ``main`` is
one call.

``rclpy.init``; build the node (a lifecycle node given ``--autostart`` on the command line is
configured and activated at once, as ``hardware_bridge --autostart``; a failed configure leaves it
unconfigured, with its reason logged); spin (:mod:`.executor`: forever, or until ``node.done`` for
nodes that end by themselves); Ctrl-C and external shutdown end quietly; a node started by the
project's launcher (environment ``MICRO_PLATFORM_LAUNCHER_PID``) gets SIGINT when the launcher
dies, however it dies (Linux ``PR_SET_PDEATHSIG``), so it shuts down in order (the bridge to its
safe voltage, the recorder closing its bag) instead of running on unsupervised, and it does not
start at all if the launcher is already gone; a :class:`MicroPlatformError` (a bad parameter,
schedule or file) is printed as one line ``<name>: <message>`` and gives exit status 2; the node
is always destroyed and rclpy shut down.
"""

from __future__ import annotations

import sys
from typing import Callable, Sequence, TypeVar

import rclpy
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from micro_platform_control.errors import MicroPlatformError
from micro_platform_control.launcher_lifetime import follow_launcher
from micro_platform_control.nodes.executor import make_executor, spin_until

__all__ = ['run_node']

N = TypeVar('N', bound=Node)


def run_node(
    factory: Callable[[], N],
    *,
    name: str,
    args: Sequence[str] | None = None,
    until_done: bool = False,
    after_spin: Callable[[N], int] | None = None,
    before_destroy: Callable[[N], None] | None = None,
) -> int:
    """Run one node process; returns its exit status.

    Parameters
    ----------
    factory : callable
        Builds the node (after ``rclpy.init``).
    name : str, keyword-only
        Prefix of the one-line error message.
    args : sequence of str, optional, keyword-only
        Command-line arguments for ``rclpy.init``.
    until_done : bool, keyword-only
        Spin in 0.1 s slices until ``node.done`` instead of forever.
    after_spin : callable, optional, keyword-only
        Called with the node when spinning ends normally; its return value is the exit status.
    before_destroy : callable, optional, keyword-only
        Called with the node before it is destroyed, whatever happened (e.g. close a bag).
    """
    orphan = follow_launcher()
    if orphan:
        print(f'{name}: {orphan}', flush=True)
        return 1
    argv = list(sys.argv if args is None else args)
    autostart = '--autostart' in argv
    rclpy.init(args=[a for a in argv if a != '--autostart'])
    node: N | None = None
    code = 0
    try:
        node = factory()
        executor = make_executor()  # nodes/executor.py
        executor.add_node(node)
        if autostart and isinstance(
            node, LifecycleNode
        ):  # in its executor: it may add in-process nodes
            _autostart(node)
        spin_until(
            executor, (lambda: bool(getattr(node, 'done'))) if until_done else (lambda: False)
        )
        if after_spin is not None:
            code = after_spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except MicroPlatformError as exc:
        print(f'{name}: {exc}', flush=True)
        code = 2
    finally:
        # a SIGINT (launch's shutdown, Ctrl-C) may arrive while the node finishes or is being
        # destroyed: the cleanup still completes and the process exits with its own status, not
        # killed by the signal
        if node is not None:
            if before_destroy is not None:
                _uninterrupted(before_destroy, node)
            _uninterrupted(node.destroy_node)
        _uninterrupted(rclpy.try_shutdown)
    return code


def _autostart(node: LifecycleNode) -> None:
    """Configure, then activate; a failed configure keeps the node unconfigured (the process runs
    on)."""
    if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
        node.get_logger().error(
            'autostart: configure failed; staying unconfigured (fix the cause, then '
            f'"ros2 lifecycle set {node.get_fully_qualified_name()} configure")'
        )
        return
    node.trigger_activate()


def _uninterrupted(step: Callable[..., object], *args: object) -> None:
    """Run one cleanup step; a KeyboardInterrupt during it is the shutdown already under way, not
    an error (the process is exiting, so a step cut short leaks nothing that outlives it)."""
    try:
        step(*args)
    except KeyboardInterrupt:
        pass
