"""Test bags written by independent writers (rosbags and mcap-ros2-support), for the bag/analysis
tests.

Nothing here uses the code under test: messages are built and serialised by rosbags' typestore
(Jazzy, plus the project's message definitions read from src/micro_platform_interfaces/msg with
rosbags' own parser), bags are written by ``rosbags.rosbag2.Writer`` (directory bags) or
``mcap_ros2.writer.Writer`` (bare .mcap). Voltage commands: ``VOLTS_T`` (VoltageCommand, stamped
with the sample it answers) is the current contract, ``ARRAY_T`` (header-less Float64MultiArray)
the format of older bags.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
_MSG_DIR = Path(__file__).resolve().parents[1] / 'src' / 'micro_platform_interfaces' / 'msg'
TS.register(
    {
        k: v
        for f in sorted(_MSG_DIR.glob('*.msg'))
        for k, v in get_types_from_msg(
            f.read_text(), f'micro_platform_interfaces/msg/{f.stem}'
        ).items()
    }
)
POSE_T = 'geometry_msgs/msg/PoseStamped'
ARRAY_T = 'std_msgs/msg/Float64MultiArray'
VOLTS_T = 'micro_platform_interfaces/msg/VoltageCommand'
_T = TS.types
Message = tuple[int, object]  # (log time ns, message)


def quaternion_x(
    alpha: float, *, sign: float = 1.0, scale: float = 1.0
) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation alpha about x, optionally negated and/or not normalised."""
    return (sign * scale * math.sin(alpha / 2), 0.0, 0.0, sign * scale * math.cos(alpha / 2))


def pose_msg(
    stamp_ns: int,
    x: float,
    y: float,
    alpha: float,
    *,
    frame_id: str = 'platform_base',
    quat: Sequence[float] | None = None,
) -> object:
    """A geometry_msgs/msg/PoseStamped built by rosbags."""
    q = quaternion_x(alpha) if quat is None else quat
    return _T[POSE_T](
        header=_T['std_msgs/msg/Header'](
            stamp=_T['builtin_interfaces/msg/Time'](
                sec=int(stamp_ns // 10**9), nanosec=int(stamp_ns % 10**9)
            ),
            frame_id=frame_id,
        ),
        pose=_T['geometry_msgs/msg/Pose'](
            position=_T['geometry_msgs/msg/Point'](x=float(x), y=float(y), z=0.0),
            orientation=_T['geometry_msgs/msg/Quaternion'](
                x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
            ),
        ),
    )


def array_msg(values: Iterable[float], *, dims: Sequence[tuple[str, int, int]] = ()) -> object:
    """A std_msgs/msg/Float64MultiArray built by rosbags (optionally with layout dimensions)."""
    dim = [
        _T['std_msgs/msg/MultiArrayDimension'](label=lab, size=sz, stride=st)
        for lab, sz, st in dims
    ]
    return _T[ARRAY_T](
        layout=_T['std_msgs/msg/MultiArrayLayout'](dim=dim, data_offset=0),
        data=np.asarray(list(values), dtype=np.float64),
    )


def volts_msg(stamp_ns: int, values: Iterable[float]) -> object:
    """A micro_platform_interfaces/msg/VoltageCommand answering the sample stamped ``stamp_ns``."""
    return _T[VOLTS_T](
        header=_T['std_msgs/msg/Header'](
            stamp=_T['builtin_interfaces/msg/Time'](
                sec=int(stamp_ns // 10**9), nanosec=int(stamp_ns % 10**9)
            ),
            frame_id='',
        ),
        volts=np.asarray(list(values), dtype=np.float64),
    )


def string_msg(text: str) -> object:
    """A std_msgs/msg/String (a 'wrong type' on our topic names)."""
    return _T['std_msgs/msg/String'](data=text)


def write_rosbags(
    path: Path, series: dict[str, tuple[str, list[Message]]], *, chunk_zstd: bool = False
) -> Path:
    """Write a rosbag2 directory bag (metadata.yaml + .mcap) with rosbags; messages interleaved by
    time."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if chunk_zstd:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conns = {
            topic: writer.add_connection(topic, msgtype, typestore=TS)
            for topic, (msgtype, _) in series.items()
        }
        allmsgs = [(t, topic, msg) for topic, (_, msgs) in series.items() for t, msg in msgs]
        allmsgs.sort(key=lambda m: m[0])
        for t, topic, msg in allmsgs:
            writer.write(conns[topic], t, TS.serialize_cdr(msg, series[topic][0]))
    return path


def write_mcap_ros2(
    path: Path,
    series: dict[str, tuple[str, list[Message]]],
    *,
    metadata: dict[str, dict[str, str]] | None = None,
    chunk_size: int = 1024 * 1024,
    compression: object = None,
) -> Path:
    """Write a bare .mcap with mcap-ros2-support's writer (zstd chunks, no rosbag2 record)."""
    from mcap_ros2.writer import Writer

    with path.open('wb') as f:
        kwargs = {} if compression is None else {'compression': compression}
        writer = Writer(f, chunk_size=chunk_size, **kwargs)
        schemas = {}
        for topic, (msgtype, _) in series.items():
            if msgtype not in schemas:
                text = TS.generate_msgdef(msgtype, ros_version=2)[0]
                schemas[msgtype] = writer.register_msgdef(msgtype, text)
        allmsgs = [(t, topic, msg) for topic, (_, msgs) in series.items() for t, msg in msgs]
        allmsgs.sort(key=lambda m: m[0])
        for t, topic, msg in allmsgs:
            writer.write_message(
                topic, schemas[series[topic][0]], _as_dict(msg), log_time=t, publish_time=t
            )
        for name, data in (metadata or {}).items():
            writer.add_metadata(name, data)
        writer.finish()
    return path


def _as_dict(msg: object) -> object:
    """rosbags message object -> nested dict/list for mcap_ros2's encoder."""
    if hasattr(msg, '__dataclass_fields__'):
        return {
            k: _as_dict(getattr(msg, k)) for k in msg.__dataclass_fields__ if k != '__msgtype__'
        }
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, list):
        return [_as_dict(m) for m in msg]
    return msg


def second_order_step(t_s: np.ndarray, *, wn: float, zeta: float) -> np.ndarray:
    """Closed-form unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), 0 < zeta < 1 (t >=
    0)."""
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)
    t = np.maximum(t_s, 0.0)
    y = 1 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta**2) * np.sin(wd * t + phi)
    return np.where(t_s >= 0, y, 0.0)


