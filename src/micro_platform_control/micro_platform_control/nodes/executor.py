"""The executor every node process spins, driven by ``spin_once`` slices: the
SingleThreadedExecutor, or rclpy's EventsExecutor on request
(``MICRO_PLATFORM_EVENTS_EXECUTOR=1``).

Why this executor: rclpy's SingleThreadedExecutor rebuilds a wait set of every entity of the node
(the subscriptions, timers, the parameter and type-description services) in Python on every
callback; in a lockstep run each sample passes through three such callbacks in three processes
(plus the ``/clock`` callbacks of the nodes on simulated time), and that bookkeeping, not the
middleware, was most of the cost of a sample. The EventsExecutor (``rclpy.experimental``, in rclpy
since Jazzy) is the C++ event queue: the middleware posts an event per message or timer expiry and
the executor calls the Python callback directly (an rclpy without it, such as Jazzy's 7.1.3,
gets the SingleThreadedExecutor: the same behaviour, slower lockstep). The bare relay ring of
``bench/bench_lockstep.py`` runs several times faster with it (docs/benchmarks.md).

How it is driven: always by ``spin_once(timeout_sec=...)`` slices, never by ``spin()``. In the
rclpy build we use, ``EventsExecutor.spin()`` can stop the process's DDS reader threads: a node
spinning that way stops receiving (reliable writers then block on it). ``spin_once`` with a timeout
does not show that, and the slices are also where the runner checks ``rclpy.ok()`` and a node's
``done``.
"""

from __future__ import annotations

import os
from typing import Callable

import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.executors import Executor, SingleThreadedExecutor

__all__ = ['EVENTS_EXECUTOR_ENV', 'make_executor', 'spin_until', 'SPIN_SLICE_S']

#: Longest wait of one ``spin_once`` slice (s): how quickly shutdown and ``done`` are noticed when
#: idle.
SPIN_SLICE_S = 0.1


#: Environment variable that selects the EventsExecutor (``1``); the default is the
#: SingleThreadedExecutor.
EVENTS_EXECUTOR_ENV = 'MICRO_PLATFORM_EVENTS_EXECUTOR'


def make_executor() -> Executor:
    """A new executor on the default context: the SingleThreadedExecutor, or the EventsExecutor
    when ``MICRO_PLATFORM_EVENTS_EXECUTOR=1`` and this rclpy has ``rclpy.experimental`` (early
    Jazzy patch releases, e.g. 7.1.3, do not).

    The EventsExecutor is opt-in: in full-suite runs it left the recorder and a probe without
    messages now and then (a lockstep bag with 213 of 460 poses), the same kind of delivery stall
    as its ``spin()`` (module docstring).
    """
    if os.environ.get(EVENTS_EXECUTOR_ENV, '') == '1':
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            return SingleThreadedExecutor()
        return EventsExecutor()
    return SingleThreadedExecutor()


def spin_until(executor: Executor, stop: Callable[[], bool] = lambda: False) -> None:
    """Run callbacks until rclpy shuts down (Ctrl-C, SIGTERM, external shutdown) or ``stop()`` is
    true."""
    while rclpy.ok() and not stop():
        try:
            executor.spin_once(timeout_sec=SPIN_SLICE_S)
        except _rclpy.RCLError:
            if rclpy.ok():
                raise
            # SIGINT shut the context down between the check and the wait: an external shutdown
            break
