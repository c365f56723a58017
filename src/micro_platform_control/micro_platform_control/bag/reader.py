"""Fast, tolerant reading of rosbag2 MCAP bags into raw per-topic payload arrays (no rclpy, no per-message objects).

What it reads: a rosbag2 bag directory (``metadata.yaml`` + ``*.mcap``) or a bare ``.mcap`` file, written by
``ros2 bag record -s mcap``, by rosbags, by mcap-ros2-support or by our recorder (SPEC section 6).

How: the file is memory-mapped and its top-level records are walked once, in file order, by their
(opcode, length) prefixes; Schema, Channel, Metadata, Chunk and (unchunked) Message records are parsed with
mcap's own record classes, index and statistics records are skipped unparsed (mcap's StreamReader would
parse every MessageIndex entry into Python objects, which costs more than the messages themselves). Each
Chunk is decompressed (zstd / lz4 / none) and its records are walked by a tight offset loop, after which
channel ids, log times and payload slices are gathered with numpy. The result keeps, per topic, one
concatenated ``uint8`` payload buffer with start offsets and lengths, ready for the vectorised CDR decoders
of :mod:`micro_platform_control.bag.decode`.

The same path serves intact and truncated files: a file cut short by a killed writer has no summary or
footer, and reading simply stops at the first incomplete record; every complete record before the cut
(including every complete chunk, and the complete messages of an uncompressed chunk that was cut) is
returned and :attr:`RawBag.truncated` is set. Messages inside a cut *compressed* chunk are lost (a chunk is
the unit of compression). A file whose Channel records live only in its summary (rosbags writes them at
close) has nothing readable once cut before the summary.
"""

from __future__ import annotations

import io
import mmap
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.errors import BagError

__all__ = ['MCAP_MAGIC', 'RawTopic', 'RawBag', 'resolve_mcap_path', 'read_raw_bag']

#: The 8 magic bytes that open (and close) every MCAP file.
MCAP_MAGIC = b'\x89MCAP0\r\n'

_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_METADATA, _OP_FOOTER = 0x03, 0x04, 0x05, 0x06, 0x0C, 0x02
_RECORD_PREFIX = struct.Struct('<BQ')
_MESSAGE_FIXED = 2 + 4 + 8 + 8  # channel_id u16, sequence u32, log_time u64, publish_time u64
_PROGRESS_MIN_BYTES = 32 * 2**20  # show a progress bar only for reads of at least 32 MiB


@dataclass
class RawTopic:
    """All messages of one topic, undecoded, in file order.

    Attributes
    ----------
    topic : str
        Full topic name, e.g. ``/platform/pose``.
    msgtype : str
        Schema name as written, e.g. ``geometry_msgs/msg/PoseStamped``.
    encoding : str
        Channel message encoding (``cdr`` for ROS 2).
    log_time_ns : ndarray of int64, shape (n,)
        MCAP log time of each message (ns).
    data : ndarray of uint8
        The payloads, concatenated.
    starts, lengths : ndarray of int64, shape (n,)
        Offset and length of each payload in ``data``.
    """

    topic: str
    msgtype: str
    encoding: str
    log_time_ns: NDArray[np.int64]
    data: NDArray[np.uint8]
    starts: NDArray[np.int64]
    lengths: NDArray[np.int64]

    @property
    def count(self) -> int:
        """Number of messages."""
        return int(self.log_time_ns.size)

    def payload(self, index: int) -> bytes:
        """The raw CDR payload of message ``index``."""
        s = int(self.starts[index])
        return self.data[s:s + int(self.lengths[index])].tobytes()


@dataclass
class RawBag:
    """Everything read from one bag.

    Attributes
    ----------
    path : Path
        The .mcap file read.
    label : str
        Short name for reports: the bag directory name, or the file stem of a bare .mcap.
    topics : dict of str to RawTopic
        Topics with at least one channel, keyed by full name (only the requested ones if a filter was given).
    channel_types : dict of str to str
        Every topic in the file and its schema name (also topics that were filtered out).
    metadata : dict of str to dict
        MCAP metadata records by name (e.g. ``rosbag2``, ``micro_platform_run``).
    truncated : bool
        True if the file ended before its footer (killed writer); everything before the cut was read.
    warnings : list of str
        Things the reader noticed and survived.
    """

    path: Path
    label: str
    topics: dict[str, RawTopic]
    channel_types: dict[str, str]
    metadata: dict[str, dict[str, str]]
    truncated: bool = False
    warnings: list[str] = field(default_factory=list)

    @property
    def message_count(self) -> int:
        """Total number of messages read (on the kept topics)."""
        return sum(t.count for t in self.topics.values())


