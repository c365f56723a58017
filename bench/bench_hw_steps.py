"""The paper's step experiment through the hardware bridge vs the simulator, and what latency
explains.

Runs (all in one invocation, same machine, same shifted schedule):

1. ``sim``: ``micro-platform run`` (lockstep simulator graph) with the shifted schedule;
2. ``hil0``: ``micro_platform_bringup.hw_run --mode hil`` (emulator + bridge over UDP 127.0.0.1,
   each command acting at once, the simulator's sequencing);
3. ``hil1``: the same with ``--lockstep-delay 1`` (each command acts one sample later: what a 1 kHz
   timer-sampled loop gets when its pipeline latency is between 0 and 1 ms);
4. ``offline d``: closed_loop.simulate with ``extra_delay_samples = d`` (d = 0..3), measured with
   the same metrics, as the latency model;
5. (``--realtime``) ``rt``: ``hw_run --mode realtime`` (wall clock, 1 kHz timer), once.

Every bag is analysed with ``micro-platform analyze --json``. Output: JSON (``--json``) or a table.
Usage: ``.venv/bin/python bench/bench_hw_steps.py [--controller hinf] [--realtime] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import _sources  # noqa: E402, F401  (first: the sources on the path)

CLI = [
    sys.executable,
    '-c',
    'import sys; from micro_platform_control.cli import main; sys.exit(main(sys.argv[1:]))',
]


def analyze(bag: Path) -> dict:
    """``micro-platform analyze BAG --json``."""
    out = subprocess.run(
        [*CLI, 'analyze', str(bag), '--json'],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    return json.loads(out.stdout)


def table_row(result: dict) -> dict[str, list[float | None]]:
    """Overshoot (%) and settling (s) per axis, first step per axis."""
    row: dict[str, list[float | None]] = {'overshoot_pct': [], 'settling_time_s': []}
    for axis in ('x', 'y', 'alpha'):
        st = next(s for s in result['steps'] if s['axis'] == axis)
        row['overshoot_pct'].append(st['overshoot_pct'])
        row['settling_time_s'].append(st['settling_time_s'])
    idx = list(result['index'].values())
    row['index'] = idx[0] if idx else None  # type: ignore[assignment]
    return row


def offline(schedule_file: Path, controller: str, delay: int) -> dict:
    """The latency model: offline closed loop with ``delay`` extra samples."""
    from micro_platform_hw.latency_model import first_step_table
    from micro_platform_control.experiments import load_schedule

    return first_step_table(
        load_schedule(schedule_file), controller=controller, delay_samples=delay
    )


def main() -> int:
    """Run everything and print."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--controller', default='hinf', choices=('pid', 'h2', 'hinf'))
    ap.add_argument(
        '--realtime', action='store_true', help='also try the wall-clock realtime hw run'
    )
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args()
    from micro_platform_bringup.hw_run import run_hw_graph, shifted_schedule_file

    results: dict[str, object] = {}
    with tempfile.TemporaryDirectory(prefix='bench_hw_steps_') as tmp:
        base = Path(tmp)
        sched = shifted_schedule_file(base / 'schedule.yaml', shift_s=1.0)
        env = dict(os.environ)
        subprocess.run(
            [
                *CLI,
                'run',
                '--controller',
                args.controller,
                '--experiment-file',
                str(sched),
                '--out',
                str(base / 'sim'),
                '--no-progress',
            ],
            check=True,
            timeout=600,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        results['sim'] = table_row(analyze(base / 'sim'))
        link = {}
        for name, delay in (('hil0', 0), ('hil1', 1)):
            res = run_hw_graph(
                controller=args.controller,
                out=base / name,
                mode='hil',
                lockstep_delay=delay,
                log=lambda m: print(m, file=sys.stderr),
            )
            results[name] = table_row(analyze(base / name))
            b = res['bridge']
            link[name] = {k: float(b[k]) for k in ('rtt_p50_s', 'rtt_p99_s', 'rtt_max_s')}
            link[name]['cycles'] = int(b['cycles'])
            link[name]['emulator_bad_frames'] = res['emulator'].get('bad_frames')
        results['link'] = link
        for d in range(4):
            results[f'offline{d}'] = offline(sched, args.controller, d)
        if args.realtime:
            try:
                res = run_hw_graph(
                    controller=args.controller,
                    out=base / 'rt',
                    mode='realtime',
                    settle_timeout_s=20.0,
                    log=lambda m: print(m, file=sys.stderr),
                )
                results['rt'] = table_row(analyze(base / 'rt'))
            except Exception as exc:  # noqa: BLE001 (reported, not fatal: the point of this case)
                results['rt'] = {'failed': str(exc).splitlines()[0][:300]}
    if args.json:
        print(json.dumps(results, indent=1))
        return 0
    print(
        f"{'run':10s} {'OS x':>7s} {'OS y':>7s} {'OS a':>7s} {'Ts x':>7s} {'Ts y':>7s} "
        f"{'Ts a':>7s} {'Index':>7s}"
    )
    for k, r in results.items():
        if k == 'link' or 'failed' in r:  # type: ignore[operator]
            continue
        ov, ts = r['overshoot_pct'], r['settling_time_s']  # type: ignore[index]
        fmt = lambda v: f'{v:7.3f}' if v is not None else '      -'  # noqa: E731
        print(
            f"{k:10s} {''.join(fmt(v) for v in ov)} {''.join(fmt(v) for v in ts)} "
            f"{fmt(r['index'])}"
        )  # type: ignore[index]
    print('link:', json.dumps(results['link']))
    if 'rt' in results and 'failed' in results['rt']:  # type: ignore[operator]
        print('rt:', results['rt'])
    return 0


if __name__ == '__main__':
    sys.exit(main())
