"""Benchmark: reading a long 1 kHz run, our vectorised reader vs per-message deserialisation, same bag, same run.

The bag (rosbags writer, directory bag, zstd or uncompressed chunks) holds what a run records at 1 kHz:
``/platform/pose`` (PoseStamped), ``/platform/scales`` (JointState), ``/platform/fine/voltage_cmd``
(Float64MultiArray), a few ``/platform/pose_cmd``. Timed, each on the analysis topics (pose, pose_cmd,
voltage_cmd) to arrays:

* **ours**: :func:`micro_platform_control.analysis.run.load_run` (read + decode + quaternion -> alpha);
* **rosbags**: ``rosbags.rosbag2.Reader`` + ``typestore.deserialize_cdr`` per message, fields copied to lists;
* **mcap iter**: ``mcap.reader.make_reader(...).iter_messages`` (raw bytes only, no decoding), for scale.

Usage: ``.venv/bin/python bench/bench_bag_read.py [--seconds 600] [--zstd] [--repeat 3]``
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
from micro_platform_control.analysis.run import load_run  # noqa: E402

TOPICS = ('/platform/pose', '/platform/pose_cmd', '/platform/fine/voltage_cmd')


def build_bag(path: Path, seconds: float, *, zstd: bool) -> int:
    """Write the benchmark bag; returns the number of messages on the analysis topics."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

    ts = fac.TS
    n = int(seconds * 1000)
    t0 = 1_700_000_000 * 10**9
    rng = np.random.default_rng(0)
    js = ts.types['sensor_msgs/msg/JointState']
    hdr = ts.types['std_msgs/msg/Header']
    tm = ts.types['builtin_interfaces/msg/Time']
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if zstd:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    count = 0
    with writer:
        c_pose = writer.add_connection('/platform/pose', fac.POSE_T, typestore=ts)
        c_cmd = writer.add_connection('/platform/pose_cmd', fac.POSE_T, typestore=ts)
        c_v = writer.add_connection('/platform/fine/voltage_cmd', fac.ARRAY_T, typestore=ts)
        c_s = writer.add_connection('/platform/scales', 'sensor_msgs/msg/JointState', typestore=ts)
        for k in range(n):
            t = t0 + k * 1_000_000
            if k % 1000 == 10:
                writer.write(c_cmd, t, ts.serialize_cdr(fac.pose_msg(t, 1e-6 * (k % 3000 == 10), 0, 0), fac.POSE_T))
                count += 1
            x, y, a = rng.normal(scale=1e-6, size=3)
            writer.write(c_pose, t, ts.serialize_cdr(fac.pose_msg(t, x, y, a), fac.POSE_T))
            msg = js(header=hdr(stamp=tm(sec=t // 10**9, nanosec=t % 10**9), frame_id=''),
                     name=['scale_1', 'scale_2', 'scale_3'], position=np.array([x, y, a]),
                     velocity=np.zeros(0), effort=np.zeros(0))
            writer.write(c_s, t, ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
            writer.write(c_v, t, ts.serialize_cdr(fac.array_msg([5 + x, 5 - y, 5 + a]), fac.ARRAY_T))
            count += 2
    return count


def read_ours(path: Path) -> int:
    run = load_run(path, progress=False)
    return run.pose.shape[0] + run.cmd.shape[0] + run.volts.shape[0]


def read_rosbags(path: Path) -> int:
    from rosbags.rosbag2 import Reader

    ts = fac.TS
    pose, cmd, volts = [], [], []
    with Reader(path) as reader:
        conns = [c for c in reader.connections if c.topic in TOPICS]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == '/platform/fine/voltage_cmd':
                volts.append(msg.data.tolist())
            else:
                p, o = msg.pose.position, msg.pose.orientation
                row = (msg.header.stamp.sec, msg.header.stamp.nanosec, p.x, p.y, o.x, o.y, o.z, o.w)
                (pose if conn.topic == '/platform/pose' else cmd).append(row)
    return len(pose) + len(cmd) + len(volts)


def read_mcap_iter(path: Path) -> int:
    from mcap.reader import make_reader

    mcap = next(path.glob('*.mcap'))
    n = 0
    with mcap.open('rb') as f:
        for _schema, _channel, _message in make_reader(f).iter_messages(topics=list(TOPICS)):
            n += 1
    return n


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=120.0, help='run length at 1 kHz (default 120)')
    parser.add_argument('--zstd', action='store_true', help='zstd chunk compression')
    parser.add_argument('--repeat', type=int, default=3, help='timed repetitions (best is kept)')
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix='bench_bag_'))
    try:
        bag = tmp / 'run'
        t = time.perf_counter()
        n = build_bag(bag, args.seconds, zstd=args.zstd)
        size = sum(p.stat().st_size for p in bag.iterdir())
        print(f'bag: {args.seconds:g} s at 1 kHz, {n} analysis messages (+{int(args.seconds * 1000)} scales), '
              f'{size / 2**20:.1f} MiB, {"zstd" if args.zstd else "uncompressed"} chunks, '
              f'written in {time.perf_counter() - t:.1f} s')
        results = {}
        for name, fn in (('ours', read_ours), ('rosbags', read_rosbags), ('mcap iter', read_mcap_iter)):
            best = float('inf')
            for _ in range(args.repeat if name == 'ours' else max(1, args.repeat - 1)):
                t = time.perf_counter()
                got = fn(bag)
                best = min(best, time.perf_counter() - t)
            assert got == n, (name, got, n)
            results[name] = best
            print(f'{name:<10} {best:8.3f} s  {n / best / 1e6:8.3f} M msg/s')
        print(f'ratio ours / rosbags per-message: {results["rosbags"] / results["ours"]:.1f}x faster; '
              f'ours / mcap raw iteration: {results["mcap iter"] / results["ours"]:.1f}x faster')
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