def resolve_mcap_path(path: str | Path) -> tuple[Path, str]:
    """Find the .mcap file of a bag directory or check a bare file; return (file, label).

    A directory uses the first ``relative_file_paths`` entry of its ``metadata.yaml`` that ends in
    ``.mcap`` and exists, else the single ``*.mcap`` inside it.

    Raises
    ------
    BagError
        If the path does not exist, a directory holds no (or several unlisted) .mcap files, or the file is
        empty or does not start with the MCAP magic.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p}: no such file or directory')
    label = p.name if p.is_dir() else p.stem
    if p.is_dir():
        candidates: list[Path] = []
        meta = p / 'metadata.yaml'
        if meta.is_file():
            try:
                import yaml
                info = yaml.safe_load(meta.read_text()) or {}
                rel = info.get('rosbag2_bagfile_information', {}).get('relative_file_paths', []) or []
                candidates = [p / r for r in rel if str(r).endswith('.mcap') and (p / r).is_file()]
            except Exception:  # noqa: BLE001 - a broken metadata.yaml falls back to globbing
                candidates = []
        if not candidates:
            candidates = sorted(p.glob('*.mcap'))
        if not candidates:
            raise BagError(f'{p}: bag directory holds no .mcap file (is it an MCAP bag? sqlite3 bags are '
                           'not supported, convert with `ros2 bag convert`)')
        if len(candidates) > 1:
            names = ', '.join(c.name for c in candidates)
            raise BagError(f'{p}: bag directory holds several .mcap files ({names}); split bags are not '
                           'supported, pass one file')
        p = candidates[0]
    if p.stat().st_size == 0:
        raise BagError(f'{p}: file is empty (0 bytes)')
    with p.open('rb') as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise BagError(f'{p}: not an MCAP file (it does not start with the MCAP magic bytes)')
    return p, label


class _CutShort(Exception):
    """Internal: the data stops being readable here (a cut or corrupt chunk)."""


def _decompress(compression: str, data: bytes, uncompressed_size: int) -> bytes:
    """Chunk payload decompression (the codecs the MCAP spec names)."""
    if compression == '':
        return data
    if compression not in ('zstd', 'lz4'):
        raise BagError(f'unsupported chunk compression {compression!r} (expected zstd, lz4 or none)')
    try:
        if compression == 'zstd':
            import zstandard
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=uncompressed_size)
        import lz4.frame
        return lz4.frame.decompress(data)
    except Exception as exc:  # noqa: BLE001 - zstandard.ZstdError, lz4's RuntimeError: a cut or corrupt chunk
        raise _CutShort(f'{compression} chunk cannot be decompressed ({exc})') from None


def _walk_chunk(buf: bytes) -> tuple[list[int], list[int], list[tuple[int, int, int]]]:
    """Walk the records of decompressed chunk data.

    Returns the body offsets and body lengths of the Message records, and (opcode, offset, length) of the
    other records (Schema and Channel records may live inside chunks). This is the only per-message Python
    loop of the reader: one ``unpack_from`` per record.
    """
    unpack = struct.Struct('<BQ').unpack_from
    starts: list[int] = []
    lengths: list[int] = []
    others: list[tuple[int, int, int]] = []
    pos = 0
    end = len(buf) - 9
    while pos <= end:
        opcode, length = unpack(buf, pos)
        if pos + 9 + length > len(buf):
            break  # an incomplete record: the chunk was cut short (uncompressed chunk of a truncated file)
        if opcode == _OP_MESSAGE:
            starts.append(pos + 9)
            lengths.append(length)
        else:
            others.append((opcode, pos + 9, length))
        pos += 9 + length
    return starts, lengths, others


class _TopicAccumulator:
    """Collects payload pieces of one channel across chunks."""

    def __init__(self) -> None:
        self.log_times: list[NDArray[np.int64]] = []
        self.datas: list[NDArray[np.uint8]] = []
        self.lengths: list[NDArray[np.int64]] = []

    def add(self, log_times: NDArray[np.int64], data: NDArray[np.uint8], lengths: NDArray[np.int64]) -> None:
        self.log_times.append(log_times)
        self.datas.append(data)
        self.lengths.append(lengths)

    def finish(self, topic: str, msgtype: str, encoding: str) -> RawTopic:
        if self.log_times:
            log_time = np.concatenate(self.log_times).astype(np.int64)
            data = np.concatenate(self.datas)
            lengths = np.concatenate(self.lengths).astype(np.int64)
        else:
            log_time = np.zeros(0, np.int64)
            data = np.zeros(0, np.uint8)
            lengths = np.zeros(0, np.int64)
        starts = np.zeros_like(lengths)
        if lengths.size:
            starts[1:] = np.cumsum(lengths)[:-1]
        return RawTopic(topic, msgtype, encoding, log_time, data, starts, lengths)


def _gather_slices(buf: NDArray[np.uint8], starts: NDArray[np.int64],
                   lengths: NDArray[np.int64]) -> NDArray[np.uint8]:
    """Concatenate ``buf[s:s+n]`` for every (s, n), vectorised (no Python loop over slices)."""
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.uint8)
    offsets = np.zeros(lengths.size, np.int64)
    offsets[1:] = np.cumsum(lengths)[:-1]
    idx = np.arange(total, dtype=np.int64) + np.repeat(starts - offsets, lengths)
    return buf[idx]


def _split_chunk(buf: bytes, body_starts: list[int], body_lengths: list[int],
                 wanted: Callable[[int], bool], acc: dict[int, _TopicAccumulator]) -> None:
    """Append the messages of one chunk to the per-channel accumulators (vectorised gathers)."""
    if not body_starts:
        return
    arr = np.frombuffer(buf, dtype=np.uint8)
    s = np.asarray(body_starts, dtype=np.int64)
    n = np.asarray(body_lengths, dtype=np.int64)
    channel = arr[s[:, None] + np.arange(2)].copy().view('<u2').ravel()
    log_time = arr[s[:, None] + (6 + np.arange(8))].copy().view('<u8').ravel().astype(np.int64)
    data_start = s + _MESSAGE_FIXED
    data_len = n - _MESSAGE_FIXED
    for cid in np.unique(channel):
        if not wanted(int(cid)):
            continue
        sel = channel == cid
        acc.setdefault(int(cid), _TopicAccumulator()).add(
            log_time[sel], _gather_slices(arr, data_start[sel], data_len[sel]), data_len[sel])


def _read_definitions(buf: bytes, others: list[tuple[int, int, int]], schemas: dict[int, str],
                      channels: dict[int, tuple[str, str, str]]) -> None:
    """Parse Schema (0x03) and Channel (0x04) records found inside a chunk, with mcap's record classes."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Schema
    for opcode, pos, length in others:
        if opcode == 0x03:
            rec = Schema.read(ReadDataStream(io.BytesIO(buf[pos:pos + length])))
            schemas[rec.id] = rec.name
        elif opcode == 0x04:
            ch = Channel.read(ReadDataStream(io.BytesIO(buf[pos:pos + length])))
            channels[ch.id] = (ch.topic, schemas.get(ch.schema_id, ''), ch.message_encoding)


