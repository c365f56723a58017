"""Soak: the real-time inner loop through the bridge and the device emulator for ``--minutes``.

What runs (the same pieces as ``bench_realtime.py --path emulator``): the inner loop in its own
process (:class:`micro_platform_control.realtime.process.LoopProcess`, SCHED_FIFO where permitted)
with the bridge's device path inside it (``micro_platform_hw.inner_loop_device``: BridgeCore,
safety supervisor, authenticated link over UDP), ``device_emulator --stepping wall`` as the
board (SCHED_FIFO 5 below the loop), and this process as the host that drains the loop's
telemetry ring every 50 ms and discards it (the part of the hardware_bridge node that publishes
it). The paper's steps repeat for the whole run (``bench_realtime.cycled_schedule``). Beside it,
for the same time, the bare SCHED_FIFO loop of ``bench_realtime.py`` (no work) as the machine's
baseline.

Reported: samples, deadline misses, skipped samples, jitter p99, max lateness; faults (the loop's
latches, each counted with its time and cleared so that the soak goes on; the bridge
supervisor's state and faults, missed device replies, grid slips); the resident
memory (VmRSS) of the host, the loop process and the emulator, sampled every second, and its
slope by least squares (MB per minute) over the whole run and over its second half (allocators
and the emulator's bounded trace fill up first); the bare loop's misses and jitter p99.

    nice -n 0 .venv/bin/python bench/soak_realtime.py --minutes 10

A progress bar goes to stderr; ``--json`` prints the result as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_realtime import (  # noqa: E402
    REALTIME_DESIGN,
    cycled_schedule,
    device_arguments,
    start_baseline,
    start_device,
)
from micro_platform_control.control.laws import design_laws  # noqa: E402
from micro_platform_control.realtime.process import LoopProcess  # noqa: E402
from micro_platform_control.realtime.timing import RealtimeSettings  # noqa: E402


def rss_mb(pid: int | None) -> float:
    """VmRSS of ``pid`` (MB), NaN if it is gone."""
    if pid is None:
        return float('nan')
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float('nan')


def slope_mb_per_min(t_s: np.ndarray, mb: np.ndarray) -> float | None:
    """Least-squares slope of ``mb`` over ``t_s`` in MB per minute (None with < 3 samples)."""
    ok = np.isfinite(mb)
    if np.count_nonzero(ok) < 3:
        return None
    return float(np.polyfit(t_s[ok] / 60.0, mb[ok], 1)[0])


def progress(done_s: float, total_s: float, text: str) -> None:
    """One line of progress on stderr, overwritten in place."""
    width = 30
    filled = int(width * min(1.0, done_s / total_s))
    bar = '#' * filled + '.' * (width - filled)
    sys.stderr.write(f'\r[{bar}] {done_s:5.0f}/{total_s:.0f} s {text}   ')
    sys.stderr.flush()


def soak(args: argparse.Namespace) -> dict:
    """Run the soak (module docstring) and return its figures."""
    rate = args.rate_hz
    seconds = args.minutes * 60.0
    laws = design_laws(loop_rate_hz=rate, names=(args.law,), **REALTIME_DESIGN)
    emulator, factory, kwargs = start_device(args, rate, seconds)
    lp = LoopProcess(
        laws=laws,
        active=args.law,
        rate_hz=rate,
        device_factory=factory,
        device_kwargs=kwargs,
        safe_voltage=args.safe_volts,
        settings=RealtimeSettings(fifo_priority=args.fifo_priority or None),
        start_delay_s=0.5,
        telemetry_capacity=int(rate * 5),
        align_to_device_grid=not args.no_grid_align,
    )
    cmds, _ = cycled_schedule(seconds)
    pids = {'host': None, 'loop': None, 'emulator': None}
    t_mem: list[float] = []
    mem: dict[str, list[float]] = {k: [] for k in pids}
    samples = 0
    faults: list[tuple[float, str]] = []
    try:
        lp.start(timeout_s=120)
        pids = {
            'host': None,
            'loop': lp.pid,
            'emulator': None if emulator is None else emulator.proc.pid,
        }
        pids['host'] = os.getpid()
        lp.schedule_references([(int(round(t * rate)) + 1, pose) for t, pose in cmds])
        baseline = start_baseline(args, rate, seconds)
        t0 = time.monotonic()
        next_mem = t0
        while (now := time.monotonic()) < t0 + seconds + 0.6 and lp.alive:
            time.sleep(0.05)
            samples += int(lp.drain()['stamp_ns'].size)
            lp.poll_events()
            if lp.fault is not None:  # counted, then cleared: the soak goes on
                faults.append((round(now - t0, 3), lp.fault))
                lp.reset_fault()
            if now >= next_mem:
                next_mem += 1.0
                t_mem.append(now - t0)
                for name, pid in pids.items():
                    mem[name].append(rss_mb(pid))
                timing = lp.timing()
                progress(
                    now - t0,
                    seconds,
                    f"misses {timing['deadline_misses']}  faults {len(faults)}  "
                    f"RSS loop {mem['loop'][-1]:.1f} MB",
                )
        sys.stderr.write('\n')
        final = lp.stop()
        samples += int(lp.drain()['stamp_ns'].size)
        base_out, _ = baseline.communicate(timeout=120)
    finally:
        lp.close()
        if emulator is not None:
            emulator.stop()
    t = np.asarray(t_mem)
    half = t >= t[-1] / 2 if t.size else t
    memory = {}
    for name, values in mem.items():
        v = np.asarray(values)
        memory[name] = {
            'rss_start_mb': float(v[0]) if v.size else None,
            'rss_end_mb': float(v[-1]) if v.size else None,
            'slope_mb_per_min': slope_mb_per_min(t, v),
            'slope_second_half_mb_per_min': slope_mb_per_min(t[half], v[half]),
        }
    return {
        'law': args.law,
        'path': args.path,
        'rate_hz': rate,
        'minutes': args.minutes,
        'telemetry_rows': samples,
        'timing': lp.timing(),
        'faults': faults + ([(round(seconds, 3), lp.fault)] if lp.fault else []),
        'error': lp.error,
        'device': (final or {}).get('device'),
        'notes': lp.notes,
        'memory': memory,
        'baseline_bare_loop': json.loads(base_out.strip().splitlines()[-1])
        if base_out.strip()
        else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    device_arguments(parser)
    parser.set_defaults(path='emulator')
    parser.add_argument('--minutes', type=float, default=10.0, help='length of the soak')
    parser.add_argument('--law', default='hinf_d1', help='the active law (default hinf_d1)')
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args()
    if not args.minutes > 0:
        parser.error(f'--minutes must be > 0, got {args.minutes}')
    r = soak(args)
    t, b, d = r['timing'], r['baseline_bare_loop'] or {}, r['device'] or {}
    print(
        f"soak {r['minutes']:g} min, {r['law']} through {r['path']} at {r['rate_hz']:g} Hz: "
        f"{t['samples']} samples, {t['deadline_misses']} misses, jitter p99 "
        f"{t['period_jitter_p99_s'] * 1e6:.0f} us, max late {t['max_late_s'] * 1e3:.2f} ms; "
        f"loop faults {len(r['faults'])} {r['faults'][:3]}, "
        f"bridge {d.get('state')} / {d.get('faults')}, "
        f"missed replies {d.get('missed_replies')}, grid slips {d.get('grid_slips')}"
    )
    for name, m in r['memory'].items():
        print(
            f"  RSS {name:>8}: {m['rss_start_mb']:.1f} -> {m['rss_end_mb']:.1f} MB, slope "
            f"{m['slope_mb_per_min']:+.3f} MB/min "
            f"(second half {m['slope_second_half_mb_per_min']:+.3f})"
        )
    print(
        f"  bare loop: {b.get('deadline_misses')} misses of {b.get('samples')}, jitter p99 "
        f"{b.get('period_jitter_p99_s', 0) * 1e6:.0f} us"
    )
    if args.json:
        print(json.dumps(r))


if __name__ == '__main__':
    main()
