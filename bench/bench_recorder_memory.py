"""Benchmark: memory of the recorder's bag writer over a long 1 kHz recording, one file vs split
files.

The recorder node only hands serialized messages to
:class:`micro_platform_control.bag.writer.BagWriter`; what grows with the recording is the writer's
summary state (mcap keeps one ChunkIndex per chunk until the file is finished). This runs the
writer alone, as fast as it goes, with the recorder's topics at 1 kHz on simulated time (pose,
scales, voltage_cmd at 1 kHz; diagnostics at 10 Hz; a pose_cmd per second; payloads of the graph's
sizes) and samples ``VmRSS`` from ``/proc/self/status`` after every simulated minute, for

* **one file** (no limit, the recorder's default), and
* **split** every ``--split-s`` seconds of recording (``max_bag_duration_s``, the recorder's
  parameter).

The growth is the least-squares slope of RSS over the simulated minutes after the first, in MB per
minute of recording (MB = 10^6 bytes).

Usage: ``.venv/bin/python bench/bench_recorder_memory.py [--minutes 10] [--split-s 60]``
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / 'src' / 'micro_platform_control'), str(ROOT / 'tests')]

import analysis_bagfactory as fac  # noqa: E402
from micro_platform_control.bag.writer import BagWriter  # noqa: E402


def vm_rss_bytes() -> int:
    """Resident set size of this process (``VmRSS`` of /proc/self/status)."""
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) * 1024
    raise RuntimeError('no VmRSS in /proc/self/status')


def record(path: Path, minutes: int, *, split_s: float) -> tuple[list[float], int]:
    """Write ``minutes`` of simulated 1 kHz recording; RSS (MB) after each minute, and the files
    written."""
    ts = fac.TS
    t = ts.types
    pose = bytes(ts.serialize_cdr(fac.pose_msg(0, 1e-6, 2e-6, 1e-5), fac.POSE_T))
    volts = bytes(ts.serialize_cdr(fac.array_msg([5.0, 5.0, 5.0]), fac.ARRAY_T))
    scales = bytes(
        ts.serialize_cdr(
            t['sensor_msgs/msg/JointState'](
                header=t['std_msgs/msg/Header'](
                    stamp=t['builtin_interfaces/msg/Time'](sec=0, nanosec=0), frame_id=''
                ),
                name=['scale_1', 'scale_2', 'scale_3'],
                position=np.zeros(3),
                velocity=np.zeros(0),
                effort=np.zeros(0),
            ),
            'sensor_msgs/msg/JointState',
        )
    )
    status = t['diagnostic_msgs/msg/DiagnosticStatus'](
        level=0,
        name='fine_controller: loop',
        message='ok',
        hardware_id='sim',
        values=[
            t['diagnostic_msgs/msg/KeyValue'](key=f'key_{i}', value='0.000123') for i in range(12)
        ],
    )
    diag = bytes(
        ts.serialize_cdr(
            t['diagnostic_msgs/msg/DiagnosticArray'](
                header=t['std_msgs/msg/Header'](
                    stamp=t['builtin_interfaces/msg/Time'](sec=0, nanosec=0), frame_id=''
                ),
                status=[status],
            ),
            'diagnostic_msgs/msg/DiagnosticArray',
        )
    )
    rss = []
    with BagWriter(path, max_bag_duration_s=split_s) as w:
        for name, kind in (
            ('pose_cmd', fac.POSE_T),
            ('pose', fac.POSE_T),
            ('scales', 'sensor_msgs/msg/JointState'),
            ('fine/voltage_cmd', fac.ARRAY_T),
        ):
            w.add_topic(f'/platform/{name}', kind)
        w.add_topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray')
        for minute in range(minutes):
            for k in range(minute * 60000, (minute + 1) * 60000):
                ns = k * 1_000_000
                w.write('/platform/scales', scales, log_time_ns=ns)
                w.write('/platform/pose', pose, log_time_ns=ns)
                w.write('/platform/fine/voltage_cmd', volts, log_time_ns=ns)
                if k % 100 == 0:
                    w.write('/diagnostics', diag, log_time_ns=ns)
                if k % 1000 == 0:
                    w.write('/platform/pose_cmd', pose, log_time_ns=ns)
            rss.append(vm_rss_bytes() / 1e6)
        files = len(w.file_paths)
    return rss, files


def slope_mb_per_min(rss: list[float]) -> float:
    """Least-squares slope of RSS over minutes 2..N (the first minute holds the start-up
    allocations)."""
    y = np.asarray(rss[1:])
    return float(np.polyfit(np.arange(y.size), y, 1)[0]) if y.size >= 2 else float('nan')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        '--minutes', type=int, default=10, help='simulated minutes of recording (default 10)'
    )
    parser.add_argument(
        '--split-s', type=float, default=60.0, help='split period of the second run (default 60 s)'
    )
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix='bench_rec_'))
    try:
        results = {}
        for label, split in (('one file', 0.0), (f'split every {args.split_s:g} s', args.split_s)):
            t = time.perf_counter()
            rss, files = record(tmp / label.replace(' ', '_'), args.minutes, split_s=split)
            results[label] = slope_mb_per_min(rss)
            print(
                f'{label:<20} {files:3d} file(s), {time.perf_counter() - t:6.1f} s wall; RSS per '
                'minute (MB): '
                + ' '.join(f'{v:.1f}' for v in rss)
                + f'; growth {results[label]:+.3f} MB/min'
            )
        one, split = results.values()
        print(f'growth at 1 kHz: one file {one:+.3f} MB/min, split {split:+.3f} MB/min')
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