def _partial_chunk_records(body: bytes) -> bytes | None:
    """The available record bytes of a Chunk cut short by the end of the file, if it is uncompressed.

    Chunk layout: start u64, end u64, uncompressed size u64, crc u32, compression string (u32 length +
    bytes), records length u64, records. A compressed chunk cannot be read partially (None).
    """
    if len(body) < 40:
        return None
    (name_len,) = struct.unpack_from('<I', body, 28)
    if name_len != 0:
        return None
    return body[40:]


def _stream(body: bytes):  # noqa: ANN202 - mcap.data_stream.ReadDataStream
    """A ReadDataStream over one record body, for mcap's record parsers."""
    from mcap.data_stream import ReadDataStream
    return ReadDataStream(io.BytesIO(body))


def _add_chunk(buf: bytes, schemas: dict[int, str], channels: dict[int, tuple[str, str, str]],
               wanted: Callable[[int], bool], acc: dict[int, _TopicAccumulator]) -> None:
    """Definitions and messages of one decompressed chunk."""
    starts, lengths, others = _walk_chunk(buf)
    if others:
        _read_definitions(buf, others, schemas, channels)
    _split_chunk(buf, starts, lengths, wanted, acc)


def _progress(total_bytes: int, show: bool | None, label: str):  # noqa: ANN202 - tqdm or a no-op
    """A byte-based progress bar on stderr, only for long reads on a terminal (or when forced)."""
    if show is None:
        show = total_bytes >= _PROGRESS_MIN_BYTES and sys.stderr.isatty()
    if not show:
        return None
    from tqdm import tqdm
    return tqdm(total=total_bytes, unit='B', unit_scale=True, desc=f'reading {label}', file=sys.stderr,
                leave=False)


