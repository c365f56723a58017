"""A pose_cmd flood (10 000 per second, stamped in the future) against the real-time graph, as real
processes.

Asserted: the flood reaches the controller (more than 1000 commands taken), its queue stays at most
4096 and its memory grows by less than 20 MB. Measured and printed, not asserted: the samples the
simulator offered that the controller left unanswered, the longest run of them, per half second,
against the same window under the same publisher's CPU load without a flood (the publisher on a
topic nobody reads). On this shared 2-core machine those numbers vary from run to run by an order
of magnitude (load average 12-21 during development), so "no gap of more than two periods" is
reported, not promised (docs/security.md).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from micro_platform_interfaces.msg import VoltageCommand
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from graph_helpers import Collected, Probe, children_of, start_graph, test_domain_id
from micro_platform_bringup.graph import sim_graph
from micro_platform_control.nodes.conversions import CONTROL_QOS, DIAGNOSTICS_QOS, stamp_to_ns

pytestmark = pytest.mark.graph

RATE_HZ = 200.0
FLOOD_HZ = 10_000.0
FLOOD_S = 6.0
HERE = Path(__file__).resolve().parent


def _rss_kib(pid: int) -> int:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    raise AssertionError(f'no VmRSS for pid {pid}')


@dataclass
class _FloodRun:
    """Two windows of ``FLOOD_S`` (``clock`` ns): the flood publisher on a topic nobody reads (its
    CPU load alone: what this shared machine does to the loop anyway), then the flood on
    pose_cmd; the publisher's ``SENT n rate`` line and the RSS (KiB) of ``pids`` around the
    flood."""

    baseline_ns: tuple[int, int]
    flood_ns: tuple[int, int]
    sent: list[str]
    rss_before: list[int]
    rss_after: list[int]


def _baseline_then_flood(
    probe: Probe, domain: int, pids: list[int], *, clock: Callable[[], int]
) -> _FloodRun:
    env = {
        **os.environ,
        'ROS_DOMAIN_ID': str(domain),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
    }

    def window(*topic: str) -> tuple[subprocess.Popen, tuple[int, int]]:
        proc = subprocess.Popen(
            [sys.executable, str(HERE / 'pose_cmd_flood.py'), str(FLOOD_HZ), str(FLOOD_S), *topic],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert proc.stdout is not None and proc.stdout.readline().strip() == 'FLOODING'
            start = clock()
            probe.spin(FLOOD_S)
            return proc, (start, clock())
        except BaseException:
            proc.kill()
            raise

    hog, baseline = window('flood_sink')
    hog.wait(timeout=30)
    rss_before = [_rss_kib(p) for p in pids]
    flood, flooded = window()
    try:
        assert flood.stdout is not None
        sent = flood.stdout.readline().split()
        flood.wait(timeout=30)
    finally:
        if flood.poll() is None:
            flood.kill()
    return _FloodRun(baseline, flooded, sent, rss_before, [_rss_kib(p) for p in pids])


def _unanswered(
    offered: list[int], answered: set[int], t0_ns: int, t1_ns: int
) -> tuple[int, int, int]:
    """(unanswered samples, longest run of consecutive unanswered samples the simulator offered one
    period apart, samples offered) in the window [t0, t1]."""
    window = [s for s in offered if t0_ns <= s <= t1_ns]
    period_ns = 1e9 / RATE_HZ
    worst_run = run = 0
    for prev, s in zip(window, window[1:]):
        if s not in answered and s - prev <= 1.5 * period_ns:
            run += 1
            worst_run = max(worst_run, run)
        else:
            run = 0
    return sum(1 for s in window if s not in answered), worst_run, len(window)


def test_pose_cmd_flood_keeps_the_loop_and_memory_bounded(tmp_path: Path) -> None:
    domain, lock = test_domain_id()
    specs = sim_graph(
        controller='h2',
        clock_mode='realtime',
        rate_hz=RATE_HZ,
        include=('plant_simulator', 'kinematics', 'fine_controller'),
        extra_params={'plant_simulator': {'duration_s': 0.0}},
    )
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path)
    try:
        with Probe(domain) as probe:
            scales = probe.collect(JointState, 'scales', CONTROL_QOS)
            volts = probe.collect(VoltageCommand, 'fine/voltage_cmd', CONTROL_QOS)
            diag = probe.collect(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
            probe.wait_for(
                lambda: len(volts) > 200, timeout_s=60.0, what='the loop running (200 commands)'
            )
            pid = graph.procs['fine_controller'].pid
            probe.spin(1.0)
            run = _baseline_then_flood(probe, domain, [pid], clock=time.time_ns)
            (base_start_ns, base_end_ns), (t_start_ns, t_end_ns) = run.baseline_ns, run.flood_ns
            sent, (rss_before,), (rss_after,) = run.sent, run.rss_before, run.rss_after
            probe.spin(1.5)  # the controller's periodic diagnostics (1 s) after the flood

            def controller_status() -> dict[str, str]:
                for m in reversed(diag.messages):
                    for st in m.status:
                        if st.name == '/platform/fine_controller':
                            return {kv.key: kv.value for kv in st.values}
                return {}

            status = controller_status()
    finally:
        graph.stop()
        lock.close()
    assert sent[0] == 'SENT', sent
    n_sent, rate_sent = int(sent[1]), float(sent[2])
    answered = {stamp_to_ns(m.header.stamp) for m in volts.messages}
    all_offered = sorted(stamp_to_ns(m.header.stamp) for m in scales.messages)
    base_missed, base_run, base_offered = _unanswered(
        all_offered, answered, base_start_ns, base_end_ns
    )
    missed, worst_run, offered = _unanswered(all_offered, answered, t_start_ns, t_end_ns)
    report = (
        f'flood {n_sent} pose_cmd at {rate_sent:.0f}/s; {offered} samples offered, {missed} '
        'unanswered, '
        f'longest unanswered run {worst_run} (same CPU load, no flood: {base_missed} unanswered, '
        'longest run '
        f'{base_run}); '
        f'controller RSS {rss_before} -> {rss_after} KiB; '
        f'queued {status.get("pose_cmd_queued")}, rejected rate/full/future '
        f'{status.get("pose_cmd_rejected_rate")}/{status.get("pose_cmd_rejected_full")}/'
        f'{status.get("pose_cmd_rejected_future")}, taken {status.get("pose_cmd_accepted")} + '
        f'{status.get("pose_cmd_rejected")} rejected'
    )
    lost_at = [
        (st - t_start_ns) * 1e-9
        for st in all_offered
        if t_start_ns <= st <= t_end_ns and st not in answered
    ]
    histogram = {
        f'{b * 0.5:.1f}': sum(1 for t in lost_at if b * 0.5 <= t < (b + 1) * 0.5)
        for b in range(int(FLOOD_S / 0.5) + 1)
    }
    report += f'; unanswered per 0.5 s of the flood: {histogram}'
    assert rate_sent > 2000, report  # the flood really was a flood on this machine
    assert offered > 0.25 * FLOOD_S * RATE_HZ, (
        report
    )  # the simulator ran (a quarter of its rate at least)
    late_missed, late_run, late_offered = _unanswered(
        all_offered, answered, t_start_ns + 1_000_000_000, t_end_ns
    )
    report += (
        f'; after the first second: {late_missed} of {late_offered} unanswered, longest '
        f'run {late_run}'
    )
    print(report)
    assert int(status['pose_cmd_queued']) <= 4096, report
    assert int(status['pose_cmd_accepted']) + int(status['pose_cmd_rejected']) > 1000, (
        report
    )  # it hit the node
    assert rss_after - rss_before < 20_000, (
        report
    )  # KiB: bounded (an unbounded queue grew ~5 MB in 40 s)


# --------------------------------------------------------------------------------------------- rea
RT_RATE_HZ = 1000.0


def _timing_at(timing: Collected, t_ns: int) -> dict[str, float]:
    """The loop's own timing record (``realtime/timing``, published every second) received last
    before ``t_ns``."""
    from micro_platform_control.nodes.inner_loop_host import TIMING_FIELDS

    before = [m for m, t in zip(timing.messages, timing.times) if t * 1e9 <= t_ns]
    assert before, f'no realtime/timing message before {t_ns}'
    return dict(zip(TIMING_FIELDS, before[-1].data))


def test_pose_cmd_flood_leaves_the_realtime_inner_loop_on_its_rate(tmp_path: Path) -> None:
    """The real-time graph (the inner loop hosted by the simulator, SCHED_FIFO) under 10 000
    pose_cmd per second.

    The loop is a separate process from the DDS-facing node that takes the flood (fine_controller
    in the simulator's process), so the flood may cost that node CPU but not the loop its rate.
    Measured from the loop's own timing record (``realtime/timing``: samples, deadline misses,
    skipped samples, largest lateness), over the flood and over a window of the same length under
    the same publisher's CPU load without the flood. "No gap of more than two periods" is "no
    skipped sample": a sample that ends within its period keeps the next wake-up within two periods
    of its own (``realtime.timing``); a skipped one does not. This VM skips samples without any
    flood (hypervisor stalls), so the flood window is held to the baseline's count. Memory: RSS of
    the node's process and of the loop's process before and after the flood.
    """
    domain, lock = test_domain_id()
    specs = sim_graph(
        controller='hinf_d1',
        clock_mode='realtime',
        rate_hz=RT_RATE_HZ,
        include=('plant_simulator',),
        inner_loop=True,
        fifo_priority=50,
        extra_params={'plant_simulator': {'duration_s': 0.0}},
    )
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path)
    try:
        with Probe(domain) as probe:
            timing = probe.collect(Float64MultiArray, 'realtime/timing', CONTROL_QOS)
            probe.wait_for(
                lambda: len(timing) >= 2,
                timeout_s=90.0,
                what='the inner loop running (timing twice)',
            )
            node_pid = graph.procs['plant_simulator'].pid
            loop_pids = [
                p
                for p in children_of(node_pid)
                if b'micro_platform_control.realtime.process'
                in Path(f'/proc/{p}/cmdline').read_bytes()
            ]
            assert len(loop_pids) == 1, loop_pids
            run = _baseline_then_flood(
                probe, domain, [node_pid, *loop_pids], clock=time.monotonic_ns
            )
            sent, rss_before, rss_after = run.sent, run.rss_before, run.rss_after
            probe.spin(2.5)  # the timing records that close both windows (published each second)
            windows = {}
            for name, (t0, t1) in {'baseline': run.baseline_ns, 'flood': run.flood_ns}.items():
                a = _timing_at(timing, t0)
                b = _timing_at(timing, t1 + 1_100_000_000)
                windows[name] = {
                    k: b[k] - a[k] for k in ('samples', 'deadline_misses', 'skipped_samples')
                }
                windows[name]['span_s'] = (t1 - t0) * 1e-9
            final = _timing_at(timing, time.monotonic_ns())
    finally:
        graph.stop()
        lock.close()
    assert sent[0] == 'SENT', sent
    report = (
        f'flood {sent[1]} pose_cmd at {float(sent[2]):.0f}/s; loop over the flood '
        f'{windows["flood"]}, '
        f'same CPU load without the flood {windows["baseline"]}; max late over the run '
        f'{final["max_late_s"] * 1e3:.2f} ms; RSS node/loop {rss_before} -> {rss_after} KiB'
    )
    print(report)
    assert float(sent[2]) > 2000, report  # the flood really was a flood on this machine
    fl = windows['flood']
    # the loop kept its rate: every sample of the window ran (rate within 1 %; the windows are
    # bounded by the 1 s timing records, so the span is the window +- 1 s)
    assert fl['samples'] >= 0.99 * RT_RATE_HZ * (FLOOD_S - 1.0), report
    # no gap of more than two periods that the flood caused: this VM's hypervisor stalls skip
    # samples of a SCHED_FIFO loop without any flood (0-13 per 6 s in the baseline window here; the
    # bare loop of bench_realtime.py sees the same), so the flood window may not skip more than the
    # machine does alone
    assert fl['skipped_samples'] <= max(3, 2 * windows['baseline']['skipped_samples']), report
    for before, after in zip(rss_before, rss_after):
        assert after - before < 20_000, report  # KiB
