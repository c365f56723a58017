"""The ROS-free inner loop: exact sequences with an injected clock, and a starved real process."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from micro_platform_control.control.runtime import DiscreteLaw, RuntimeController
from micro_platform_control.errors import ControllerError, InvalidInputError
from micro_platform_control.kinematics import scales_from_pose
from micro_platform_control.realtime.inner_loop import (
    InnerLoop,
    OverrunSupervisor,
    SupervisorLimits,
    run_periodic,
)
from micro_platform_control.realtime.timing import (
    RealtimeSettings,
    TimingStats,
    apply_realtime_settings,
)

DT = 1e-3
PERIOD_NS = 1_000_000


def _integrator_controller() -> RuntimeController:
    """x+ = x + e (per axis), u = 10 x (volts about the 5 V bias): easy exact sequences."""
    law = DiscreteLaw(
        'int',
        a=np.eye(3),
        b=np.eye(3),
        c=10.0 * np.eye(3),
        d=np.zeros((3, 3)),
        dt_s=DT,
        antiwindup_gain=np.zeros((3, 3)),
    )
    return RuntimeController(
        {
            'int': law,
            'zero': DiscreteLaw(
                'zero', a=np.eye(3), b=np.zeros((3, 3)), c=np.eye(3), d=np.zeros((3, 3)), dt_s=DT
            ),
        },
        active='int',
    )


class ScriptedClock:
    """Time advances only by sleeping to a deadline or by the scripted work of each sample."""

    def __init__(self, start_ns: int = 0) -> None:
        self.t = start_ns
        self.wakes: list[int] = []

    def now_ns(self) -> int:
        return self.t

    def sleep_until_ns(self, deadline_ns: int) -> None:
        self.t = max(self.t, deadline_ns)
        self.wakes.append(self.t)


def test_step_is_kinematics_then_law_then_clamp():
    loop = InnerLoop(_integrator_controller(), reference=(0.1, 0.0, 0.0))
    scales = scales_from_pose([0.0, 0.0, 0.0])
    # e = 0.1 on x: u = 10 x with x = 0, 0.1, 0.2 -> volts 5, 6, 7 ... clamped at 10
    xs = [loop.step(scales)[0] for _ in range(8)]
    assert xs == pytest.approx([5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 10.0, 10.0], abs=1e-12)
    assert loop.pose == pytest.approx([0.0, 0.0, 0.0])


def test_bad_scales_hold_the_output_and_do_not_integrate():
    loop = InnerLoop(_integrator_controller(), reference=(0.1, 0.0, 0.0))
    ok = scales_from_pose([0.0, 0.0, 0.0])
    loop.step(ok)
    loop.step(ok)  # 6 V
    assert loop.step([np.nan, 0.0, 0.0])[0] == pytest.approx(6.0)
    assert loop.step([0.0, 0.0, 1.0])[0] == pytest.approx(6.0)  # |sin(alpha)| > 1
    assert loop.bad_scales == 2
    assert loop.step(ok)[0] == pytest.approx(7.0)  # the integrator did not run while held


def test_reference_and_switch_are_handed_over_at_the_next_sample():
    loop = InnerLoop(_integrator_controller(), reference=(0.0, 0.0, 0.0))
    scales = scales_from_pose([0.0, 0.0, 0.0])
    with pytest.raises(InvalidInputError, match='reference y is not finite'):
        loop.set_reference((0.0, float('nan'), 0.0))
    with pytest.raises(ControllerError, match='unknown control law'):
        loop.request_switch('nope')
    loop.set_reference((0.1, 0.0, 0.0))
    assert loop.step(scales)[0] == pytest.approx(5.0)
    assert loop.step(scales)[0] == pytest.approx(6.0)
    loop.request_switch('zero')
    assert loop.controller.active == 'int'  # not before the next sample
    assert loop.step(scales)[0] == pytest.approx(
        6.0
    )  # bumpless: the new law starts at the last output
    assert loop.controller.active == 'zero'


def test_supervisor_latches_on_consecutive_misses_and_on_the_rate():
    sup = OverrunSupervisor(
        SupervisorLimits(max_consecutive_misses=3, max_miss_rate=0.25, rate_window=8)
    )
    assert [sup.record(m) is not None for m in (True, True, False, True, True)] == [False] * 5
    assert sup.record(True) is not None and 'in a row' in sup.fault
    sup.reset()
    # 3 of 8 missed (> 25 %), never 3 in a row: trips when the window is full
    pattern = [True, False, True, False, False, True, False, False]
    results = [sup.record(m) is not None for m in pattern]
    assert results == [False] * 7 + [True] and 'of the last 8' in sup.fault
    with pytest.raises(InvalidInputError):
        SupervisorLimits(max_miss_rate=1.5)


def test_periodic_loop_exact_timing_misses_skips_and_fault_ramp():
    """Scripted work per sample (ms): 0.2; 1.3 (late 0.3: a miss); 2.6 (late 1.6: a miss, and the
    next sample's deadline has passed too: skipped, a miss); 0.05 (starts 0.9 late, ends in time);
    then four 1.2 ms samples, each late: with the skip that is 4 misses in a row only from sample 5
    on (the in-time sample 4 broke the run), so the fault (limit 4) latches at sample 8, after
    which the output ramps to 0 V by 2 V per sample."""
    clock = ScriptedClock(start_ns=10_000_000)
    loop = InnerLoop(
        _integrator_controller(),
        reference=(0.0, 0.0, 0.0),
        safe_voltage=0.0,
        slew_v_per_s=2000.0,
        limits=SupervisorLimits(max_consecutive_misses=4, max_miss_rate=0.9, rate_window=100),
    )
    work_us = iter([200, 1300, 2600, 50, 1200, 1200, 1200, 1200, 100, 100, 100])
    scales = scales_from_pose([0.0, 0.0, 0.0])
    written: list[float] = []

    def read():
        clock.t += next(work_us) * 1000
        return scales

    stats = run_periodic(
        loop,
        period_s=DT,
        read=read,
        write=lambda v: written.append(float(v[0])),
        should_stop=lambda: len(written) >= 11,
        clock=clock,
    )
    t0 = 11_000_000
    assert [w - t0 for w in clock.wakes] == [
        0,
        1_000_000,
        2_300_000,
        4_900_000,
        5_000_000,
        6_200_000,
        7_400_000,
        8_600_000,
        9_800_000,
        10_000_000,
        11_000_000,
    ]
    assert stats.samples == 11
    assert stats.skipped_samples == 1
    assert stats.deadline_misses == 7  # samples 1, 2, skipped 3, 5, 6, 7, 8
    assert loop.fault is not None and '4 deadline misses in a row' in loop.fault
    assert written == pytest.approx([5.0] * 8 + [3.0, 1.0, 0.0])
    assert stats.jitter_values_ns().tolist() == [
        0,
        300_000,
        1_600_000,
        -900_000,
        200_000,
        200_000,
        200_000,
        200_000,
        -800_000,
        0,
    ]
    assert stats.as_dict()['deadline_misses'] == 7


def test_jitter_p99_and_ring_buffer():
    stats = TimingStats(PERIOD_NS, capacity=4)
    for t in (0, 1_000_000, 2_000_100, 3_000_000, 4_000_000, 5_000_500):
        stats.on_wake(t)
    # periods 1.0, 1.0001, 0.9999, 1.0, 1.0005 ms: jitters 0, 100, -100, 0, 500 ns; the ring keeps
    # the last 4
    assert stats.jitter_values_ns().tolist() == [100, -100, 0, 500]
    assert stats.jitter_p99_s() == pytest.approx(np.percentile([100, 100, 0, 500], 99) * 1e-9)


def test_realtime_settings_report_what_happened():
    notes = apply_realtime_settings(RealtimeSettings(cpus=(0,)))
    assert len(notes) == 1 and notes[0].startswith('CPU affinity [0]')
    with pytest.raises(InvalidInputError, match='fifo_priority'):
        RealtimeSettings(fifo_priority=120)


STARVED = textwrap.dedent('''
    import json, time
    import numpy as np
    from micro_platform_control.control.laws import design_laws
    from micro_platform_control.control.runtime import RuntimeController
    from micro_platform_control.kinematics import scales_from_pose
    from micro_platform_control.realtime.inner_loop import InnerLoop, SupervisorLimits, run_periodic
    laws = design_laws(loop_rate_hz=1000.0, names=('hinf_d1',))
    loop = InnerLoop(RuntimeController(laws, active='hinf_d1'), safe_voltage=0.0, slew_v_per_s=1000.0,
                     limits=SupervisorLimits(max_consecutive_misses=5))
    scales = scales_from_pose([0.0, 0.0, 0.0])
    state = {'n': 0, 'fault_at': None, 'last': None}
    def read():
        t = time.perf_counter()
        if state['n'] >= 200:        # starve the loop: 1.5 ms of work in a 1 ms period
            while time.perf_counter() - t < 1.5e-3:
                pass
        return scales
    def write(v):
        state['n'] += 1
        state['last'] = v.tolist()
        if loop.fault and state['fault_at'] is None:
            state['fault_at'] = state['n']
    stats = run_periodic(loop, period_s=1e-3, read=read, write=write,
                         should_stop=lambda: state['fault_at'] is not None and state['n'] > state['fault_at'] + 20)
    print(json.dumps({'fault': loop.fault, 'fault_at': state['fault_at'], 'last': state['last'],
                      'stats': stats.as_dict()}))
''')  # noqa: E501


def test_starved_loop_trips_the_overrun_fault_and_ends_at_the_safe_voltage():
    """A real process on the wall clock: after 200 good samples every sample takes 1.5 ms of a 1 ms
    period."""
    out = subprocess.run(
        [sys.executable, '-c', STARVED], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result['fault'] is not None and 'OVERRUN' in result['fault']
    # the starvation begins after 200 samples; 4 more samples (each a miss, plus skips) latch it
    assert result['fault_at'] <= 210
    # 5 V bias -> 0 V at 1 V per sample takes 5 samples; 20 samples were written after the fault
    assert result['last'] == [0.0, 0.0, 0.0]
    assert result['stats']['deadline_misses'] >= 5


def test_scheduled_references_follow_the_time_grid_across_skipped_samples():
    """A sample lost to an overrun still counts: a reference scheduled for sample 5 takes effect at
    the sample due at t0 + 4 T, also when sample 2 ran so late that sample 3 was skipped
    (deadlines: sample k is due at t0 + (k - 1) T and must end by t0 + k T)."""
    clock = ScriptedClock(start_ns=0)
    loop = InnerLoop(
        _integrator_controller(),
        reference=(0.0, 0.0, 0.0),
        limits=SupervisorLimits(max_consecutive_misses=5),
    )
    loop.schedule_references([(5, (0.1, 0.0, 0.0))])
    work_us = iter([100, 2500, 100, 100, 100])
    scales = scales_from_pose([0.0, 0.0, 0.0])
    refs: list[tuple[int, float]] = []

    def read():
        clock.t += next(work_us) * 1000
        return scales

    def write(_v):
        refs.append((clock.wakes[-1] - 1_000_000, loop.reference[0]))

    run_periodic(
        loop, period_s=DT, read=read, write=write, should_stop=lambda: len(refs) >= 4, clock=clock
    )
    # (times from t0) sample 1 at 0; sample 2 at 1 ms ends at 3.5 ms, past sample 3's deadline (3
    # ms): skipped; sample 4 (due 3 ms) starts late at 3.5 ms; sample 5 at 4 ms takes the scheduled
    # reference
    due = [t for t, _ in refs]
    assert [r for _, r in refs] == [0.0, 0.0, 0.0, 0.1]
    assert due[-1] == 4_000_000  # the sample due at t0 + 4 T is sample 5


def test_reference_queue_is_bounded_and_ordered_by_sample() -> None:
    """The loop's reference queue holds at most ``max_scheduled`` commands (a batch that does not
    fit is refused whole, naming the numbers), keeps them ordered by sample whatever the arrival
    order, and of two commands for one sample applies the one scheduled last."""
    loop = InnerLoop(_integrator_controller(), max_scheduled=3)
    loop.schedule_references([(3, (0.3, 0.0, 0.0)), (2, (0.2, 0.0, 0.0))])
    with pytest.raises(
        InvalidInputError, match='reference queue full: 2 of 3 scheduled, 2 more refused'
    ):
        loop.schedule_references([(4, (0.4, 0.0, 0.0)), (5, (0.5, 0.0, 0.0))])
    loop.schedule_references([(2, (0.25, 0.0, 0.0))])
    with pytest.raises(InvalidInputError, match='reference queue full'):
        loop.schedule_references([(9, (0.9, 0.0, 0.0))])
    seen = []
    for _ in range(4):
        loop.step([0.0, 0.0, 0.0])
        seen.append(loop.reference[0])
    assert seen == [0.0, 0.25, 0.3, 0.3]
    loop.schedule_references([(9, (0.9, 0.0, 0.0))] * 3)  # drained: room again
    with pytest.raises(InvalidInputError, match='max_scheduled must be >= 1'):
        InnerLoop(_integrator_controller(), max_scheduled=0)
