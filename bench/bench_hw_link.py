"""Link latency and jitter of the hardware bridge's ``link`` driver against the device emulator process.

Measured in one run, so the ratios compare like with like on this (shared, noisy) machine:

- ``inproc``: BridgeCore cycle through the in-process LoopbackTransport (protocol + emulator work, no I/O):
  the baseline;
- ``udp``: round trip to ``device_emulator`` over UDP 127.0.0.1, unpaced (one exchange after another);
- ``serial``: the same over a pty with COBS framing (pyserial);
- ``udp_1khz``: the bridge's real pattern, paced at 1 kHz (sleep to the next period): cycle period,
  overruns (> 1.5 ms) and replies that missed the 0.5 ms in-cycle wait.

Every loop is bounded in count and time. Output: a JSON object on stdout (``--json``) or a table.
Usage: ``.venv/bin/python bench/bench_hw_link.py [--cycles 3000] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
_SRC = [str(ROOT / 'src' / pkg) for pkg in ('micro_platform_control', 'micro_platform_hw')]
sys.path[:0] = _SRC
os.environ['PYTHONPATH'] = os.pathsep.join(_SRC + [os.environ.get('PYTHONPATH', '')])   # the emulator child

from micro_platform_hw.core import BridgeCore, ScaleConversion  # noqa: E402
from micro_platform_hw.drivers.link import LinkDriver  # noqa: E402
from micro_platform_hw.emulator import DeviceEmulator, EmulatorConfig, LoopbackTransport  # noqa: E402
from micro_platform_hw.emulator_process import start_emulator  # noqa: E402
from micro_platform_hw.safety import LinkLimits, SafetyLimits  # noqa: E402

LIMITS = SafetyLimits(watchdog_s=1.0)
LINK = LinkLimits(reply_timeout_s=1.0, stale_s=1.0)


def _summary(x: np.ndarray) -> dict[str, float]:
    return {'n': int(x.size), 'median_us': float(np.median(x) * 1e6), 'p99_us': float(np.percentile(x, 99) * 1e6),
            'max_us': float(np.max(x) * 1e6), 'mean_us': float(np.mean(x) * 1e6)}


def bench_inproc(cycles: int) -> dict[str, float]:
    """Baseline: one full cycle through the in-process transport (wall time per cycle)."""
    emu = DeviceEmulator(EmulatorConfig(), now_s=time.monotonic())
    core = BridgeCore(LinkDriver('loopback://', transport=LoopbackTransport(emu, time.monotonic), reply_wait_s=0.0),
                      limits=LIMITS, link=LINK, scale=ScaleConversion())
    core.open(timeout_s=1.0)
    core.enable()
    dts = []
    end = time.monotonic() + 30.0
    for k in range(cycles):
        t0 = time.perf_counter()
        core.command([5.0 + 1e-3 * (k % 7), 5.0, 5.0])
        core.cycle()
        dts.append(time.perf_counter() - t0)
        if time.monotonic() > end:
            break
    return _summary(np.asarray(dts))


def bench_link(transport: str, cycles: int, *, paced_hz: float | None = None) -> dict[str, float]:
    """Round trips (reply matched to its own command) to the emulator process."""
    with start_emulator(transport=transport, max_run_s=120) as emu:
        driver = LinkDriver(emu.address, reply_wait_s=0.0005 if paced_hz else 0.05)
        core = BridgeCore(driver, limits=LIMITS, link=LINK, scale=ScaleConversion())
        core.open(timeout_s=5.0)
        core.enable()
        rtts, periods = [], []
        late = 0
        period = 1.0 / paced_hz if paced_hz else 0.0
        t_next = time.monotonic()
        last = None
        end = time.monotonic() + 60.0
        for k in range(cycles):
            if paced_hz:
                delay = t_next - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                t_next += period
                now = time.monotonic()
                if last is not None:
                    periods.append(now - last)
                last = now
            core.command([5.0 + 1e-3 * (k % 7), 5.0, 5.0])
            seq_before = driver._seq + 1
            s = core.cycle()
            if s.reading is not None and s.reading.echo_seq == seq_before:
                rtts.append(s.reading.rtt_s)
            else:
                late += 1
            if time.monotonic() > end:
                break
        core.close()
        stats = emu.stop()
    out = {'rtt': _summary(np.asarray(rtts)), 'late_or_missing': late, 'cycles': k + 1,
           'emulator_frames': stats.get('frames'), 'emulator_bad_frames': stats.get('bad_frames')}
    if paced_hz:
        p = np.asarray(periods)
        out['period'] = _summary(p)
        out['overruns_over_1p5ms'] = int(np.sum(p > 1.5e-3))
    return out


def main() -> int:
    """Run all cases and print the result."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--cycles', type=int, default=3000)
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args()
    res: dict[str, object] = {'inproc': bench_inproc(args.cycles)}
    res['udp'] = bench_link('udp', args.cycles)
    res['serial'] = bench_link('serial', max(500, args.cycles // 3))
    res['udp_1khz'] = bench_link('udp', args.cycles, paced_hz=1000.0)
    base = res['inproc']['median_us']  # type: ignore[index]
    res['ratios_vs_inproc_median'] = {k: res[k]['rtt']['median_us'] / base  # type: ignore[index]
                                      for k in ('udp', 'serial', 'udp_1khz')}
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"{'case':10s} {'median us':>10s} {'p99 us':>10s} {'max us':>10s} {'n':>6s}  notes")
    b = res['inproc']
    print(f"{'inproc':10s} {b['median_us']:10.1f} {b['p99_us']:10.1f} {b['max_us']:10.1f} {b['n']:6d}  baseline (cycle time)")
    for k in ('udp', 'serial', 'udp_1khz'):
        r = res[k]['rtt']
        note = f"x{res['ratios_vs_inproc_median'][k]:.1f} baseline; late/missing {res[k]['late_or_missing']}"
        if 'period' in res[k]:
            p = res[k]['period']
            note += (f"; period median {p['median_us']:.0f} us p99 {p['p99_us']:.0f} us max {p['max_us']:.0f} us, "
                     f"{res[k]['overruns_over_1p5ms']} overruns > 1.5 ms")
        print(f"{k:10s} {r['median_us']:10.1f} {r['p99_us']:10.1f} {r['max_us']:10.1f} {r['n']:6d}  {note}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
