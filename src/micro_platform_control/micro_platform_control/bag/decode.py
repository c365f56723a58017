"""Vectorised CDR decoders for the fixed-layout messages of our bags (numpy over the raw payload
bytes).

Each payload is XCDR1 plain CDR as ROS 2 writes it: a 4-byte encapsulation header (``00 01`` little
endian, ``00 00`` big endian, then two option bytes), then the fields, each aligned to its own size
**relative to the byte after the header**. Strings are a uint32 length (including the terminating
NUL) and the bytes.

``geometry_msgs/msg/PoseStamped``::

    int32 stamp.sec | uint32 stamp.nanosec | uint32 n | frame_id[n] | pad to 8 | float64 x 7

The frame_id length varies, so the float block starts at ``align8(12 + n)``: it is computed per
message from the length field, with numpy. Messages are grouped by (payload length, endianness) so
that each group is one rectangular ``(count, length)`` byte matrix.

``std_msgs/msg/Float64MultiArray``::

    uint32 n_dim | dim[n_dim] {string label, uint32 size, uint32 stride} | uint32 data_offset |
    uint32 n | pad to 8 | float64 x n

Messages without layout dimensions (the usual case) are decoded in bulk; a message with dimensions
has a variable layout and is decoded on its own (rare: the standard publishers leave the layout
empty).

``micro_platform_interfaces/msg/VoltageCommand`` (std_msgs/Header header, float64[3] volts)::

    int32 stamp.sec | uint32 stamp.nanosec | uint32 n | frame_id[n] | pad to 8 | float64 x 3

``sensor_msgs/msg/JointState``::

    header | uint32 n_names | {uint32 len | bytes | pad to 4} x n_names | uint32 n_pos | pad to 8 |
    float64 x n_pos | uint32 n_vel | pad to 8 | float64 x n_vel | uint32 n_eff | ...

When every message of a group has the same layout (the usual case: one frame_id, fixed names), each
field is one column slice of the group's byte matrix viewed as numbers (a fixed-layout CDR view);
otherwise the per-row offsets are gathered.

Bad messages are behaviour: a payload that is too short, not plain CDR, or does not fit its own
layout is skipped and counted in the result's ``skipped``; a message with the wrong number of
values is counted in ``dropped``. Nothing raises except a wrong type or encoding on the topic (a
wrong bag, not damage). Every result has ``concatenate(parts)``, so the reader can decode chunk by
chunk.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Sequence, TypeVar

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.bag.chunks import byte_matrix
from micro_platform_control.bag.reader import RawTopic
from micro_platform_control.errors import BagError

__all__ = [
    'PoseStampedArrays',
    'Float64MultiArrayArrays',
    'VoltageCommandArrays',
    'JointStateArrays',
    'decode_pose_stamped',
    'decode_float64_multiarray',
    'decode_voltage_command',
    'decode_joint_state',
    'normalise_type_name',
    'concatenate_fields',
    'POSE_STAMPED_TYPE',
    'FLOAT64_MULTIARRAY_TYPE',
    'VOLTAGE_COMMAND_TYPE',
    'JOINT_STATE_TYPE',
]

POSE_STAMPED_TYPE = 'geometry_msgs/msg/PoseStamped'
#: The header-less voltage array of bags recorded before the stamped VoltageCommand.
FLOAT64_MULTIARRAY_TYPE = 'std_msgs/msg/Float64MultiArray'
#: The stamped voltage command of the current contract.
VOLTAGE_COMMAND_TYPE = 'micro_platform_interfaces/msg/VoltageCommand'
JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'

_HEADER = 4  # encapsulation header bytes
if TYPE_CHECKING:
    from _typeshed import DataclassInstance

_T = TypeVar('_T', bound='DataclassInstance')


def normalise_type_name(name: str) -> str:
    """``pkg/msg/Type`` and ``pkg/Type`` both become ``pkg/msg/Type``."""
    parts = name.split('/')
    if len(parts) == 2:
        return f'{parts[0]}/msg/{parts[1]}'
    return name


def concatenate_fields(cls: type[_T], parts: Sequence[_T]) -> _T:
    """Join decoded parts of a dataclass (the ``concatenate`` of every result here): arrays along
    axis 0, integer counters summed."""
    values = {}
    for f in fields(cls):
        items = [getattr(p, f.name) for p in parts]
        values[f.name] = sum(items) if isinstance(items[0], int) else np.concatenate(items)
    return cls(**values)


@dataclass(frozen=True)
class PoseStampedArrays:
    """Decoded PoseStamped messages (the good ones, in the order of the topic's messages).

    Attributes
    ----------
    stamp_ns : ndarray of int64
        header.stamp as ns (sec * 1e9 + nanosec).
    log_time_ns : ndarray of int64
        MCAP log time (ns).
    position : ndarray, shape (n, 3)
        x, y, z (m).
    orientation : ndarray, shape (n, 4)
        Quaternion (x, y, z, w).
    skipped : int
        Malformed messages left out.
    """

    stamp_ns: NDArray[np.int64]
    log_time_ns: NDArray[np.int64]
    position: NDArray[np.float64]
    orientation: NDArray[np.float64]
    skipped: int = 0
    concatenate = classmethod(concatenate_fields)


@dataclass(frozen=True)
class Float64MultiArrayArrays:
    """Decoded Float64MultiArray messages with exactly ``width`` values each.

    Attributes
    ----------
    log_time_ns : ndarray of int64
    values : ndarray, shape (n, width)
    dropped : int
        Well-formed messages with another number of values, left out.
    skipped : int
        Malformed messages left out.
    """

    log_time_ns: NDArray[np.int64]
    values: NDArray[np.float64]
    dropped: int = 0
    skipped: int = 0
    concatenate = classmethod(concatenate_fields)


@dataclass(frozen=True)
class VoltageCommandArrays:
    """Decoded VoltageCommand messages: ``stamp_ns`` (the answered sample), ``log_time_ns``,
    ``volts`` (n, 3)."""

    stamp_ns: NDArray[np.int64]
    log_time_ns: NDArray[np.int64]
    volts: NDArray[np.float64]
    skipped: int = 0
    concatenate = classmethod(concatenate_fields)


@dataclass(frozen=True)
class JointStateArrays:
    """Decoded JointState messages with ``width`` positions: ``velocity`` is NaN where a message
    has none."""

    stamp_ns: NDArray[np.int64]
    log_time_ns: NDArray[np.int64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    dropped: int = 0
    skipped: int = 0
    concatenate = classmethod(concatenate_fields)


def _check_type(raw: RawTopic, expected: str) -> None:
    if normalise_type_name(raw.msgtype) != expected:
        raise BagError(
            f'topic {raw.topic} has type {raw.msgtype or "(no schema)"}, expected {expected}'
        )
    if raw.encoding != 'cdr':
        raise BagError(f'topic {raw.topic} uses message encoding {raw.encoding!r}, expected cdr')


class _Group:
    """Messages of equal (length, endianness): their indices, byte matrix and endianness, plus a
    ``good`` mask."""

    def __init__(self, idx: NDArray[np.intp], matrix: NDArray[np.uint8], end: str) -> None:
        self.idx, self.matrix, self.end = idx, matrix, end
        self.good = np.ones(idx.size, bool)

    @property
    def width(self) -> int:
        return int(self.matrix.shape[1])

    def read(self, offsets: NDArray[np.int64] | int, kind: str, count: int = 1) -> NDArray:
        """``count`` values of ``kind`` (e.g. 'u4', 'f8') at a per-row byte offset; rows whose
        field does not fit are marked bad (and read as zeros)."""
        dtype = np.dtype(f'{self.end}{kind}')
        size = dtype.itemsize * count
        rows = self.matrix.shape[0]
        off = np.broadcast_to(np.asarray(offsets, np.int64), (rows,))
        fits = (off >= 0) & (off + size <= self.width)
        self.good &= fits
        if rows and np.all(off == off[0]) and fits[0]:
            o = int(off[0])  # one layout for the whole group: a column slice
            block = np.ascontiguousarray(self.matrix[:, o : o + size])
        else:
            cols = np.where(fits, off, 0)[:, None] + np.arange(size)
            cols = np.minimum(cols, max(self.width - 1, 0))
            block = (
                np.ascontiguousarray(self.matrix[np.arange(rows)[:, None], cols])
                if self.width
                else np.zeros((rows, size), np.uint8)
            )
        return block.view(dtype).reshape(rows, count)


def _groups(raw: RawTopic) -> tuple[list[_Group], NDArray[np.bool_]]:
    """Split the messages into groups of equal (length, endianness); also the mask of messages that
    are too short or not plain CDR (bad before any field is read)."""
    groups: list[_Group] = []
    bad = np.zeros(raw.count, bool)
    if raw.count == 0:
        return groups, bad
    bad |= raw.lengths < _HEADER + 4
    at = np.where(bad, 0, raw.starts)
    if raw.data.size < 2:
        return groups, np.ones(raw.count, bool)
    first, kind = raw.data[at], raw.data[at + 1]
    bad |= (first != 0) | (kind > 1)
    key = raw.lengths * 2 + np.where(bad, 0, kind)
    ok = ~bad
    if ok.all() and key.min() == key.max():  # the usual case: one layout, one group, no sort
        values = key[:1]
    else:
        values = np.unique(key[ok])
    for value in values:
        idx = (
            np.flatnonzero(ok & (key == value))
            if values.size > 1 or not ok.all()
            else np.arange(raw.count)
        )
        groups.append(
            _Group(
                idx,
                byte_matrix(raw.data, raw.starts[idx], int(value // 2)),
                '<' if value % 2 else '>',
            )
        )
    return groups, bad


def _stamp_and_string(g: _Group) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """header.stamp (ns) and the offset just past header.frame_id (relative to the row start)."""
    sec = g.read(_HEADER, 'i4')[:, 0].astype(np.int64)
    nsec = g.read(_HEADER + 4, 'u4')[:, 0].astype(np.int64)
    name_len = g.read(_HEADER + 8, 'u4')[:, 0].astype(np.int64)
    return sec * 1_000_000_000 + nsec, _HEADER + 12 + name_len


def _align(offset: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    """Align an offset (relative to the row start) to ``n`` bytes relative to the byte after the
    header."""
    return _HEADER + (offset - _HEADER + n - 1) // n * n


def _collect(raw: RawTopic, bad: NDArray[np.bool_], groups: list[_Group]) -> NDArray[np.bool_]:
    """The mask of good messages after every group's field reads."""
    good = ~bad
    for g in groups:
        good[g.idx[~g.good]] = False
    return good


def decode_pose_stamped(raw: RawTopic) -> PoseStampedArrays:
    """Decode every ``geometry_msgs/msg/PoseStamped`` of a topic, vectorised (layout: module
    docstring).

    Raises
    ------
    BagError
        Wrong type or encoding on the topic (malformed messages are skipped and counted).
    """
    _check_type(raw, POSE_STAMPED_TYPE)
    n = raw.count
    stamp = np.zeros(n, np.int64)
    values = np.zeros((n, 7))
    groups, bad = _groups(raw)
    for g in groups:
        s, after = _stamp_and_string(g)
        floats = g.read(_align(after, 8), 'f8', 7)
        stamp[g.idx] = s
        values[g.idx] = floats
    good = _collect(raw, bad, groups)
    return PoseStampedArrays(
        stamp_ns=stamp[good],
        log_time_ns=raw.log_time_ns[good].astype(np.int64),
        position=values[good, :3],
        orientation=values[good, 3:],
        skipped=int(n - good.sum()),
    )


def decode_voltage_command(raw: RawTopic) -> VoltageCommandArrays:
    """Decode every ``micro_platform_interfaces/msg/VoltageCommand`` (header + float64[3] volts),
    vectorised."""
    _check_type(raw, VOLTAGE_COMMAND_TYPE)
    n = raw.count
    stamp = np.zeros(n, np.int64)
    volts = np.zeros((n, 3))
    groups, bad = _groups(raw)
    for g in groups:
        s, after = _stamp_and_string(g)
        stamp[g.idx] = s
        volts[g.idx] = g.read(_align(after, 8), 'f8', 3)
    good = _collect(raw, bad, groups)
    return VoltageCommandArrays(
        stamp_ns=stamp[good],
        log_time_ns=raw.log_time_ns[good].astype(np.int64),
        volts=volts[good],
        skipped=int(n - good.sum()),
    )


def decode_joint_state(raw: RawTopic, *, width: int = 3) -> JointStateArrays:
    """Decode every ``sensor_msgs/msg/JointState`` with ``width`` positions (velocity: ``width`` or
    none)."""
    _check_type(raw, JOINT_STATE_TYPE)
    n = raw.count
    stamp = np.zeros(n, np.int64)
    position = np.full((n, width), np.nan)
    velocity = np.full((n, width), np.nan)
    fitting = np.zeros(n, bool)
    groups, bad = _groups(raw)
    for g in groups:
        s, pos = _stamp_and_string(g)
        stamp[g.idx] = s
        pos = _align(pos, 4)
        n_names = g.read(pos, 'u4')[:, 0].astype(np.int64)
        pos = pos + 4
        longest = int(n_names.max()) if n_names.size else 0
        if longest > g.width // 4:
            g.good &= n_names <= g.width // 4
            longest = int(n_names[g.good].max()) if g.good.any() else 0
        for k in range(longest):
            has = n_names > k
            length = g.read(pos, 'u4')[:, 0].astype(np.int64)
            pos = np.where(has, _align(pos + 4 + np.where(has, length, 0), 4), pos)
        n_pos = g.read(pos, 'u4')[:, 0].astype(np.int64)
        pos = _align(pos + 4, 8)
        pos_ok = n_pos == width
        p = g.read(np.where(pos_ok, pos, _HEADER), 'f8', width)
        pos = pos + 8 * np.where(pos_ok, n_pos, 0)
        n_vel = g.read(pos, 'u4')[:, 0].astype(np.int64)
        vel_ok = pos_ok & (n_vel == width)
        v = g.read(np.where(vel_ok, _align(pos + 4, 8), _HEADER), 'f8', width)
        position[g.idx] = p
        velocity[g.idx] = np.where(vel_ok[:, None], v, np.nan)
        fitting[g.idx] = pos_ok & ((n_vel == 0) | (n_vel == width))
    good = _collect(raw, bad, groups)
    keep = good & fitting
    return JointStateArrays(
        stamp_ns=stamp[keep],
        log_time_ns=raw.log_time_ns[keep].astype(np.int64),
        position=position[keep],
        velocity=velocity[keep],
        dropped=int(np.sum(good & ~fitting)),
        skipped=int(n - good.sum()),
    )


def _decode_multiarray_one(payload: bytes) -> NDArray[np.float64] | None:
    """Decode one Float64MultiArray with layout dimensions (variable layout), plain struct; None if
    malformed."""
    end = '<' if payload[1] == 1 else '>'
    body = payload[_HEADER:]
    try:
        pos = 0
        (n_dim,) = struct.unpack_from(f'{end}I', body, pos)
        pos += 4
        if n_dim > len(body) // 12:
            return None
        for _ in range(n_dim):
            (n,) = struct.unpack_from(f'{end}I', body, pos)
            pos += 4 + n
            pos = (pos + 3) // 4 * 4
            pos += 8  # size, stride
        pos += 4  # data_offset
        (count,) = struct.unpack_from(f'{end}I', body, pos)
        pos += 4
        pos = (pos + 7) // 8 * 8
        if count > len(body) // 8:
            return None
        return np.asarray(struct.unpack_from(f'{end}{count}d', body, pos), dtype=float)
    except struct.error:
        return None


def decode_float64_multiarray(raw: RawTopic, *, width: int) -> Float64MultiArrayArrays:
    """Decode every ``std_msgs/msg/Float64MultiArray`` of a topic, keeping messages with ``width``
    values.

    Parameters
    ----------
    raw : RawTopic
    width : int, keyword-only
        Expected number of values (3 for the voltage command).

    Returns
    -------
    Float64MultiArrayArrays
        Messages with a different number of values are counted in ``dropped``, malformed ones in
        ``skipped``.

    Raises
    ------
    BagError
        Wrong type or encoding on the topic.
    """
    _check_type(raw, FLOAT64_MULTIARRAY_TYPE)
    n = raw.count
    values = np.full((n, width), np.nan)
    ok = np.zeros(n, bool)
    groups, bad = _groups(raw)
    wrong_width = np.zeros(n, bool)
    for g in groups:
        n_dim = g.read(_HEADER, 'u4')[:, 0]
        plain = n_dim == 0
        if np.any(plain):
            count = g.read(_HEADER + 8, 'u4')[:, 0]
            fits = plain & (count == width)
            wrong_width[g.idx[plain & (count != width) & g.good]] = True
            vals = g.read(np.where(fits, _HEADER + 16, _HEADER), 'f8', width)
            sel = fits & g.good
            values[g.idx[sel]] = vals[sel]
            ok[g.idx[sel]] = True
        for row in np.flatnonzero(~plain & g.good):
            k = int(g.idx[row])
            v = _decode_multiarray_one(raw.payload(k))
            if v is None:
                g.good[row] = False
            elif v.size == width:
                values[k] = v
                ok[k] = True
            else:
                wrong_width[k] = True
    good = _collect(raw, bad, groups)
    ok &= good
    return Float64MultiArrayArrays(
        log_time_ns=raw.log_time_ns[ok].astype(np.int64),
        values=values[ok],
        dropped=int(np.sum(wrong_width & good)),
        skipped=int(n - good.sum()),
    )