def step_run_series(
    *,
    dt_s: float = 1e-3,
    wn: float = 300.0,
    zeta: float = 0.5,
    steps: Sequence[tuple[float, int, float]] = (
        (0.01, 0, 1e-6),
        (0.16, 1, -1e-6),
        (0.31, 2, 3.49e-5),
    ),
    duration_s: float = 0.46,
    t0_ns: int = 1_700_000_000 * 10**9,
    ns: str = '/platform',
    quat_sign: float = 1.0,
    quat_scale: float = 1.0,
    frame_id: str = 'platform_base',
    old_volts: bool = False,
) -> dict[str, tuple[str, list[Message]]]:
    """Pose commands (absolute, cumulative) and a pose that follows each axis as a closed-form 2nd
    order.

    Voltage commands every 10th sample: VoltageCommand stamped with that sample, or (``old_volts``)
    the header-less Float64MultiArray of older bags.

    ``steps`` = (time s, axis, size); each axis responds to its own command changes by
    superposition of exact second-order step responses, so overshoot and settling of each step are
    known in closed form.
    """
    n = int(round(duration_s / dt_s))
    t = np.arange(n) * dt_s
    pose = np.zeros((n, 3))
    target = np.zeros(3)
    cmds: list[Message] = []
    for t_step, axis, size in steps:
        target = target.copy()
        target[axis] += size
        pose[:, axis] += size * second_order_step(t - t_step, wn=wn, zeta=zeta)
        stamp = t0_ns + int(round(t_step * 1e9))
        cmds.append((stamp, pose_msg(stamp, *target)))
    poses = [
        (
            t0_ns + int(round(tk * 1e9)),
            pose_msg(
                t0_ns + int(round(tk * 1e9)),
                *pose[k],
                quat=quaternion_x(pose[k, 2], sign=quat_sign, scale=quat_scale),
                frame_id=frame_id,
            ),
        )
        for k, tk in enumerate(t)
    ]
    stamps = [t0_ns + int(round(tk * 1e9)) for tk in t[::10]]
    volts = [
        (s, array_msg([5.0, 5.0, 5.0]) if old_volts else volts_msg(s, [5.0, 5.0, 5.0]))
        for s in stamps
    ]
    return {
        f'{ns}/pose_cmd': (POSE_T, cmds),
        f'{ns}/pose': (POSE_T, poses),
        f'{ns}/fine/voltage_cmd': (ARRAY_T if old_volts else VOLTS_T, volts),
    }
