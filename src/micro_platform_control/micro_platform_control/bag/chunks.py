"""Where the messages of one decompressed chunk are: from its MessageIndex records, checked, else
by a walk.

A chunk's records are ``opcode u8 | length u64 | body`` back to back. The MessageIndex records
written after the chunk give, per channel, ``(log_time, offset)`` of every Message record in it.
They are not covered by the chunk CRC, so before they are used they must describe the (CRC-checked)
records *exactly*:

* every offset points at a Message record (opcode 0x05) of that channel with that log time;
* the Message records do not overlap, in offset order;
* the bytes between them hold only complete non-Message records (Schema, Channel, ...), walked one
  by one.

Then the index is the chunk's complete message list and the result equals a record-by-record walk.
If any check fails the chunk is walked instead (one ``struct.unpack_from`` per record) and the
mismatch is returned so the caller can report it. Everything per message is numpy; only the
non-Message records are visited in Python.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.bag.records import MESSAGE_FIXED, OP

__all__ = [
    'ChunkMessages',
    'PADDING',
    'locate_messages',
    'walk_records',
    'byte_matrix',
    'u64_at',
    'u16_at',
]

_PREFIX = struct.Struct('<BQ')


@dataclass
class ChunkMessages:
    """The Message records of one chunk (or of a batch of chunks side by side), per channel, in
    record order.

    Attributes
    ----------
    records : ndarray of uint8
        The decompressed records (with zero padding after them).
    channels : dict of int to (log_time, data_start, data_length)
        Per channel id: log times (ns, from the records themselves), payload offsets in ``records``
        and payload lengths, int64 arrays in record order.
    others : list of (opcode, body offset, body length)
        The non-Message records (Schema and Channel records may live inside chunks).
    """

    records: NDArray[np.uint8]
    channels: dict[int, tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]]
    others: list[tuple[int, int, int]]

    @property
    def count(self) -> int:
        """Number of messages."""
        return sum(int(t.size) for t, _, _ in self.channels.values())


#: Zero bytes after the records in the buffer :func:`locate_messages` works on (room for the views
#: of _at).
PADDING = 16
#: Bytes of a Message record read to check it: opcode, length, channel id, sequence, log time.
_HEAD = 9 + 2 + 4 + 8


def _at(padded: NDArray[np.uint8], offsets: NDArray[np.int64], kind: str) -> NDArray:
    """The number of type ``kind`` at each byte offset, without an index matrix: a zero-copy view
    whose element [r, q] is the number at byte ``size q + r``, indexed once. ``padded`` ends in
    :data:`PADDING` spare bytes and every offset leaves room for the number before them."""
    size = np.dtype(kind).itemsize
    rows = padded.size // size - 1
    if offsets.size == 0 or rows <= 0:
        return np.zeros(offsets.size, kind)
    view = np.ndarray((size, rows), dtype=kind, buffer=padded, offset=0, strides=(1, size))
    return view[offsets % size, offsets // size]


def u64_at(arr: NDArray[np.uint8], offsets: NDArray[np.int64]) -> NDArray[np.uint64]:
    """Little-endian u64 at each byte offset (vectorised gather)."""
    return _at(arr, offsets, '<u8')


def u16_at(arr: NDArray[np.uint8], offsets: NDArray[np.int64]) -> NDArray[np.uint16]:
    """Little-endian u16 at each byte offset."""
    return _at(arr, offsets, '<u2')


def byte_matrix(
    data: NDArray[np.uint8], starts: NDArray[np.int64], length: int
) -> NDArray[np.uint8]:
    """``data[s:s+length]`` for each start as rows of a matrix (every row in bounds). Runs of
    equally spaced starts (the messages of a fixed-rate topic interleaved with others of fixed
    size) are copied from strided views; irregular starts are gathered."""
    n = starts.size
    if n == 0 or length == 0:
        return np.zeros((n, length), np.uint8)
    if n > 2 and data.flags.c_contiguous:
        step = np.diff(starts)
        breaks = np.flatnonzero(step[1:] != step[:-1]) + 1
        if breaks.size * 8 < n:
            out = np.empty((n, length), np.uint8)
            edges = np.concatenate([[0], breaks, [n]])
            for a, b in zip(edges[:-1].tolist(), edges[1:].tolist()):
                stride = int(step[a]) if a < n - 1 else 1
                if (
                    b - a == 1
                    or stride <= 0
                    or int(starts[a]) + (b - a - 1) * stride + length > data.size
                ):
                    out[a:b] = data[starts[a:b, None] + np.arange(length)]
                    continue
                out[a:b] = np.ndarray(
                    (b - a, length),
                    np.uint8,
                    buffer=data,
                    offset=int(starts[a]),
                    strides=(stride, 1),
                )
            return out
    return data[starts[:, None] + np.arange(length)]


def walk_records(
    buf: bytes | memoryview, start: int = 0, end: int | None = None
) -> tuple[list[int], list[int], list[tuple[int, int, int]], int]:
    """Walk records in ``buf[start:end]``: Message record offsets and body lengths, the other
    records, and where the walk stopped (``end`` unless the last record is incomplete)."""
    unpack = _PREFIX.unpack_from
    end = len(buf) if end is None else end
    offsets: list[int] = []
    lengths: list[int] = []
    others: list[tuple[int, int, int]] = []
    pos = start
    while pos + 9 <= end:
        opcode, length = unpack(buf, pos)
        if pos + 9 + length > end:
            break
        if opcode == OP.MESSAGE:
            offsets.append(pos)
            lengths.append(length)
        else:
            others.append((opcode, pos + 9, length))
        pos += 9 + length
    return offsets, lengths, others, pos


def _from_walk(
    records: bytes | memoryview, arr: NDArray[np.uint8]
) -> tuple[ChunkMessages, str | None]:
    offsets, lengths, others, stop = walk_records(records)
    problem = None
    if stop != len(records):
        problem = f'records end in an incomplete record at byte {stop} of {len(records)}'
    off = np.asarray(offsets, np.int64)
    body = np.asarray(lengths, np.int64)
    short = body < MESSAGE_FIXED
    if short.any():
        problem = (
            problem or f'{int(short.sum())} message record(s) shorter than their fixed fields'
        )
        off, body = off[~short], body[~short]
    channels: dict[int, tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]] = {}
    if off.size:
        channel = u16_at(arr, off + 9).astype(np.int64)
        log_time = u64_at(arr, off + 15).astype(np.int64)
        for cid in np.unique(channel).tolist():
            sel = channel == cid
            channels[cid] = (
                log_time[sel],
                off[sel] + 9 + MESSAGE_FIXED,
                body[sel] - MESSAGE_FIXED,
            )
    return ChunkMessages(arr, channels, others), problem


def _check_index(
    records: bytes | memoryview, arr: NDArray[np.uint8], indexes: dict[int, NDArray]
) -> tuple[ChunkMessages | None, str]:
    """The messages per the index if it describes the records exactly (module docstring), else
    (None, why).

    Per channel, the first bytes of every indexed record (opcode, length, channel, log time) are
    copied as one byte matrix (strided runs, :func:`byte_matrix`) and compared with the index; then
    all records are put in offset order once to check that they do not overlap and that only whole
    non-Message records lie between them.
    """
    n = len(records)
    channels: dict[int, tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]] = {}
    starts, ends = [], []
    for cid, entries in indexes.items():
        if entries.size == 0:
            continue
        off = entries['offset'].astype(np.int64)
        times = entries['log_time']
        if off.size > 1 and np.any(off[1:] <= off[:-1]):
            order = np.argsort(
                off, kind='stable'
            )  # an index in log-time order: record order instead
            off, times = off[order], times[order]
            if np.any(off[1:] == off[:-1]):
                return None, 'an offset is listed twice'
        if int(off[0]) < 0 or int(off[-1]) > n - _HEAD:
            return None, 'an offset points outside the records'
        head = byte_matrix(arr, off, _HEAD)
        if np.any(head[:, 0] != OP.MESSAGE):
            return None, 'an offset does not point at a message record'
        body = np.ascontiguousarray(head[:, 1:9]).view('<u8').ravel()
        if np.any(body < MESSAGE_FIXED) or np.any(body > n):
            return None, 'a message record has an impossible length'
        if np.any(np.ascontiguousarray(head[:, 9:11]).view('<u2').ravel() != cid):
            return None, 'an indexed message belongs to another channel'
        if np.any(np.ascontiguousarray(head[:, 15:23]).view('<u8').ravel() != times):
            return None, 'an indexed log time differs from the message record'
        body = body.astype(np.int64)
        end = off + 9 + body
        if int(end.max()) > n:
            return None, 'a message record runs past the records'
        channels[cid] = (times.astype(np.int64), off + 9 + MESSAGE_FIXED, body - MESSAGE_FIXED)
        starts.append(off)
        ends.append(end)
    if starts:
        off = np.concatenate(starts)
        end = np.concatenate(ends)
        order = np.argsort(off, kind='stable')
        off, end = off[order], end[order]
        if np.any(end[:-1] > off[1:]):
            return None, 'message records overlap'
        gap_start = np.concatenate([[0], end])
        gap_end = np.concatenate([off, [n]])
    else:
        gap_start, gap_end = np.array([0]), np.array([n])
    others: list[tuple[int, int, int]] = []
    for g in np.flatnonzero(gap_end > gap_start):
        a, b = int(gap_start[g]), int(gap_end[g])
        msgs, _, gap_others, stop = walk_records(records, a, b)
        if msgs or stop != b:
            return None, 'the records hold messages the index does not list'
        others.extend(gap_others)
    return ChunkMessages(arr, channels, others), ''


def locate_messages(
    records: bytes | memoryview,
    indexes: dict[int, NDArray] | None,
    *,
    padded: NDArray[np.uint8] | None = None,
) -> tuple[ChunkMessages, str | None]:
    """The messages of one chunk's records (module docstring).

    Parameters
    ----------
    records : bytes-like
        Decompressed chunk records, CRC already checked by the caller.
    indexes : dict of int to ndarray, or None
        The chunk's MessageIndex entries per channel (:func:`records.parse_message_indexes`); None
        or empty if the chunk has none (then it is walked).

    padded : ndarray of uint8, optional, keyword-only
        The records already copied into an array with :data:`PADDING` zero bytes after them (saves
        a copy).

    Returns
    -------
    (messages, problem)
        ``problem`` is None, or why the index was not used (the chunk was walked) or why the walk
        stopped.
    """
    if padded is None:
        arr = np.zeros(len(records) + PADDING, np.uint8)
        arr[: len(records)] = np.frombuffer(records, np.uint8)
    else:
        arr = padded
    if indexes:
        found, why = _check_index(records, arr, indexes)
        if found is not None:
            return found, None
        walked, problem = _from_walk(records, arr)
        return (
            walked,
            f'its message index does not match its records ({why}); read it record by record'
            + (f', and {problem}' if problem else ''),
        )
    return _from_walk(records, arr)