def read_raw_bag(path: str | Path, *, topics: Iterable[str] | Callable[[str], bool] | None = None,
                 progress: bool | None = None) -> RawBag:
    """Read a bag's messages as raw payloads per topic, tolerating a truncated file.

    Parameters
    ----------
    path : str or Path
        Bag directory or .mcap file.
    topics : iterable of str or callable, optional, keyword-only
        Keep only these topics (full names), or those for which ``topics(name)`` is true; default all.
    progress : bool, optional, keyword-only
        Force the progress bar on or off; default: on for reads >= 32 MiB when stderr is a terminal.

    Returns
    -------
    RawBag

    Raises
    ------
    BagError
        Not an MCAP file, empty, a non-ROS-2 profile or message encoding on a kept topic, or nothing
        readable at all.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Message, Metadata, Schema

    mcap_path, label = resolve_mcap_path(path)
    if topics is None:
        keep_topic: Callable[[str], bool] = lambda _name: True  # noqa: E731
    elif callable(topics):
        keep_topic = topics
    else:
        names = set(topics)
        keep_topic = names.__contains__
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}  # id -> (topic, schema name, encoding)
    metadata: dict[str, dict[str, str]] = {}
    acc: dict[int, _TopicAccumulator] = {}
    warnings: list[str] = []
    truncated = False
    size = mcap_path.stat().st_size

    def wanted(cid: int) -> bool:
        if cid not in channels:
            return False
        return keep_topic(channels[cid][0])

    loose: dict[int, list[Message]] = {}
    bar = _progress(size, progress, label)
    footer_seen = False
    with mcap_path.open('rb') as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        pos = len(MCAP_MAGIC)
        last = 0
        try:
            while pos + 9 <= size:
                opcode, length = _RECORD_PREFIX.unpack_from(mm, pos)
                end = pos + 9 + length
                if end > size:
                    if opcode == _OP_CHUNK:  # a chunk cut by the end of the file
                        tail = _partial_chunk_records(mm[pos + 9:size])
                        if tail is not None:
                            _add_chunk(tail, schemas, channels, wanted, acc)
                    break
                if opcode == _OP_CHUNK:
                    chunk = Chunk.read(_stream(mm[pos + 9:end]))
                    _add_chunk(_decompress(chunk.compression, chunk.data, chunk.uncompressed_size),
                               schemas, channels, wanted, acc)
                elif opcode == _OP_MESSAGE:
                    message = Message.read(_stream(mm[pos + 9:end]), length)
                    if wanted(message.channel_id):
                        loose.setdefault(message.channel_id, []).append(message)
                elif opcode == _OP_SCHEMA:
                    schema = Schema.read(_stream(mm[pos + 9:end]))
                    schemas[schema.id] = schema.name
                elif opcode == _OP_CHANNEL:
                    ch = Channel.read(_stream(mm[pos + 9:end]))
                    channels[ch.id] = (ch.topic, schemas.get(ch.schema_id, ''), ch.message_encoding)
                elif opcode == _OP_METADATA:
                    meta = Metadata.read(_stream(mm[pos + 9:end]))
                    metadata[meta.name] = dict(meta.metadata)
                elif opcode == _OP_FOOTER:
                    footer_seen = True
                    break
                # MessageIndex, ChunkIndex, Statistics, ... are not needed: skipped unparsed
                pos = end
                if bar is not None and pos - last > (1 << 22):
                    bar.update(pos - last)
                    last = pos
            problem = None if footer_seen else 'no footer'
        except (McapError, _CutShort, struct.error, EOFError, ValueError, UnicodeDecodeError) as exc:
            problem = str(exc) or type(exc).__name__
        finally:
            if bar is not None:
                bar.update(size - last)
                bar.close()
    if problem is not None:
        truncated = True
        warnings.append(f'{mcap_path.name}: file ends early or is corrupt near byte {pos} of {size} '
                        f'({problem}); read every complete record before it (killed writer?)')
    for cid, msgs in loose.items():
        a = acc.setdefault(cid, _TopicAccumulator())
        payloads = [m.data for m in msgs]
        a.add(np.fromiter((m.log_time for m in msgs), np.int64, len(msgs)),
              np.frombuffer(b''.join(payloads), np.uint8), np.fromiter(map(len, payloads), np.int64, len(msgs)))
    by_topic: dict[str, list[int]] = {}
    for cid, (topic, _, _) in channels.items():
        by_topic.setdefault(topic, []).append(cid)
    raw_topics: dict[str, RawTopic] = {}
    for topic, cids in by_topic.items():
        if not keep_topic(topic):
            continue
        msgtype, encoding = channels[cids[0]][1], channels[cids[0]][2]
        merged = _TopicAccumulator()
        for cid in cids:
            if channels[cid][1] != msgtype:
                raise BagError(f'{mcap_path}: topic {topic} is recorded with two types '
                               f'({msgtype} and {channels[cid][1]})')
            if cid in acc:
                part = acc[cid]
                merged.log_times += part.log_times
                merged.datas += part.datas
                merged.lengths += part.lengths
        raw_topics[topic] = merged.finish(topic, msgtype, encoding)
    channel_types = {topic: channels[cids[0]][1] for topic, cids in by_topic.items()}
    if truncated and not channel_types:
        raise BagError(f'{mcap_path}: no complete record could be read (file cut short before the first '
                       'channel was written)')
    return RawBag(mcap_path, label, raw_topics, channel_types, metadata, truncated, warnings)

