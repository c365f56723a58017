"""Coarse axes in a bag: ``coarse/state`` and ``coarse/position_cmd`` decoded, and the axes
identified from them.

``coarse/state`` is sensor_msgs/msg/JointState (names ``coarse_1..3``, position m, velocity m/s,
stamp = sample time); ``coarse/position_cmd`` is micro_platform_interfaces/msg/CoarseCommand (stamp
= the sample the set-point is for, ``position[3]`` m, ``velocity[3]`` m/s). Both are decoded here
from their CDR payloads (XCDR1, alignment relative to the byte after the 4-byte encapsulation
header), one message at a time: the layouts are variable (strings, sequences) and coarse topics are
small.

:func:`identify_coarse_from_bag` runs :func:`coarse.identify_axis` on each axis.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.bag.reader import RawTopic, read_raw_bag
from micro_platform_control.coarse import IdentifiedAxis, identify_axis
from micro_platform_control.errors import BagError, InvalidInputError

__all__ = [
    'CoarseRecord',
    'decode_joint_state',
    'decode_coarse_command',
    'load_coarse',
    'identify_coarse_from_bag',
    'COARSE_NAMES',
]

#: JointState names of the coarse axes, in leg order.
COARSE_NAMES: tuple[str, str, str] = ('coarse_1', 'coarse_2', 'coarse_3')


class _Cdr:
    """Sequential XCDR1 reader over one payload."""

    def __init__(self, payload: bytes) -> None:
        if len(payload) < 4:
            raise BagError('CDR payload shorter than its encapsulation header')
        self.little = payload[1] == 1
        self.buf = payload
        self.pos = 4
        self.prefix = '<' if self.little else '>'

    def _align(self, n: int) -> None:
        rel = self.pos - 4
        self.pos += (-rel) % n

    def read(self, fmt: str, size: int, count: int = 1) -> tuple:
        self._align(size)
        end = self.pos + size * count
        if end > len(self.buf):
            raise BagError('CDR payload ends inside a field')
        values = struct.unpack_from(f'{self.prefix}{count}{fmt}', self.buf, self.pos)
        self.pos = end
        return values

    def string(self) -> str:
        (n,) = self.read('I', 4)
        end = self.pos + n
        if end > len(self.buf):
            raise BagError('CDR payload ends inside a string')
        text = self.buf[self.pos : end].rstrip(b'\0').decode('utf-8', 'replace')
        self.pos = end
        return text

    def stamp_ns(self) -> int:
        (sec,) = self.read('i', 4)
        (nsec,) = self.read('I', 4)
        return int(sec) * 1_000_000_000 + int(nsec)

    def float_sequence(self) -> tuple[float, ...]:
        (n,) = self.read('I', 4)
        return self.read('d', 8, n) if n else ()


def decode_joint_state(
    payload: bytes,
) -> tuple[int, list[str], tuple[float, ...], tuple[float, ...]]:
    """(stamp ns, names, positions, velocities) of one sensor_msgs/msg/JointState payload."""
    r = _Cdr(payload)
    stamp = r.stamp_ns()
    r.string()  # frame_id
    (n,) = r.read('I', 4)
    names = [r.string() for _ in range(n)]
    position = r.float_sequence()
    velocity = r.float_sequence()
    return stamp, names, position, velocity


def decode_coarse_command(payload: bytes) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
    """(stamp ns, position[3], velocity[3]) of one micro_platform_interfaces/msg/CoarseCommand
    payload."""
    r = _Cdr(payload)
    stamp = r.stamp_ns()
    r.string()
    return stamp, r.read('d', 8, 3), r.read('d', 8, 3)


@dataclass
class CoarseRecord:
    """Coarse topics of one bag: state (n, 3) at ``state_t_s``, set-points (m, 3) at ``cmd_t_s`` (s
    from ``t0_ns``)."""

    state_t_s: NDArray[np.float64]
    position_m: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64]
    cmd_t_s: NDArray[np.float64]
    cmd_position_m: NDArray[np.float64]
    cmd_velocity_m_s: NDArray[np.float64]
    warnings: list[str]
    t0_ns: int = 0


def _decode_state(
    raw: RawTopic, warnings: list[str]
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    stamps, pos, vel = [], [], []
    skipped = 0
    for i in range(raw.count):
        try:
            stamp, names, p, v = decode_joint_state(raw.payload(i))
            order = [names.index(n) for n in COARSE_NAMES]
            row_p = [p[j] for j in order]
            row_v = [v[j] for j in order] if len(v) == len(p) else [np.nan] * 3
        except (BagError, ValueError, IndexError):
            skipped += 1
            continue
        stamps.append(stamp if stamp > 0 else int(raw.log_time_ns[i]))
        pos.append(row_p)
        vel.append(row_v)
    if skipped:
        warnings.append(f'{raw.topic}: skipped {skipped} message(s) without coarse_1..3 positions')
    return (
        np.asarray(stamps, np.int64),
        np.asarray(pos, float).reshape(-1, 3),
        np.asarray(vel, float).reshape(-1, 3),
    )


def load_coarse(path: str | Path, *, namespace: str = '/platform') -> CoarseRecord:
    """Read ``coarse/state`` and ``coarse/position_cmd`` of a bag.

    Raises
    ------
    BagError
        If ``coarse/state`` is missing or empty (the message names the topics the bag has).
    """
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    state_topic, cmd_topic = f'{ns}/coarse/state', f'{ns}/coarse/position_cmd'
    raw = read_raw_bag(path, topics=(state_topic, cmd_topic))
    warnings = list(raw.warnings)
    if state_topic not in raw.topics:
        listing = ', '.join(sorted(raw.channel_types)) or '(none)'
        raise BagError(f'{raw.path}: missing topic {state_topic} (the bag has: {listing})')
    s_ns, pos, vel = _decode_state(raw.topics[state_topic], warnings)
    if s_ns.size == 0:
        raise BagError(f'{raw.path}: topic {state_topic} has no usable messages')
    c_ns = np.zeros(0, np.int64)
    cpos = cvel = np.zeros((0, 3))
    if cmd_topic in raw.topics:
        rows = []
        for i in range(raw.topics[cmd_topic].count):
            try:
                stamp, p, v = decode_coarse_command(raw.topics[cmd_topic].payload(i))
            except BagError:
                continue
            rows.append(
                (stamp if stamp > 0 else int(raw.topics[cmd_topic].log_time_ns[i]), *p, *v)
            )
        if rows:
            arr = np.asarray(rows, dtype=object)
            c_ns = arr[:, 0].astype(np.int64)
            cpos = arr[:, 1:4].astype(float)
            cvel = arr[:, 4:7].astype(float)
    order = np.argsort(s_ns, kind='stable')
    corder = np.argsort(c_ns, kind='stable')
    t0 = int(min(s_ns.min(), c_ns.min() if c_ns.size else s_ns.min()))
    state_t_s = ((s_ns[order] - t0) * 1e-9).astype(np.float64)
    cmd_t_s = ((c_ns[corder] - t0) * 1e-9).astype(np.float64)
    return CoarseRecord(
        state_t_s=state_t_s,
        position_m=pos[order],
        velocity_m_s=vel[order],
        cmd_t_s=cmd_t_s,
        cmd_position_m=cpos[corder],
        cmd_velocity_m_s=cvel[corder],
        warnings=warnings,
        t0_ns=t0,
    )


def identify_coarse_from_bag(
    path: str | Path, *, namespace: str = '/platform'
) -> list[IdentifiedAxis]:
    """:func:`coarse.identify_axis` for each of the three axes of a recorded run.

    Raises
    ------
    BagError
        Missing topics, or no set-points (``coarse/position_cmd``) to identify the loop against.
    InvalidInputError
        From the fit (too few samples, no unsaturated motion).
    """
    rec = load_coarse(path, namespace=namespace)
    if rec.cmd_t_s.size == 0:
        raise BagError(
            f'{path}: no coarse/position_cmd messages: the loop cannot be identified without its '
            'set-points'
        )
    out = []
    for leg in range(3):
        try:
            out.append(
                identify_axis(
                    rec.state_t_s,
                    rec.position_m[:, leg],
                    rec.velocity_m_s[:, leg],
                    cmd_t_s=rec.cmd_t_s,
                    cmd_position_m=rec.cmd_position_m[:, leg],
                    cmd_velocity_m_s=rec.cmd_velocity_m_s[:, leg],
                )
            )
        except InvalidInputError as exc:
            raise InvalidInputError(f'coarse axis {leg + 1}: {exc}') from None
    return out
