"""Real time on the wall clock: the inner loop (its own process) through a device, beside CPU hogs.

For each law: the paper's steps (1 um x, 1 um y, 0.002 deg alpha), repeated for ``--seconds`` (each
cycle starts back at the nominal pose), through
:class:`micro_platform_control.realtime.process.LoopProcess` against

* ``--path sim``: the simulated device (:mod:`micro_platform_control.realtime.sim_io`), or
* ``--path emulator``: the bridge's device path (:mod:`micro_platform_hw.inner_loop_device`:
  BridgeCore, safety supervisor, link driver over UDP) and ``device_emulator --stepping wall`` as a
  separate process.

Reported per law: the Index of the first cycle's steps (measured by the bag analysis from the
recorded telemetry) against the offline prediction for the same law and delay
(``closed_loop.simulate`` with the law's design delay of one sample), their ratio; deadline misses
over the run, period jitter p99 and max lateness. Baseline, run at the same time in its own
process: a bare Python 1 kHz loop on absolute deadlines with the same scheduling (SCHED_FIFO where
permitted), doing nothing; its misses and jitter p99.

    nice -n 10 .venv/bin/python bench/bench_realtime.py --path emulator --seconds 60 --hogs 2

The hogs are ``python -c 'while 1: pass'`` processes, started once the loop runs (so that the
emulator and the loop process start in reasonable time on a loaded machine) and killed after each
law.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from micro_platform_control.analysis.steps import measure_steps, run_index  # noqa: E402
from micro_platform_control.control.defaults import REALTIME_FF_SLEW_V_PER_S  # noqa: E402
from micro_platform_control.control.laws import design_laws  # noqa: E402
from micro_platform_control.experiments import paper_steps  # noqa: E402
from micro_platform_control.realtime.process import LoopProcess  # noqa: E402
from micro_platform_control.realtime.session import predicted_index, telemetry_as_run  # noqa: E402
from micro_platform_control.realtime.timing import RealtimeSettings  # noqa: E402
from micro_platform_hw.emulator import EmulatorConfig  # noqa: E402

#: The design options of real time (as ``micro-platform run --clock realtime`` sets them): one
#: sample of computation delay, the fast law's steps inside the bridge's slew limit.
REALTIME_DESIGN = {'ff_delay_samples': 1, 'ff_slew_v_per_s': REALTIME_FF_SLEW_V_PER_S}

BASELINE = textwrap.dedent('''
    import json, os, sys, time
    import numpy as np
    from micro_platform_control.realtime.timing import MonotonicClock, RealtimeSettings, TimingStats, apply_realtime_settings
    rate, seconds, prio = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
    notes = apply_realtime_settings(RealtimeSettings(fifo_priority=prio if prio > 0 else None))
    clock = MonotonicClock()
    period = int(round(1e9 / rate))
    stats = TimingStats(period, capacity=int(rate * seconds) + 10)
    t0 = clock.now_ns() + period
    k = 0
    n = int(rate * seconds)
    while k < n:
        due = t0 + k * period
        clock.sleep_until_ns(due)
        stats.on_wake(clock.now_ns())
        late = clock.now_ns() - (due + period)
        skipped = late // period if late > 0 else 0
        stats.on_done(late_ns=late, skipped=int(skipped))
        k += 1 + int(skipped)
    print(json.dumps({'notes': notes, **stats.as_dict()}))
''')  # noqa: E501


def cycled_schedule(
    seconds: float,
) -> tuple[list[tuple[float, tuple[float, float, float]]], float]:
    """The paper steps repeated: (t_s, pose) commands over ``seconds``, and one cycle's length."""
    base = paper_steps(hold_s=0.15)
    cycle = base.duration_s + 0.05
    lead = 1.0  # the hogs start meanwhile; the first cycle starts on a loaded machine
    cmds = []
    n = max(1, int((seconds - lead) // cycle))
    for i in range(n):
        t = lead + i * cycle
        if i:
            cmds.append((t, (0.0, 0.0, 0.0)))
        for c in base.commands:
            cmds.append((t + 0.05 + c.t_s, tuple(c.pose)))
    return cmds, cycle


def cycle_indexes(
    tel: dict[str, np.ndarray], *, cycle_s: float, n_cycles: int, law: str
) -> list[tuple[float | None, str | None]]:
    """The Index (and the analysis's note) of each cycle of :func:`cycled_schedule`, measured by
    the bag analysis on that cycle's window of the telemetry (by sample time: skipped samples have
    no row). Cycle 0 starts with the run; a later one 40 ms after its return to the nominal pose,
    so that the return is settled and not measured as a step; each ends 5 ms before the next
    return (commands act from the sample after their time)."""
    t = (tel['stamp_ns'] - tel['stamp_ns'][0]) * 1e-9
    lead = 1.0
    out: list[tuple[float | None, str | None]] = []
    for i in range(n_cycles):
        lo = 0.0 if i == 0 else lead + i * cycle_s + 0.04
        hi = lead + (i + 1) * cycle_s - 0.005  # the next cycle's return is not in the window
        if hi > t[-1]:
            break
        sel = (t >= lo) & (t < hi)
        window = {k: v[sel] for k, v in tel.items()}
        out.append(run_index(measure_steps(telemetry_as_run(window, label=law, controller=law))))
    return out


def start_device(args: argparse.Namespace, rate: float, run_s: float):  # noqa: ANN201
    """The device of ``args.path``: (the emulator process or None, the loop's device factory,
    its keyword arguments)."""
    if args.path != 'emulator':
        return None, 'micro_platform_control.realtime.process:simulated_device', {'rate_hz': rate}
    from micro_platform_hw.emulator_process import start_emulator

    emulator = start_emulator(
        '--port',
        '0',
        '--stepping',
        'wall',
        '--rate-hz',
        str(rate),
        max_run_s=run_s + 120,
        ready_timeout_s=120.0,
    )
    if args.fifo_priority:
        # the emulator stands in for the board, which has its own processor: the hogs must not
        # become board latency, so it runs SCHED_FIFO just below the loop
        import os

        try:
            for task in os.listdir(f'/proc/{emulator.proc.pid}/task'):  # every thread
                os.sched_setscheduler(
                    int(task), os.SCHED_FIFO, os.sched_param(args.fifo_priority - 5)
                )
        except OSError as exc:
            print(f'emulator stays at normal scheduling: {exc}', file=sys.stderr)
    kwargs = {
        'device_address': emulator.address,
        'sample_rate_hz': rate,
        'safe_voltage': [args.safe_volts] * 3,
        'watchdog_s': 0.25,
        'reply_timeout_s': 0.25,
        'stale_s': 0.25,
        'device_watchdog_ms': 250,
        'reply_wait_s': args.reply_wait_s,
        'link_key_file': emulator.key_file,
        'slew_rate_v_per_s': args.slew_v_per_s,
    }
    return emulator, 'micro_platform_hw.inner_loop_device:bridge_device', kwargs


def start_baseline(args: argparse.Namespace, rate: float, seconds: float) -> subprocess.Popen:
    """The bare SCHED_FIFO loop (module docstring), run beside for ``seconds``."""
    return subprocess.Popen(
        [sys.executable, '-c', BASELINE, str(rate), str(seconds), str(args.fifo_priority)],
        stdout=subprocess.PIPE,
        text=True,
    )


def run_law(law: str, args: argparse.Namespace, start_hogs) -> dict:  # noqa: ANN001
    rate = args.rate_hz
    laws = design_laws(loop_rate_hz=rate, names=(law,), **REALTIME_DESIGN)
    emulator, factory, kwargs = start_device(args, rate, args.seconds)
    settings = RealtimeSettings(fifo_priority=args.fifo_priority or None)
    lp = LoopProcess(
        laws=laws,
        active=law,
        rate_hz=rate,
        device_factory=factory,
        device_kwargs=kwargs,
        safe_voltage=5.0,
        settings=settings,
        start_delay_s=0.5,
        telemetry_capacity=int(rate * (args.seconds + 5)),
        align_to_device_grid=not args.no_grid_align,
    )
    cmds, cycle = cycled_schedule(args.seconds)
    try:
        lp.start(timeout_s=120)
        lp.schedule_references([(int(round(t * rate)) + 1, pose) for t, pose in cmds])
        start_hogs()
        baseline = start_baseline(args, rate, args.seconds)
        chunks = []
        end = time.monotonic() + args.seconds + 0.6
        while time.monotonic() < end and lp.alive:
            time.sleep(0.05)
            chunks.append(lp.drain())
        final = lp.stop()
        chunks.append(lp.drain())
        base_out, _ = baseline.communicate(timeout=args.seconds + 30)
    finally:
        lp.close()
        if emulator is not None:
            emulator.stop()
    tel = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
    if args.telemetry_out is not None:
        args.telemetry_out.mkdir(parents=True, exist_ok=True)
        np.savez(args.telemetry_out / f'{law}_{args.path}_{rate:g}hz.npz', **tel)
    cycles = cycle_indexes(tel, cycle_s=cycle, n_cycles=len(cmds) // 4 + 1, law=law)
    index, note = cycles[0]
    schedule = paper_steps(hold_s=0.15)
    # through the emulator the loop reads whole counts of its scales: the prediction does too
    resolution = EmulatorConfig().resolution_m if args.path == 'emulator' else None
    predicted = predicted_index(
        law, rate_hz=rate, schedule=schedule, scale_resolution_m=resolution, **REALTIME_DESIGN
    )
    return {
        'law': law,
        'path': args.path,
        'index': index,
        'note': note,
        'predicted_index': predicted,
        'ratio': None if index is None else index / predicted,
        'cycle_indexes': [c[0] for c in cycles],
        'timing': lp.timing(),
        'notes': lp.notes,
        'fault': lp.fault,
        'error': lp.error,
        'device': (final or {}).get('device'),
        'baseline_bare_loop': json.loads(base_out.strip().splitlines()[-1])
        if base_out.strip()
        else None,
    }


def device_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the device path and the loop's scheduling (shared with soak_realtime)."""
    parser.add_argument('--path', choices=('sim', 'emulator'), default='sim')
    parser.add_argument('--rate-hz', type=float, default=1000.0)
    parser.add_argument(
        '--fifo-priority', type=int, default=50, help='SCHED_FIFO priority (0: normal scheduling)'
    )
    parser.add_argument(
        '--reply-wait-s',
        type=float,
        default=0.0004,
        help="bridge reply_wait_s: how long a cycle waits for the device's answer (default 0.4 "
        "ms; "
        'the loop has one period for the exchange and the law)',
    )
    parser.add_argument(
        '--safe-volts',
        type=float,
        default=5.0,
        help="emulator path: the bridge's safe voltage (the emulated plant starts settled there)",
    )
    parser.add_argument(
        '--slew-v-per-s',
        type=float,
        default=1000.0,
        help="emulator path: the bridge's slew limit (V/s, default 1000: the bridge's default)",
    )
    parser.add_argument(
        '--no-grid-align',
        action='store_true',
        help="emulator path: start the loop at any phase of the device's sample grid (shows "
        'what alignment buys)',
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    device_arguments(parser)
    parser.add_argument(
        '--laws', nargs='+', default=['fast', 'robust', 'robust_observer', 'hinf_d1']
    )
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument(
        '--hogs', type=int, default=2, help='CPU hog processes beside the loop (default 2)'
    )
    parser.add_argument(
        '--telemetry-out',
        type=Path,
        default=None,
        help='write each run\'s loop telemetry to DIR/<law>_<path>_<rate>hz.npz',
    )
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args()
    results = []
    for law in args.laws:
        hogs: list[subprocess.Popen] = []

        def start_hogs() -> None:
            hogs.extend(
                subprocess.Popen([sys.executable, '-c', 'while 1: pass']) for _ in range(args.hogs)
            )

        try:
            results.append(run_law(law, args, start_hogs))
        finally:
            for h in hogs:
                h.kill()
                h.wait()
        r = results[-1]
        t, b = r['timing'], r['baseline_bare_loop'] or {}
        ratios = np.asarray(
            [np.inf if i is None else i / r['predicted_index'] for i in r['cycle_indexes']]
        )
        cycles_text = (
            f"cycles: {ratios.size}, median ratio {np.median(ratios):.3f}, "
            f"{np.mean(ratios <= 1.15) * 100:.0f} % within 1.15x"
        )
        print(
            f"{law:>8} {args.path}: Index "
            f"{r['index'] if r['index'] is None else round(r['index'], 4)} "
            f"(predicted {r['predicted_index']:.4f}, ratio "
            f"{r['ratio'] if r['ratio'] is None else round(r['ratio'], 3)}); "
            f"{t['samples']} samples, {t['deadline_misses']} misses, jitter p99 "
            f"{t['period_jitter_p99_s'] * 1e6:.0f} us, "
            f"max late {t['max_late_s'] * 1e3:.2f} ms | bare loop: {b.get('deadline_misses')} "
            "misses of "
            f"{b.get('samples')}, jitter p99 {b.get('period_jitter_p99_s', 0) * 1e6:.0f} us | "
            f"{cycles_text} | fault {r['fault']} | "
            f"grid slips {(r['device'] or {}).get('grid_slips')} "
            f"| {r['notes']} {r['error'] or ''}",
            flush=True,
        )
    if args.json:
        print(json.dumps(results))


if __name__ == '__main__':
    main()
