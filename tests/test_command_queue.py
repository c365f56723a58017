"""PoseCommandQueue and EventThrottle as exact sequences (ROS-free)."""

from __future__ import annotations

import tracemalloc

import pytest

from micro_platform_control.command_queue import EventThrottle, PoseCommandQueue, QueueLimits
from micro_platform_control.errors import InvalidInputError


def test_orders_by_stamp_and_pops_the_latest_due() -> None:
    """Out-of-order stamps come out in stamp order; equal stamps in arrival order; pop returns the
    latest due."""
    q: PoseCommandQueue[str] = PoseCommandQueue()
    for name, stamp in [('c', 30), ('a', 10), ('b', 20), ('b2', 20)]:
        assert q.offer(name, stamp_ns=stamp, now_s=0.0) == ''
    assert q.pop_due(5) is None and len(q) == 4
    assert q.pop_due(20) == 'b2' and len(q) == 1
    assert q.pop_due(100) == 'c' and len(q) == 0


def test_rate_limit_is_a_token_bucket() -> None:
    """burst 3 at once, then rate 10/s: one more every 0.1 s."""
    q: PoseCommandQueue[int] = PoseCommandQueue(QueueLimits(rate_hz=10.0, burst=3))
    assert [q.offer(i, stamp_ns=i, now_s=0.0) for i in range(5)] == ['', '', '', 'rate', 'rate']
    assert q.offer(5, stamp_ns=5, now_s=0.05) == 'rate'
    assert q.offer(6, stamp_ns=6, now_s=0.101) == ''
    assert q.accepted == 4 and q.rejected == {'rate': 3, 'future': 0, 'full': 0}


def test_capacity_and_future_horizon() -> None:
    """Beyond capacity the new command is refused (the first keep their place); a stamp more than
    max_future_s after the newest sample is refused."""
    q: PoseCommandQueue[int] = PoseCommandQueue(QueueLimits(capacity=2, max_future_s=1.0))
    assert [q.offer(i, stamp_ns=10 + i, now_s=0.0) for i in range(3)] == ['', '', 'full']
    q.pop_due(0)  # newest sample time 0
    q.pop_due(12)
    assert q.offer(9, stamp_ns=12 + 10**9, now_s=0.0) == ''
    assert q.offer(9, stamp_ns=13 + 10**9, now_s=0.0) == 'future'
    assert q.rejected_total == 2


def test_flood_memory_is_bounded() -> None:
    """100 000 future-stamped offers: the queue holds capacity entries, memory stays under 2 MB."""
    q: PoseCommandQueue[tuple[float, float, float]] = PoseCommandQueue(
        QueueLimits(capacity=1000, rate_hz=1e9, burst=10**9)
    )
    tracemalloc.start()
    for i in range(100_000):
        q.offer((0.0, 0.0, 0.0), stamp_ns=10**12 + i, now_s=i * 1e-4)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert len(q) == 1000 and q.rejected['full'] == 99_000
    assert peak < 2e6, peak


@pytest.mark.parametrize(
    'kw, match',
    [
        (dict(capacity=0), 'capacity'),
        (dict(rate_hz=float('nan')), 'rate_hz'),
        (dict(burst=0), 'burst'),
        (dict(max_future_s=-1.0), 'max_future_s'),
    ],
)
def test_limits_validation(kw: dict, match: str) -> None:
    """Bad bounds are refused with the field named."""
    with pytest.raises(InvalidInputError, match=match):
        QueueLimits(**kw)


def test_event_throttle_exact_sequence() -> None:
    """Period 1 s: events at 0, 0.2, 0.5, 1.0, 1.1, 2.5 report at 0, 1.0, 2.5, folding 2 and 1."""
    th = EventThrottle(1.0)
    got = [(t, th.ready(t), th.folded) for t in (0.0, 0.2, 0.5, 1.0, 1.1, 2.5)]
    assert [(t, r) for t, r, _ in got] == [
        (0.0, True),
        (0.2, False),
        (0.5, False),
        (1.0, True),
        (1.1, False),
        (2.5, True),
    ]
    assert [f for _, r, f in got if r] == [0, 2, 1]
    with pytest.raises(InvalidInputError, match='throttle period'):
        EventThrottle(float('inf'))


def test_admit_then_push() -> None:
    """admit() takes the token and checks bounds without the item; push() never exceeds
    capacity."""
    q: PoseCommandQueue[int] = PoseCommandQueue(QueueLimits(capacity=1, rate_hz=1.0, burst=2))
    assert q.admit(stamp_ns=5, now_s=0.0) == ''
    q.push(1, stamp_ns=5)
    assert q.admit(stamp_ns=6, now_s=0.0) == 'full'
    q.push(2, stamp_ns=6)  # pushed without admit: still bounded
    assert len(q) == 1 and q.rejected['full'] == 2 and q.admit(stamp_ns=7, now_s=0.0) == 'rate'
