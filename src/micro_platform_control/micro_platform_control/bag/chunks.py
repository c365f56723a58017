"""Where the messages of one decompressed chunk are: from its MessageIndex records, checked, else by a walk.

A chunk's records are ``opcode u8 | length u64 | body`` back to back. The MessageIndex records written after
the chunk give, per channel, ``(log_time, offset)`` of every Message record in it. They are not covered by
the chunk CRC, so before they are used they must describe the (CRC-checked) records *exactly*:

* every offset points at a Message record (opcode 0x05) of that channel with that log time;
* the Message records do not overlap, in offset order;
* the bytes between them hold only complete non-Message records (Schema, Channel, ...), walked one by one.

Then the index is the chunk's complete message list and the result equals a record-by-record walk. If any
check fails the chunk is walked instead (one ``struct.unpack_from`` per record) and the mismatch is returned
so the caller can report it. Everything per message is numpy; only the non-Message records are visited in
Python.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.bag.records import MESSAGE_FIXED, OP

__all__ = ['ChunkMessages', 'locate_messages', 'walk_records', 'u64_at', 'u16_at']

_PREFIX = struct.Struct('<BQ')


@dataclass
class ChunkMessages:
    """The Message records of one chunk, in record order.

    Attributes
    ----------
    records : ndarray of uint8
        The decompressed records (a view, not a copy).
    channel : ndarray of int64
        Channel id of each message.
    log_time : ndarray of int64
        Log time (ns) of each message, read from the record itself.
    data_start, data_length : ndarray of int64
        Payload offset in ``records`` and length.
    others : list of (opcode, body offset, body length)
        The non-Message records (Schema and Channel records may live inside chunks).
    """

    records: NDArray[np.uint8]
    channel: NDArray[np.int64]
    log_time: NDArray[np.int64]
    data_start: NDArray[np.int64]
    data_length: NDArray[np.int64]
    others: list[tuple[int, int, int]]


#: Zero bytes after the records in the buffer :func:`locate_messages` works on (room for the views of _at).
PADDING = 16


def _at(padded: NDArray[np.uint8], offsets: NDArray[np.int64], kind: str) -> NDArray:
    """The number of type ``kind`` at each byte offset, without an index matrix: a zero-copy view whose element
    [r, q] is the number at byte ``size q + r``, indexed once. ``padded`` ends in :data:`PADDING` spare bytes
    and every offset leaves room for the number before them."""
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


def walk_records(buf: bytes | memoryview, start: int = 0, end: int | None = None
                 ) -> tuple[list[int], list[int], list[tuple[int, int, int]], int]:
    """Walk records in ``buf[start:end]``: Message record offsets and body lengths, the other records, and
    where the walk stopped (``end`` unless the last record is incomplete)."""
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


def _from_walk(records: bytes | memoryview, arr: NDArray[np.uint8]) -> tuple[ChunkMessages, str | None]:
    offsets, lengths, others, stop = walk_records(records)
    problem = None
    if stop != len(records):
        problem = f'records end in an incomplete record at byte {stop} of {len(records)}'
    off = np.asarray(offsets, np.int64)
    body = np.asarray(lengths, np.int64)
    short = body < MESSAGE_FIXED
    if short.any():
        problem = problem or f'{int(short.sum())} message record(s) shorter than their fixed fields'
        off, body = off[~short], body[~short]
    return _messages(arr, off, body, others), problem


def _messages(arr: NDArray[np.uint8], off: NDArray[np.int64], body: NDArray[np.int64],
              others: list[tuple[int, int, int]], channel: NDArray[np.int64] | None = None,
              log_time: NDArray[np.int64] | None = None) -> ChunkMessages:
    if off.size == 0:
        z = np.zeros(0, np.int64)
        return ChunkMessages(arr, z, z, z, z, others)
    channel = u16_at(arr, off + 9).astype(np.int64) if channel is None else channel
    log_time = u64_at(arr, off + 15).astype(np.int64) if log_time is None else log_time
    return ChunkMessages(arr, channel, log_time, off + 9 + MESSAGE_FIXED, body - MESSAGE_FIXED, others)


def _check_index(records: bytes | memoryview, arr: NDArray[np.uint8], indexes: dict[int, NDArray]
                 ) -> tuple[ChunkMessages | None, str]:
    """The messages per the index if it describes the records exactly (module docstring), else (None, why)."""
    n = len(records)
    parts = [(cid, e) for cid, e in indexes.items() if e.size]
    if not parts:
        off = np.zeros(0, np.int64)
        cid_arr = off
        idx_time = np.zeros(0, np.uint64)
    else:
        off = np.concatenate([e['offset'] for _, e in parts]).astype(np.int64)
        cid_arr = np.concatenate([np.full(e.size, cid, np.int64) for cid, e in parts])
        idx_time = np.concatenate([e['log_time'] for _, e in parts])
    if off.size:
        if int(off.min()) < 0 or int(off.max()) > n - 9 - MESSAGE_FIXED:
            return None, 'an offset points outside the records'
        order = np.argsort(off, kind='stable')
        off, cid_arr, idx_time = off[order], cid_arr[order], idx_time[order]
        if np.any(arr[off] != OP.MESSAGE):
            return None, 'an offset does not point at a message record'
        body = u64_at(arr, off + 1)
        if np.any(body < MESSAGE_FIXED) or np.any(body > n):
            return None, 'a message record has an impossible length'
        body = body.astype(np.int64)
        ends = off + 9 + body
        if int(ends[-1]) > n or np.any(ends[:-1] > off[1:]):
            return None, 'message records overlap or run past the records'
        if np.any(u16_at(arr, off + 9).astype(np.int64) != cid_arr):
            return None, 'an indexed message belongs to another channel'
        if np.any(u64_at(arr, off + 15) != idx_time):
            return None, 'an indexed log time differs from the message record'
        gap_start = np.concatenate([[0], ends])
        gap_end = np.concatenate([off, [n]])
    else:
        body = off
        gap_start, gap_end = np.array([0]), np.array([n])
    others: list[tuple[int, int, int]] = []
    for g in np.flatnonzero(gap_end > gap_start):
        a, b = int(gap_start[g]), int(gap_end[g])
        msgs, _, gap_others, stop = walk_records(records, a, b)
        if msgs or stop != b:
            return None, 'the records hold messages the index does not list'
        others.extend(gap_others)
    return _messages(arr, off, body, others, cid_arr, idx_time.astype(np.int64)), ''


def locate_messages(records: bytes | memoryview, indexes: dict[int, NDArray] | None, *,
                    padded: NDArray[np.uint8] | None = None) -> tuple[ChunkMessages, str | None]:
    """The messages of one chunk's records (module docstring).

    Parameters
    ----------
    records : bytes-like
        Decompressed chunk records, CRC already checked by the caller.
    indexes : dict of int to ndarray, or None
        The chunk's MessageIndex entries per channel (:func:`records.parse_message_indexes`); None or empty
        if the chunk has none (then it is walked).

    padded : ndarray of uint8, optional, keyword-only
        The records already copied into an array with :data:`PADDING` zero bytes after them (saves a copy).

    Returns
    -------
    (messages, problem)
        ``problem`` is None, or why the index was not used (the chunk was walked) or why the walk stopped.
    """
    if padded is None:
        arr = np.zeros(len(records) + PADDING, np.uint8)
        arr[:len(records)] = np.frombuffer(records, np.uint8)
    else:
        arr = padded
    if indexes:
        found, why = _check_index(records, arr, indexes)
        if found is not None:
            return found, None
        walked, problem = _from_walk(records, arr)
        return walked, f'its message index does not match its records ({why}); read it record by record' + (
            f', and {problem}' if problem else '')
    return _from_walk(records, arr)
