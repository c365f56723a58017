"""The simulated device and the inner loop in its own process, against the offline closed loop."""

from __future__ import annotations

import time

import numpy as np
import pytest

from micro_platform_control.analysis.steps import measure_steps, run_index
from micro_platform_control.control.closed_loop import simulate
from micro_platform_control.control.laws import design_laws
from micro_platform_control.control.runtime import RuntimeController
from micro_platform_control.errors import ControllerError
from micro_platform_control.experiments import paper_steps
from micro_platform_control.realtime.inner_loop import InnerLoop, run_periodic
from micro_platform_control.realtime.process import LoopProcess
from micro_platform_control.realtime.session import predicted_index, telemetry_as_run
from micro_platform_control.realtime.sim_io import SimulatedDevice
from micro_platform_control.realtime.timing import RealtimeSettings
from micro_platform_control.simulation import PlantSimulator

RATE = 1000.0
SCHEDULE = paper_steps(hold_s=0.05)


class ScriptedClock:
    def __init__(self) -> None:
        self.t = 5_000_000

    def now_ns(self) -> int:
        return self.t

    def sleep_until_ns(self, deadline_ns: int) -> None:
        self.t = max(self.t, deadline_ns)


def test_simulated_device_with_the_loop_in_time_equals_the_offline_loop_with_one_sample_of_delay():
    laws = design_laws(loop_rate_hz=RATE, names=('hinf_d1',))
    offline = simulate(
        SCHEDULE,
        controller=RuntimeController(laws, active='hinf_d1'),
        simulator=PlantSimulator(dt_s=1e-3),
        dt_s=1e-3,
        extra_delay_samples=1,
    )
    clock = ScriptedClock()
    t0 = clock.t + 1_000_000
    device = SimulatedDevice(PlantSimulator(dt_s=1e-3), clock, start_ns=t0 - 500_000)
    loop = InnerLoop(RuntimeController(laws, active='hinf_d1'), reference=SCHEDULE.initial_pose)
    loop.schedule_references([(int(round(c.t_s * RATE)) + 1, c.pose) for c in SCHEDULE.commands])
    poses, volts = [], []

    def read():
        clock.t += 300_000  # 0.3 ms of work per sample, always in time
        return device.read()

    def write(v):
        device.write(v)
        poses.append(loop.pose.copy())
        volts.append(v.copy())

    n = offline.outputs.shape[0]
    stats = run_periodic(
        loop,
        period_s=1e-3,
        read=read,
        write=write,
        should_stop=lambda: len(volts) >= n,
        clock=clock,
        start_ns=t0,
    )
    assert stats.deadline_misses == 0
    np.testing.assert_allclose(np.array(volts), offline.volts, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array(poses), offline.outputs, rtol=0, atol=1e-15)


def test_a_late_write_costs_the_simulated_device_one_more_sample():
    """A voltage written after the tick that follows its sample takes effect one tick later."""
    clock = ScriptedClock()
    device = SimulatedDevice(PlantSimulator(dt_s=1e-3), clock, start_ns=clock.t)
    clock.t += 100_000
    device.write(np.array([6.0, 6.0, 6.0]))  # during period 0: applied from tick 1
    clock.t += 1_000_000
    device.read()
    assert device.applied.tolist() == [5.0, 5.0, 5.0] and device.ticks == 1
    clock.t += 1_000_000
    device.read()
    assert device.applied.tolist() == [6.0, 6.0, 6.0] and device.ticks == 2


def _run_in_process(law: str, settings: RealtimeSettings | None):
    laws = design_laws(loop_rate_hz=RATE, names=(law,))
    lp = LoopProcess(
        laws=laws,
        active=law,
        rate_hz=RATE,
        device_factory='micro_platform_control.realtime.process:simulated_device',
        device_kwargs={'rate_hz': RATE},
        safe_voltage=5.0,
        settings=settings,
    )
    try:
        lp.start()
        lp.schedule_references([(int(round(c.t_s * RATE)) + 1, c.pose) for c in SCHEDULE.commands])
        n = int(round(SCHEDULE.duration_s * RATE))
        chunks = []
        while sum(c['stamp_ns'].size for c in chunks) < n and lp.alive:
            time.sleep(0.02)
            chunks.append(lp.drain())
        final = lp.stop()
        chunks.append(lp.drain())
    finally:
        lp.close()
    tel = {k: np.concatenate([c[k] for c in chunks])[:n] for k in chunks[0]}
    return tel, lp, final


def test_loop_process_runs_the_paper_steps_on_the_wall_clock_to_the_predicted_index():
    """Real process, real clock, SCHED_FIFO where permitted. Tolerance 15 %: a sample that runs
    late on this shared 2-core machine shifts the measured sample times (the stamps are the real
    read times), not the plant's (the device keeps its own grid); measured 0.4336 against 0.4333 at
    load 10.

    A run with more than 1 % of its samples late is a run the loop did not hold (it counts them:
    14 of 181 late gave 0.736 in one loaded CI run), not a wrong Index: up to three runs are made
    and the first that held is judged; the test fails if none did, with the late counts.
    """
    predicted = predicted_index('hinf_d1', rate_hz=RATE, schedule=SCHEDULE)
    attempts = []
    for _ in range(3):
        tel, lp, final = _run_in_process('hinf_d1', RealtimeSettings(fifo_priority=50))
        assert lp.error is None, lp.error
        timing = lp.timing()
        assert timing['samples'] >= tel['stamp_ns'].size
        assert final is not None and final['active'] == 'hinf_d1'
        attempts.append(timing)
        if timing['deadline_misses'] <= 0.01 * timing['samples']:
            break
    else:
        pytest.fail(f'the loop did not hold in any of 3 runs (machine loaded): {attempts}')
    index, note = run_index(measure_steps(telemetry_as_run(tel, label='rt', controller='hinf_d1')))
    assert index is not None, (note, timing, lp.notes)
    assert index == pytest.approx(predicted, rel=0.15), (timing, lp.notes)


def test_loop_process_reports_a_device_that_cannot_be_built():
    laws = design_laws(loop_rate_hz=RATE, names=('hinf_d1',))
    lp = LoopProcess(
        laws=laws,
        active='hinf_d1',
        rate_hz=RATE,
        device_factory='micro_platform_control.realtime.process:nope',
    )
    try:
        with pytest.raises(ControllerError, match='inner-loop process failed.*nope'):
            lp.start()
    finally:
        lp.close()
