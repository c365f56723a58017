"""Benchmark: reading a long 1 kHz run, our streaming checked reader vs per-message
deserialisation, one run.

The bag is written by our recorder's writer (:class:`micro_platform_control.bag.writer.BagWriter`:
chunk, summary and data-section CRCs; 64 KiB chunks; uncompressed, zstd or lz4) and holds what a
run records at 1 kHz: ``/platform/pose`` (PoseStamped), ``/platform/scales`` (JointState),
``/platform/fine/voltage_cmd`` (the Float64MultiArray of older bags), a ``/platform/pose_cmd`` step
every second; optionally a bulk topic (``--bulk-mib-per-s``: UInt8MultiArray frames at 20 Hz, a
stand-in for a camera or scope capture) to make a large file out of few messages. Timed in the same
process on the same files, each reading the analysis topics (pose, pose_cmd, voltage_cmd) into
arrays:

* **ours**: :func:`micro_platform_control.analysis.run.load_run` (read, every CRC checked, decode,
  quaternion to alpha);
* **rosbags**: ``rosbags.rosbag2.Reader`` + ``typestore.deserialize_cdr`` per message, fields
  copied to lists (rosbags checks chunk CRCs too);
* **read()**: the raw bytes of the .mcap file(s) in 8 MiB blocks, nothing else (page-cache
  bandwidth).

Each is timed as wall time and as process CPU time (best of ``--repeat``): on a shared machine the
CPU time is the steadier figure; all three run on one core.

``--rss`` runs ``micro-platform analyze BAG --json`` as a child process instead and reports its
peak resident memory (``ru_maxrss`` of the child, from ``wait4``).

Usage: ``.venv/bin/python bench/bench_bag_read.py [--seconds 600] [--compression zstd] [--repeat
3]``
       ``.venv/bin/python bench/bench_bag_read.py --seconds 600 --bulk-mib-per-s 5 --rss --keep-dir
       /tmp/big``
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / 'src' / 'micro_platform_control'), str(ROOT / 'tests')]

import analysis_bagfactory as fac  # noqa: E402
from micro_platform_control.analysis.run import load_run  # noqa: E402
from micro_platform_control.bag.writer import BagWriter  # noqa: E402

TOPICS = ('/platform/pose', '/platform/pose_cmd', '/platform/fine/voltage_cmd')
_BATCH = 1000  # samples whose payloads are built at once


def _rows(template: bytes, n: int) -> np.ndarray:
    return np.tile(np.frombuffer(template, np.uint8), (n, 1))


def _set(rows: np.ndarray, at: int, dtype: str, values: np.ndarray) -> None:
    """Write ``values`` (n,) or (n, k) of ``dtype`` into every row at byte ``at``."""
    v = np.asarray(values, dtype=dtype).reshape(rows.shape[0], -1)
    rows[:, at : at + v.shape[1] * v.itemsize] = v.view(np.uint8).reshape(rows.shape[0], -1)


def build_bag(path: Path, seconds: float, *, compression: str, bulk_mib_per_s: float = 0.0) -> int:
    """Write the benchmark bag; returns the number of messages on the analysis topics.

    Payloads are rosbags-serialised templates with the stamp and values patched in (numpy, per
    batch of samples): pose_cmd and pose are PoseStamped with frame_id ``platform_base`` (floats at
    byte 36), the voltage is a Float64MultiArray without layout (floats at byte 20).
    """
    ts = fac.TS
    js, hdr, tm = (
        ts.types['sensor_msgs/msg/JointState'],
        ts.types['std_msgs/msg/Header'],
        ts.types['builtin_interfaces/msg/Time'],
    )
    pose_t = bytes(ts.serialize_cdr(fac.pose_msg(0, 0.0, 0.0, 0.0), fac.POSE_T))
    volt_t = bytes(ts.serialize_cdr(fac.array_msg([0.0, 0.0, 0.0]), fac.ARRAY_T))
    scales = bytes(
        ts.serialize_cdr(
            js(
                header=hdr(stamp=tm(sec=0, nanosec=0), frame_id=''),
                name=['scale_1', 'scale_2', 'scale_3'],
                position=np.zeros(3),
                velocity=np.zeros(0),
                effort=np.zeros(0),
            ),
            'sensor_msgs/msg/JointState',
        )
    )
    assert len(pose_t) == 92 and len(volt_t) == 44
    n = int(seconds * 1000)
    t0 = 1_700_000_000 * 10**9
    rng = np.random.default_rng(0)
    bulk_every = 50  # 20 Hz
    bulk = None
    if bulk_mib_per_s > 0:
        size = int(bulk_mib_per_s * 2**20 / 20)
        frame = ts.types['std_msgs/msg/UInt8MultiArray'](
            layout=ts.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0),
            data=rng.integers(0, 256, size, dtype=np.uint8),
        )
        bulk = bytes(ts.serialize_cdr(frame, 'std_msgs/msg/UInt8MultiArray'))
    count = 0
    with BagWriter(path, compression=compression) as w:
        w.add_topic('/platform/pose_cmd', fac.POSE_T)
        w.add_topic('/platform/pose', fac.POSE_T)
        w.add_topic('/platform/scales', 'sensor_msgs/msg/JointState')
        w.add_topic('/platform/fine/voltage_cmd', fac.ARRAY_T)
        if bulk is not None:
            w.add_topic('/platform/scope', 'std_msgs/msg/UInt8MultiArray')
        for first in range(0, n, _BATCH):
            k = np.arange(first, min(first + _BATCH, n))
            t = t0 + k * 1_000_000
            xya = rng.normal(scale=1e-6, size=(k.size, 3))
            poses = _rows(pose_t, k.size)
            _set(poses, 4, '<i4', t // 10**9)
            _set(poses, 8, '<u4', t % 10**9)
            quat = np.column_stack(
                [np.sin(xya[:, 2] / 2), np.zeros(k.size), np.zeros(k.size), np.cos(xya[:, 2] / 2)]
            )
            _set(poses, 36, '<f8', np.column_stack([xya[:, 0], xya[:, 1], np.zeros(k.size), quat]))
            volts = _rows(volt_t, k.size)
            _set(volts, 20, '<f8', 5.0 + xya)
            for j, kk in enumerate(k.tolist()):
                tk = int(t[j])
                if kk % 1000 == 10:
                    cmd = bytes(
                        ts.serialize_cdr(
                            fac.pose_msg(tk, 1e-6 * (kk % 3000 == 10), 0, 0), fac.POSE_T
                        )
                    )
                    w.write('/platform/pose_cmd', cmd, log_time_ns=tk)
                    count += 1
                w.write('/platform/pose', poses[j].tobytes(), log_time_ns=tk)
                w.write('/platform/scales', scales, log_time_ns=tk)
                w.write('/platform/fine/voltage_cmd', volts[j].tobytes(), log_time_ns=tk)
                if bulk is not None and kk % bulk_every == 0:
                    w.write('/platform/scope', bulk, log_time_ns=tk)
                count += 2
    return count


def read_ours(path: Path) -> int:
    run = load_run(path, progress=False)
    assert not run.warnings, run.warnings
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
                row = (
                    msg.header.stamp.sec,
                    msg.header.stamp.nanosec,
                    p.x,
                    p.y,
                    o.x,
                    o.y,
                    o.z,
                    o.w,
                )
                (pose if conn.topic == '/platform/pose' else cmd).append(row)
    return len(pose) + len(cmd) + len(volts)


def read_raw(path: Path) -> int:
    """Bytes of every .mcap file, read in 8 MiB blocks into one reused buffer."""
    total = 0
    buf = bytearray(8 << 20)
    for mcap in sorted(path.glob('*.mcap')):
        with mcap.open('rb', buffering=0) as f:
            while True:
                got = f.readinto(buf)
                if not got:
                    break
                total += got
    return total


def peak_rss_of_analyze(path: Path) -> tuple[float, float, float, int]:
    """(peak RSS MiB, wall s, CPU s, steps found) of ``micro-platform analyze BAG --json`` as a
    child process."""
    import json

    code = 'import sys; from micro_platform_control.cli import main; sys.exit(main())'
    env = dict(os.environ, PYTHONPATH=str(ROOT / 'src' / 'micro_platform_control'))
    t = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, '-c', code, 'analyze', str(path), '--json', '--no-progress'],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    out = proc.stdout.read()
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f'analyze failed: {err.decode()[-2000:]}')
    steps = len(json.loads(out)['steps'])
    return usage.ru_maxrss / 1024, wall, usage.ru_utime + usage.ru_stime, steps


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        '--seconds', type=float, default=120.0, help='run length at 1 kHz (default 120)'
    )
    parser.add_argument('--compression', choices=('none', 'zstd', 'lz4'), default='none')
    parser.add_argument('--repeat', type=int, default=3, help='timed repetitions (best is kept)')
    parser.add_argument(
        '--bulk-mib-per-s', type=float, default=0.0, help='add a bulk topic of this rate'
    )
    parser.add_argument(
        '--rss', action='store_true', help='measure peak RSS of `micro-platform analyze` instead'
    )
    parser.add_argument(
        '--keep-dir', type=Path, default=None, help='write the bag here and keep it'
    )
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix='bench_bag_')) if args.keep_dir is None else args.keep_dir
    try:
        bag = tmp / 'run'
        t = time.perf_counter()
        if not bag.exists():
            n = build_bag(
                bag, args.seconds, compression=args.compression, bulk_mib_per_s=args.bulk_mib_per_s
            )
        else:
            n = read_ours(bag)
        size = sum(p.stat().st_size for p in bag.glob('*.mcap'))
        print(
            f'bag: {args.seconds:g} s at 1 kHz, {n} analysis messages '
            f'(+{int(args.seconds * 1000)} scales'
            f'{", bulk %g MiB/s" % args.bulk_mib_per_s if args.bulk_mib_per_s else ""}), '
            f'{size / 2**20:.1f} MiB, '
            f'{args.compression} chunks, CRCs written, ready in {time.perf_counter() - t:.1f} s'
        )
        if args.rss:
            read_raw(bag)  # warm the page cache
            rss, wall, cpu, steps = peak_rss_of_analyze(bag)
            print(
                f'micro-platform analyze --json: {wall:.1f} s wall, {cpu:.1f} s cpu, peak RSS '
                f'{rss:.0f} MiB, '
                f'{steps} steps, {size / 2**20 / wall:.0f} MiB/s (wall)'
            )
            return 0
        results: dict[str, tuple[float, float]] = {}
        for name, fn in (('read()', read_raw), ('ours', read_ours), ('rosbags', read_rosbags)):
            best = (float('inf'), float('inf'))
            for _ in range(args.repeat if name != 'rosbags' else max(1, args.repeat - 1)):
                t, c = time.perf_counter(), time.process_time()
                got = fn(bag)
                best = min(best, (time.perf_counter() - t, time.process_time() - c))
            assert got == (size if name == 'read()' else n), (name, got, n)
            results[name] = best
            rate = f'{n / best[0] / 1e6:7.3f} M msg/s' if name != 'read()' else ' ' * 13
            print(
                f'{name:<8} wall {best[0]:8.3f} s  cpu {best[1]:8.3f} s  {rate}  '
                f'{size / 2**20 / best[0]:8.1f} MiB/s'
            )
        wall = {k: v[0] for k, v in results.items()}
        cpu = {k: v[1] for k, v in results.items()}
        print(
            f'ours vs rosbags per-message: {wall["rosbags"] / wall["ours"]:.1f}x faster (wall), '
            f'{cpu["rosbags"] / cpu["ours"]:.1f}x (cpu); ours vs raw read(): '
            f'{wall["ours"] / wall["read()"]:.1f}x '
            'its time (wall)'
        )
    finally:
        if args.keep_dir is None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
