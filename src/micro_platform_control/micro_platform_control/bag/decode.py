"""Vectorised CDR decoders for the fixed-layout messages of our bags (numpy over the raw payload bytes).

Each payload is XCDR1 plain CDR as ROS 2 writes it: a 4-byte encapsulation header (``00 01`` little endian,
``00 00`` big endian, then two option bytes), then the fields, each aligned to its own size **relative to
the byte after the header**. Strings are a uint32 length (including the terminating NUL) and the bytes.

``geometry_msgs/msg/PoseStamped``::

    int32 stamp.sec | uint32 stamp.nanosec | uint32 n | frame_id[n] | pad to 8 | float64 x 7

``micro_platform_interfaces/msg/VoltageCommand`` has the same header and then ``float64 x 3`` (the volts).

The frame_id length varies, so the float block starts at ``align8(12 + n)``: it is computed per message
from the length field, with numpy. Messages are grouped by (payload length, endianness) so that each
group is one rectangular ``(count, length)`` byte matrix.

``std_msgs/msg/Float64MultiArray``::

    uint32 n_dim | dim[n_dim] {string label, uint32 size, uint32 stride} | uint32 data_offset |
    uint32 n | pad to 8 | float64 x n

Messages without layout dimensions (the usual case) are decoded in bulk; a message with dimensions has
a variable layout and is decoded on its own (rare: the standard publishers leave the layout empty).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.bag.reader import RawTopic
from micro_platform_control.errors import BagError

__all__ = ['PoseStampedArrays', 'Float64MultiArrayArrays', 'VoltageCommandArrays', 'decode_pose_stamped',
           'decode_float64_multiarray', 'decode_voltage_command', 'normalise_type_name', 'VOLTAGE_COMMAND_TYPE',
           'FLOAT64_MULTIARRAY_TYPE']

#: The stamped voltage command of the current contract, and the header-less array of older bags.
VOLTAGE_COMMAND_TYPE = 'micro_platform_interfaces/msg/VoltageCommand'
FLOAT64_MULTIARRAY_TYPE = 'std_msgs/msg/Float64MultiArray'

_HEADER = 4  # encapsulation header bytes


def normalise_type_name(name: str) -> str:
    """``pkg/msg/Type`` and ``pkg/Type`` both become ``pkg/msg/Type``."""
    parts = name.split('/')
    if len(parts) == 2:
        return f'{parts[0]}/msg/{parts[1]}'
    return name


@dataclass(frozen=True)
class PoseStampedArrays:
    """Decoded PoseStamped messages (in the order of the topic's messages).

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
    """

    stamp_ns: NDArray[np.int64]
    log_time_ns: NDArray[np.int64]
    position: NDArray[np.float64]
    orientation: NDArray[np.float64]


@dataclass(frozen=True)
class Float64MultiArrayArrays:
    """Decoded Float64MultiArray messages with exactly ``width`` values each.

    Attributes
    ----------
    log_time_ns : ndarray of int64
    values : ndarray, shape (n, width)
    """

    log_time_ns: NDArray[np.int64]
    values: NDArray[np.float64]


@dataclass(frozen=True)
class VoltageCommandArrays:
    """Decoded VoltageCommand messages (in the order of the topic's messages).

    Attributes
    ----------
    stamp_ns : ndarray of int64
        header.stamp as ns: the stamp of the sample each command answers.
    log_time_ns : ndarray of int64
    volts : ndarray, shape (n, 3)
    """

    stamp_ns: NDArray[np.int64]
    log_time_ns: NDArray[np.int64]
    volts: NDArray[np.float64]


def _check_type(raw: RawTopic, expected: str) -> None:
    if normalise_type_name(raw.msgtype) != expected:
        raise BagError(f'topic {raw.topic} has type {raw.msgtype or "(no schema)"}, expected {expected}')
    if raw.encoding != 'cdr':
        raise BagError(f'topic {raw.topic} uses message encoding {raw.encoding!r}, expected cdr')


def _groups(raw: RawTopic) -> list[tuple[NDArray[np.intp], NDArray[np.uint8], str]]:
    """Split the messages into groups of equal (length, endianness): (indices, byte matrix, '<' or '>')."""
    out: list[tuple[NDArray[np.intp], NDArray[np.uint8], str]] = []
    if raw.count == 0:
        return out
    too_short = np.flatnonzero(raw.lengths < _HEADER + 4)
    if too_short.size:
        k = int(too_short[0])
        raise BagError(f'topic {raw.topic}: message {k} is only {int(raw.lengths[k])} bytes long (corrupt)')
    kind = raw.data[raw.starts + 1]
    if np.any(raw.data[raw.starts] != 0) or np.any(kind > 1):
        k = int(np.flatnonzero((raw.data[raw.starts] != 0) | (kind > 1))[0])
        raise BagError(f'topic {raw.topic}: message {k} is not plain CDR (encapsulation '
                       f'{raw.payload(k)[:2].hex()}, expected 0000 or 0001)')
    key = raw.lengths * 2 + kind
    for value in np.unique(key):
        idx = np.flatnonzero(key == value)
        length = int(value // 2)
        matrix = raw.data[raw.starts[idx, None] + np.arange(length)]
        out.append((idx, matrix, '<' if value % 2 else '>'))
    return out


def _field(matrix: NDArray[np.uint8], offsets: NDArray[np.int64], dtype: str, count: int = 1) -> NDArray:
    """Read ``count`` values of ``dtype`` at a per-row byte offset (offsets relative to the matrix row)."""
    size = np.dtype(dtype).itemsize
    cols = offsets[:, None] + np.arange(size * count)
    if cols.size and int(cols.max()) >= matrix.shape[1]:
        raise BagError('message shorter than its own layout says (corrupt payload)')
    rows = np.arange(matrix.shape[0])[:, None]
    return np.ascontiguousarray(matrix[rows, cols]).view(dtype).reshape(matrix.shape[0], count)


def _decode_header_floats(raw: RawTopic, type_name: str, count: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Stamps (ns) and the ``count`` float64 after a std_msgs/Header of every message (module docstring)."""
    _check_type(raw, type_name)
    n = raw.count
    stamp = np.zeros(n, np.int64)
    values = np.zeros((n, count))
    for idx, matrix, end in _groups(raw):
        rows = matrix.shape[0]
        zero = np.zeros(rows, np.int64)
        sec = _field(matrix, zero + _HEADER, f'{end}i4')[:, 0].astype(np.int64)
        nsec = _field(matrix, zero + _HEADER + 4, f'{end}u4')[:, 0].astype(np.int64)
        name_len = _field(matrix, zero + _HEADER + 8, f'{end}u4')[:, 0].astype(np.int64)
        body = 12 + name_len
        float_at = _HEADER + (body + 7) // 8 * 8
        if np.any(float_at + 8 * count > matrix.shape[1]):
            k = int(idx[np.flatnonzero(float_at + 8 * count > matrix.shape[1])[0]])
            raise BagError(f'topic {raw.topic}: message {k} is too short for a {type_name.rsplit("/", 1)[-1]} '
                           f'({int(raw.lengths[k])} bytes)')
        stamp[idx] = sec * 1_000_000_000 + nsec
        values[idx] = _field(matrix, float_at, f'{end}f8', count).astype(float)
    return stamp, values


def decode_pose_stamped(raw: RawTopic) -> PoseStampedArrays:
    """Decode every ``geometry_msgs/msg/PoseStamped`` of a topic, vectorised (layout: module docstring).

    Raises
    ------
    BagError
        Wrong type or encoding on the topic, or a payload that does not fit the layout.
    """
    stamp, values = _decode_header_floats(raw, 'geometry_msgs/msg/PoseStamped', 7)
    return PoseStampedArrays(stamp_ns=stamp, log_time_ns=raw.log_time_ns.copy(), position=values[:, :3],
                             orientation=values[:, 3:])


def decode_voltage_command(raw: RawTopic) -> VoltageCommandArrays:
    """Decode every ``micro_platform_interfaces/msg/VoltageCommand`` of a topic (layout: module docstring).

    Raises
    ------
    BagError
        Wrong type or encoding on the topic, or a payload that does not fit the layout.
    """
    stamp, values = _decode_header_floats(raw, VOLTAGE_COMMAND_TYPE, 3)
    return VoltageCommandArrays(stamp_ns=stamp, log_time_ns=raw.log_time_ns.copy(), volts=values)


def _decode_multiarray_one(payload: bytes, topic: str, index: int) -> NDArray[np.float64]:
    """Decode one Float64MultiArray with layout dimensions (variable layout), plain struct."""
    end = '<' if payload[1] == 1 else '>'
    body = payload[_HEADER:]
    try:
        pos = 0
        (n_dim,) = struct.unpack_from(f'{end}I', body, pos)
        pos += 4
        for _ in range(n_dim):
            (n,) = struct.unpack_from(f'{end}I', body, pos)
            pos += 4 + n
            pos = (pos + 3) // 4 * 4
            pos += 8  # size, stride
        pos += 4  # data_offset
        (count,) = struct.unpack_from(f'{end}I', body, pos)
        pos += 4
        pos = (pos + 7) // 8 * 8
        return np.asarray(struct.unpack_from(f'{end}{count}d', body, pos), dtype=float)
    except struct.error:
        raise BagError(f'topic {topic}: message {index} is too short for a Float64MultiArray') from None


def decode_float64_multiarray(raw: RawTopic, *, width: int) -> Float64MultiArrayArrays:
    """Decode every ``std_msgs/msg/Float64MultiArray`` of a topic, keeping messages with ``width`` values.

    Parameters
    ----------
    raw : RawTopic
    width : int, keyword-only
        Expected number of values (3 for the voltage command).

    Returns
    -------
    Float64MultiArrayArrays
        Messages with a different number of values are dropped (the caller may warn: see ``dropped``).

    Raises
    ------
    BagError
        Wrong type or encoding, or a payload that does not fit the layout.
    """
    _check_type(raw, FLOAT64_MULTIARRAY_TYPE)
    n = raw.count
    values = np.full((n, width), np.nan)
    ok = np.zeros(n, bool)
    for idx, matrix, end in _groups(raw):
        rows = matrix.shape[0]
        zero = np.zeros(rows, np.int64)
        n_dim = _field(matrix, zero + _HEADER, f'{end}u4')[:, 0]
        plain = n_dim == 0
        if np.any(plain) and matrix.shape[1] >= _HEADER + 12:
            sub = matrix[plain]
            zsub = np.zeros(sub.shape[0], np.int64)
            count = _field(sub, zsub + _HEADER + 8, f'{end}u4')[:, 0]
            good = (count == width) & (sub.shape[1] >= _HEADER + 16 + 8 * width)
            if np.any(good):
                vals = _field(sub[good], zsub[good] + _HEADER + 16, f'{end}f8', width).astype(float)
                target = idx[plain][good]
                values[target] = vals
                ok[target] = True
        for k in idx[~plain] if np.any(~plain) else []:
            v = _decode_multiarray_one(raw.payload(int(k)), raw.topic, int(k))
            if v.size == width:
                values[k] = v
                ok[k] = True
    return Float64MultiArrayArrays(log_time_ns=raw.log_time_ns[ok].copy(), values=values[ok])
