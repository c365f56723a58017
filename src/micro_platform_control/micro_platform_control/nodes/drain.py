"""Take every message still queued in a node's subscriptions, without an executor (shutdown of a
recorder).

A reliable publisher counts a message as delivered (``wait_for_all_acked``) once it is in the
subscriber's reader cache, not once a callback has run. When a process is stopped (SIGINT from
launch or Ctrl-C) its executor stops taking, and whatever the cache still holds would be lost with
the process. A node that must not lose messages (the recorder) takes them here, directly from each
subscription handle, and runs its own callback on each, until a whole round over the subscriptions
finds nothing.

The take works after rclpy's signal handler has shut the context down: the subscription and the DDS
reader behind it live until the node is destroyed.
"""

from __future__ import annotations

from typing import Iterable

from rclpy.subscription import Subscription

__all__ = ['drain_subscriptions']


def drain_subscriptions(subscriptions: Iterable[Subscription], *, max_rounds: int = 1000) -> int:
    """Run each subscription's callback on every message still queued for it; returns how many were
    taken.

    Parameters
    ----------
    subscriptions : iterable of Subscription
        The subscriptions to empty (callbacks with or without the message info, raw or not).
    max_rounds : int, keyword-only
        Upper bound on rounds over all subscriptions (a publisher that never stops would otherwise
        keep the drain going forever); each round takes every subscription until it is empty.

    Returns
    -------
    int
        Number of messages taken and handed to the callbacks.
    """
    subs = list(subscriptions)
    taken = 0
    for _ in range(max_rounds):
        in_round = 0
        for sub in subs:
            while True:
                with sub.handle:
                    got = sub.handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    break
                if sub._callback_type is Subscription.CallbackType.MessageOnly:
                    sub.callback(got[0])
                else:
                    sub.callback(*got)
                in_round += 1
        taken += in_round
        if in_round == 0:
            break
    return taken
