"""Fast, checked, streaming reading of rosbag2 MCAP bags into per-topic arrays (no rclpy, no
message objects).

What it reads: a rosbag2 bag directory (``metadata.yaml`` + one or more ``*.mcap`` files, a split
bag read in the order metadata.yaml lists them) or a bare ``.mcap`` file, written by ``ros2 bag
record -s mcap``, by rosbags, by mcap-ros2-support or by our recorder (SPEC section 6). Record
layouts: :mod:`.records`.

How, per file:

1. **Summary.** The Footer at the end gives the summary section; its CRC is checked, then its
   Schema, Channel, ChunkIndex and Statistics records are parsed. A file without a usable summary
   (cut short by a killed writer, or a damaged summary, which is reported) is read by the linear
   scan alone.
2. **One pass over the data section, in file order, chunk by chunk** (the file is never loaded
   whole: one chunk and its indexes are in memory at a time). A chunk that holds no wanted channel
   (known from its ChunkIndex) is skipped unread, unless the data-section CRC is being checked
   (then its bytes pass through the CRC but it is neither decompressed nor walked). A wanted chunk
   is read with the MessageIndex records that follow it, decompressed (``zstd``, ``lz4`` or none),
   its ``uncompressed_crc`` checked, and its message offsets taken from the MessageIndex records
   once they are proven to describe the records exactly (:mod:`.chunks`); only wanted channels'
   payloads are then gathered (numpy).
3. **Checks.** Chunk CRC (zlib.crc32 over the decompressed records; 0 = not written), the
   data-section CRC of the DataEnd record over every byte before it (0 = not written; our recorder
   writes it, so every byte of its bags is covered by one CRC or another), the summary CRC, chunk
   framing against the ChunkIndex, and the per-channel message counts against the Statistics
   record.

What happens to damage, each reported in :attr:`RawBag.warnings` as one line:

* a damaged chunk (bad CRC, does not decompress, framing wrong) is skipped; the messages lost are
  counted from its MessageIndex records, per topic (:attr:`RawBag.lost_messages`);
* an index that does not match its chunk: the chunk is walked record by record instead (nothing
  lost);
* damage between chunks: with a summary the scan resumes at the next chunk it lists, else it stops
  there;
* a data-section or summary CRC mismatch (bytes outside the chunks: metadata, definitions,
  indexes);
* a file cut short (no footer): everything before the cut is read, :attr:`RawBag.truncated` is set.
  The complete messages of an uncompressed chunk that was cut are kept (they cannot be
  CRC-checked); a cut compressed chunk is lost (a chunk is the unit of compression);
* a message that the decoder cannot parse is skipped and counted by the decoder (:mod:`.decode`).

Two outputs per topic: raw payloads (:class:`RawTopic`, one concatenated ``uint8`` buffer with
offsets) or, when a decoder is given for the topic, the decoder's arrays built chunk by chunk
(:attr:`RawBag.decoded`), so that memory holds only the decoded fields, not the payloads: a 10 GB
bag is analysed in bounded memory.
"""

from __future__ import annotations

import struct
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterable, Mapping

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.bag.chunks import PADDING, ChunkMessages, locate_messages
from micro_platform_control.bag.records import (
    FOOTER_SIZE,
    MAX_CHUNK_BYTES,
    MCAP_MAGIC,
    MESSAGE_FIXED,
    OP,
    PREFIX,
    ChannelInfo,
    Cursor,
    ChunkLocation,
    RecordDamaged,
    Statistics,
    decompress_into,
    parse_channel,
    parse_chunk_header,
    parse_chunk_index,
    parse_footer,
    parse_message_indexes,
    parse_metadata,
    parse_schema,
    parse_statistics,
)
from micro_platform_control.errors import BagError

__all__ = [
    'MCAP_MAGIC',
    'RawTopic',
    'RawBag',
    'Decoder',
    'resolve_mcap_path',
    'resolve_mcap_paths',
    'read_raw_bag',
]

_PROGRESS_MIN_BYTES = 32 * 2**20  # show a progress bar only for reads of at least 32 MiB
_LOOSE_BATCH_BYTES = 1 << 20  # unchunked messages are gathered into batches of about this size
_CHUNK_BATCH_BYTES = (
    4 << 20
)  # checked chunks are located and delivered together, about this many bytes
_DATA_END_SIZE = 9 + 4


@dataclass
class RawTopic:
    """Messages of one topic, undecoded, in file order.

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
        A buffer holding the payloads (the concatenated payloads, or one chunk's records while
        streaming).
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
        return self.data[s : s + int(self.lengths[index])].tobytes()


#: A decoder turns a batch of one topic's messages (a :class:`RawTopic`, possibly a view into one
#: chunk) into an object with a ``concatenate(parts)`` class method (see :mod:`.decode`).
Decoder = Callable[[RawTopic], Any]


@dataclass
class RawBag:
    """Everything read from one bag.

    Attributes
    ----------
    path : Path
        The (first) .mcap file read.
    label : str
        Short name for reports: the bag directory name, or the file stem of a bare .mcap.
    topics : dict of str to RawTopic
        Kept topics read as raw payloads, keyed by full name.
    channel_types : dict of str to str
        Every topic in the bag and its schema name (also topics that were filtered out).
    metadata : dict of str to dict
        MCAP metadata records by name (e.g. ``rosbag2``, ``micro_platform_run``).
    truncated : bool
        True if a file ended before its footer (killed writer); everything before the cut was read.
    warnings : list of str
        Damage and oddities the reader noticed and survived, one line each.
    decoded : dict of str to object
        Kept topics that had a decoder: the decoder's result over all their messages.
    paths : list of Path
        Every file read, in order (more than one for a split bag).
    lost_messages : dict of str to int
        Messages per topic that were in damaged chunks (skipped), as far as their indexes tell.
    """

    path: Path
    label: str
    topics: dict[str, RawTopic]
    channel_types: dict[str, str]
    metadata: dict[str, dict[str, str]]
    truncated: bool = False
    warnings: list[str] = field(default_factory=list)
    decoded: dict[str, Any] = field(default_factory=dict)
    paths: list[Path] = field(default_factory=list)
    lost_messages: dict[str, int] = field(default_factory=dict)

    @property
    def message_count(self) -> int:
        """Total number of messages read (on the kept raw topics)."""
        return sum(t.count for t in self.topics.values())

    def has_topic(self, topic: str) -> bool:
        """True if ``topic`` was kept (raw or decoded)."""
        return topic in self.topics or topic in self.decoded


def _check_magic(p: Path) -> None:
    if p.stat().st_size == 0:
        raise BagError(f'{p}: file is empty (0 bytes)')
    with p.open('rb') as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise BagError(f'{p}: not an MCAP file (it does not start with the MCAP magic bytes)')


def resolve_mcap_paths(path: str | Path) -> tuple[list[Path], str]:
    """The .mcap files of a bag directory (in metadata.yaml's order) or a bare file; return (files,
    label).

    A directory uses the ``relative_file_paths`` entries of its ``metadata.yaml`` that end in
    ``.mcap`` and exist, else every ``*.mcap`` inside it, sorted by the split index of rosbag2's
    ``<name>_<index>.mcap``.

    Raises
    ------
    BagError
        If the path does not exist, a directory holds no .mcap file, or a file is empty or does not
        start with the MCAP magic.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p}: no such file or directory')
    label = p.name if p.is_dir() else p.stem
    if not p.is_dir():
        _check_magic(p)
        return [p], label
    candidates: list[Path] = []
    meta = p / 'metadata.yaml'
    if meta.is_file():
        try:
            import yaml

            info = (
                yaml.load(meta.read_text(), Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader))
                or {}
            )
            rel = info.get('rosbag2_bagfile_information', {}).get('relative_file_paths', []) or []
            candidates = [p / r for r in rel if str(r).endswith('.mcap') and (p / r).is_file()]
        except Exception:  # noqa: BLE001 - a broken metadata.yaml falls back to globbing
            candidates = []
    if not candidates:

        def split_index(f: Path) -> tuple[int, str]:
            tail = f.stem.rsplit('_', 1)[-1]
            return (int(tail) if tail.isdigit() else -1, f.name)

        candidates = sorted(p.glob('*.mcap'), key=split_index)
    if not candidates:
        raise BagError(
            f'{p}: bag directory holds no .mcap file (is it an MCAP bag? sqlite3 bags are '
            'not supported, convert with `ros2 bag convert`)'
        )
    for c in candidates:
        _check_magic(c)
    return candidates, label


def resolve_mcap_path(path: str | Path) -> tuple[Path, str]:
    """The first .mcap file of a bag (see :func:`resolve_mcap_paths`) and its label."""
    files, label = resolve_mcap_paths(path)
    return files[0], label


class _RawSink:
    """Collects one topic's payloads, copied out of each chunk (vectorised gathers)."""

    def __init__(self, topic: str, info: ChannelInfo) -> None:
        self.topic, self.info = topic, info
        self.log_times: list[NDArray[np.int64]] = []
        self.datas: list[NDArray[np.uint8]] = []
        self.lengths: list[NDArray[np.int64]] = []

    def add(
        self,
        records: NDArray[np.uint8],
        log_time: NDArray[np.int64],
        starts: NDArray[np.int64],
        lengths: NDArray[np.int64],
    ) -> None:
        self.log_times.append(log_time)
        self.datas.append(_gather_slices(records, starts, lengths))
        self.lengths.append(lengths)

    def mark(self) -> int:
        return len(self.log_times)

    def rollback(self, mark: int) -> None:
        del self.log_times[mark:], self.datas[mark:], self.lengths[mark:]

    def finish(self) -> RawTopic:
        if self.log_times:
            log_time = np.concatenate(self.log_times).astype(np.int64)
            data = np.concatenate(self.datas)
            lengths = np.concatenate(self.lengths).astype(np.int64)
        else:
            log_time, data, lengths = (
                np.zeros(0, np.int64),
                np.zeros(0, np.uint8),
                np.zeros(0, np.int64),
            )
        starts = np.zeros_like(lengths)
        if lengths.size:
            starts[1:] = np.cumsum(lengths)[:-1]
        return RawTopic(
            self.topic, self.info.schema_name, self.info.encoding, log_time, data, starts, lengths
        )


class _DecodedSink:
    """Decodes one topic chunk by chunk: the decoder sees a RawTopic view into the chunk's
    records."""

    def __init__(self, topic: str, info: ChannelInfo, decoder: Decoder) -> None:
        self.topic, self.info, self.decoder = topic, info, decoder
        self.parts: list[Any] = []

    def add(
        self,
        records: NDArray[np.uint8],
        log_time: NDArray[np.int64],
        starts: NDArray[np.int64],
        lengths: NDArray[np.int64],
    ) -> None:
        view = RawTopic(
            self.topic,
            self.info.schema_name,
            self.info.encoding,
            log_time,
            records,
            starts,
            lengths,
        )
        self.parts.append(self.decoder(view))

    def mark(self) -> int:
        return len(self.parts)

    def rollback(self, mark: int) -> None:
        del self.parts[mark:]

    def finish(self) -> Any:
        empty = RawTopic(
            self.topic,
            self.info.schema_name,
            self.info.encoding,
            np.zeros(0, np.int64),
            np.zeros(0, np.uint8),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
        )
        first = self.parts[0] if self.parts else self.decoder(empty)
        return type(first).concatenate(self.parts or [first])


def _gather_slices(
    buf: NDArray[np.uint8], starts: NDArray[np.int64], lengths: NDArray[np.int64]
) -> NDArray[np.uint8]:
    """Concatenate ``buf[s:s+n]`` for every (s, n), vectorised (no Python loop over slices)."""
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.uint8)
    offsets = np.zeros(lengths.size, np.int64)
    offsets[1:] = np.cumsum(lengths)[:-1]
    idx = np.arange(total, dtype=np.int64) + np.repeat(starts - offsets, lengths)
    return buf[idx]


class _Source:
    """The file, read forward; while ``crc`` is not None every byte read passes through a running
    CRC."""

    def __init__(self, f: BinaryIO, size: int, *, crc: bool) -> None:
        self.f, self.size, self.pos = f, size, 0
        self.crc: int | None = 0 if crc else None

    def read(self, n: int) -> bytes:
        data = self.f.read(n)
        self.pos += len(data)
        if self.crc is not None:
            self.crc = zlib.crc32(data, self.crc)
        return data

    def skip_to(self, offset: int) -> None:
        """Advance to ``offset``: read through the CRC if it is running, else seek."""
        if (
            offset < self.pos
        ):  # back over damaged bytes: the running CRC cannot follow (the damage is reported)
            self.crc = None
        if self.crc is None:
            self.f.seek(offset)
            self.pos = offset
            return
        while self.pos < offset:
            if not self.read(min(offset - self.pos, 1 << 22)):
                break


class _Unverified(Exception):
    """Internal: the data-section CRC did not confirm a read made without chunk CRCs; read again
    with them."""


class _FileReader:
    """Reads one .mcap file into the shared sinks (module docstring).

    With a data-section CRC in the file, the first pass checks only that CRC (one CRC over the
    bytes, not two: it covers every chunk as written); if it does not confirm the read,
    :class:`_Unverified` is raised and the caller reads the file again with ``chunk_crcs=True``,
    which checks and reports chunk by chunk.
    """

    def __init__(
        self,
        path: Path,
        keep: Callable[[str, ChannelInfo], Any],
        warnings: list[str],
        metadata: dict[str, dict[str, str]],
        channel_types: dict[str, str],
        lost: dict[str, int],
        bar: Any,
        *,
        chunk_crcs: bool = False,
    ) -> None:
        self.path, self.keep, self.warnings = path, keep, warnings
        self.metadata, self.channel_types, self.lost, self.bar = metadata, channel_types, lost, bar
        self.name = path.name
        self.chunk_crcs = (
            chunk_crcs  # check every chunk's CRC (else only the data-section CRC, if written)
        )
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self.sinks: dict[int, Any] = {}  # channel id -> sink or None (not kept)
        self.read_counts: dict[int, int] = {}
        self.lost_counts: dict[int, int] = {}
        self.unknown_loss = False
        self.truncated = False
        self.loose: list[bytes] = []  # unchunked Message records (prefix included), batched
        self.loose_bytes = 0
        self.batch: list[
            tuple[int, bytes | memoryview, dict[int, NDArray] | None]
        ] = []  # checked chunks
        self.batch_bytes = 0
        self.batch_buf: NDArray[np.uint8] | None = (
            None  # the chunks of the batch, decompressed side by side
        )

    # -- definitions ------------------------------------------------------------------------------
    def _add_channel(self, cid: int, info: ChannelInfo) -> None:
        old = self.channels.get(cid)
        if old is not None and old != info:
            self._warn(
                f'channel {cid} is defined twice, as {old.topic} and {info.topic}; the first is '
                'kept'
            )
            return
        self.channels[cid] = info
        prev = self.channel_types.setdefault(info.topic, info.schema_name)
        if prev != info.schema_name:
            raise BagError(
                f'{self.path}: topic {info.topic} is recorded with two types ({prev} and '
                f'{info.schema_name})'
            )

    def _definition(self, opcode: int, body: bytes | memoryview) -> None:
        if opcode == OP.SCHEMA:
            sid, name = parse_schema(body)
            self.schemas[sid] = name
        elif opcode == OP.CHANNEL:
            self._add_channel(*parse_channel(body, self.schemas))
        elif opcode == OP.METADATA:
            name, values = parse_metadata(body)
            self.metadata[name] = values

    def _sink(self, cid: int) -> Any:
        if cid not in self.sinks:
            info = self.channels.get(cid)
            self.sinks[cid] = None if info is None else self.keep(info.topic, info)
        return self.sinks[cid]

    def _wants_any(self, cids: Iterable[int]) -> bool:
        return any(self._sink(c) is not None or c not in self.channels for c in cids)

    def _warn(self, text: str) -> None:
        self.warnings.append(f'{self.name}: {text}')

    # -- summary ----------------------------------------------------------------------------------
    def _summary(
        self, f: BinaryIO, size: int
    ) -> tuple[int, list[ChunkLocation] | None, Statistics | None]:
        """(end of the data section, chunk locations, statistics); (size, None, None) without a
        footer."""
        tail_size = FOOTER_SIZE + len(MCAP_MAGIC)
        if size < len(MCAP_MAGIC) + tail_size:
            self.truncated = True
            return size, None, None
        f.seek(size - tail_size)
        try:
            footer = parse_footer(f.read(tail_size))
        except RecordDamaged:
            self.truncated = (
                True  # no footer: a killed writer (or a damaged end, reported by the scan)
            )
            return size, None, None
        footer_at = size - tail_size
        if footer.summary_start == 0:
            return footer_at, None, None
        if not len(MCAP_MAGIC) <= footer.summary_start <= footer_at:
            self._warn(
                f'the footer points at a summary outside the file (byte {footer.summary_start}); '
                'read without the summary'
            )
            return footer_at, None, None
        f.seek(footer.summary_start)
        summary = f.read(footer_at - footer.summary_start)
        if footer.summary_crc:
            f.seek(footer_at)
            crc = zlib.crc32(f.read(9 + 16), zlib.crc32(summary))
            if crc != footer.summary_crc:
                self._warn(
                    'summary CRC mismatch (the index at the end of the file is damaged); read the '
                    'file '
                    'by a linear scan instead'
                )
                return footer.summary_start, None, None
        chunks: list[ChunkLocation] = []
        stats = None
        try:
            pos = 0
            while pos < len(summary):
                if pos + 9 > len(summary):
                    raise RecordDamaged('summary ends in an incomplete record')
                opcode, length = PREFIX.unpack_from(summary, pos)
                if pos + 9 + length > len(summary):
                    raise RecordDamaged(
                        f'summary record at byte {footer.summary_start + pos} runs past it'
                    )
                body = memoryview(summary)[pos + 9 : pos + 9 + length]
                if opcode == OP.CHUNK_INDEX:
                    chunks.append(parse_chunk_index(body))
                elif opcode == OP.STATISTICS:
                    stats = parse_statistics(body)
                elif opcode in (OP.SCHEMA, OP.CHANNEL):
                    self._definition(opcode, body)
                pos += 9 + length
            chunks.sort(key=lambda c: c.start)
            end = len(MCAP_MAGIC)
            for c in chunks:
                if c.start < end or c.start + c.length + c.index_length > footer.summary_start:
                    raise RecordDamaged(
                        f'chunk index entries overlap or point past the data (byte {c.start})'
                    )
                end = c.start + c.length + c.index_length
        except RecordDamaged as exc:
            self._warn(f'summary does not parse ({exc}); read the file by a linear scan instead')
            return footer.summary_start, None, None
        return footer.summary_start, chunks, stats

    # -- chunks -----------------------------------------------------------------------------------
    def _lose(self, at: int, why: str, index_bytes: bytes | None) -> None:
        """Report a skipped chunk, counting its messages per topic from its message indexes."""
        counts: dict[int, int] | None = None
        if index_bytes:
            try:
                counts = {
                    cid: int(e.size) for cid, e in parse_message_indexes(index_bytes).items()
                }
            except RecordDamaged:
                counts = None
        if counts is None:
            self.unknown_loss = True
            self._warn(
                f'chunk at byte {at} is damaged ({why}); skipped it, its message count is unknown '
                '(its message index is missing or damaged too)'
            )
            return
        per_topic: dict[str, int] = {}
        for cid, n in counts.items():
            self.lost_counts[cid] = self.lost_counts.get(cid, 0) + n
            topic = self.channels[cid].topic if cid in self.channels else f'channel {cid}'
            per_topic[topic] = per_topic.get(topic, 0) + n
            if cid in self.channels:
                self.lost[topic] = self.lost.get(topic, 0) + n
        listing = ', '.join(f'{t} {n}' for t, n in sorted(per_topic.items())) or 'none'
        self._warn(
            f'chunk at byte {at} is damaged ({why}); skipped it: {sum(counts.values())} '
            'message(s) '
            f'lost ({listing})'
        )

    def _chunk(self, at: int, body: bytes, index_bytes: bytes) -> None:
        """Check, decompress and deliver one complete chunk (``at``: file offset of its record)."""
        try:
            head = parse_chunk_header(body)
            if not 0 <= head.uncompressed_size <= MAX_CHUNK_BYTES:
                raise RecordDamaged(
                    'chunk header gives an impossible uncompressed size '
                    f'({head.uncompressed_size} '
                    'bytes)'
                )
            records = self._batch_space(head.uncompressed_size)
            decompress_into(head.compression, memoryview(body)[head.records_at :], records)
            if (
                self.check_chunks
                and head.uncompressed_crc
                and zlib.crc32(records) != head.uncompressed_crc
            ):
                raise RecordDamaged('CRC mismatch')
        except RecordDamaged as exc:
            self._lose(at, str(exc), index_bytes)
            return
        indexes = None
        if index_bytes:
            try:
                indexes = parse_message_indexes(index_bytes)
            except RecordDamaged as exc:
                self._warn(
                    f'message index after the chunk at byte {at} is damaged ({exc}); read the '
                    'chunk '
                    'record by record'
                )
        self.batch.append((at, records, indexes))
        self.batch_bytes += len(records)
        if self.batch_bytes >= _CHUNK_BATCH_BYTES:
            self._flush_batch()

    def _batch_space(self, size: int) -> memoryview:
        """``size`` bytes of the batch buffer after the chunks already in it, where the next chunk
        is decompressed (a new buffer per batch: the delivered arrays may be views of it). A batch
        that has no room is flushed."""
        if self.batch_buf is None or self.batch_bytes + size + PADDING > self.batch_buf.size:
            self._flush_batch()
            self.batch_buf = np.empty(
                max(_CHUNK_BATCH_BYTES + (1 << 20), size) + PADDING, np.uint8
            )
        return self.batch_buf.data[self.batch_bytes : self.batch_bytes + size]

    def _flush_batch(self) -> None:
        """Locate and deliver the batched chunks: their records side by side in one buffer, their
        indexes shifted to match, checked at once (:func:`.chunks.locate_messages`); if that check
        fails, chunk by chunk, so that the mismatch is reported for the chunk it is in."""
        batch, self.batch, self.batch_bytes = self.batch, [], 0
        buf, self.batch_buf = self.batch_buf, None
        if not batch or buf is None:
            return
        if len(batch) > 1 and all(idx for _, _, idx in batch):
            total = sum(
                len(r) for _, r, _ in batch
            )  # the chunks lie side by side at the start of buf
            buf = buf[: total + PADDING]
            buf[total:] = 0
            merged: dict[int, list[NDArray]] = {}
            bases: dict[int, list[tuple[int, int]]] = {}
            base = 0
            for _, records, indexes in batch:
                assert indexes is not None  # every chunk of this branch has its indexes (above)
                for cid, entries in indexes.items():
                    merged.setdefault(cid, []).append(entries)
                    bases.setdefault(cid, []).append((base, entries.size))
                base += len(records)
            joined = {}
            for (
                cid,
                parts,
            ) in merged.items():  # one copy per channel, offsets shifted to the merged buffer
                entries = np.concatenate(parts)
                shift, sizes = zip(*bases[cid])
                entries['offset'] += np.repeat(np.asarray(shift, np.uint64), sizes)
                joined[cid] = entries
            msgs, problem = locate_messages(buf.data[:total], joined, padded=buf)
            if problem is None:
                self._deliver(msgs, buf.data[:total])
                return
        for at, records, indexes in batch:
            msgs, problem = locate_messages(records, indexes)
            if problem:
                self._warn(f'chunk at byte {at}: {problem}')
            self._deliver(msgs, records)

    def _deliver(self, msgs: ChunkMessages, records: bytes | memoryview) -> None:
        for opcode, pos, length in msgs.others:
            try:
                self._definition(opcode, memoryview(records)[pos : pos + length])
            except RecordDamaged as exc:
                self._warn(
                    f'a definition record inside a chunk does not parse ({exc}); skipped it'
                )
        for cid, (log_time, starts, lengths) in msgs.channels.items():
            self.read_counts[cid] = self.read_counts.get(cid, 0) + int(log_time.size)
            sink = self._sink(cid)
            if sink is not None:
                sink.add(msgs.records, log_time, starts, lengths)

    def _flush_loose(self) -> None:
        if not self.loose:
            return
        self._flush_batch()  # the chunks before them first: file order
        records = b''.join(self.loose)
        self.loose, self.loose_bytes = [], 0
        msgs, _ = locate_messages(records, None)
        self._deliver(msgs, records)

    # -- the scan ---------------------------------------------------------------------------------
    def read(self) -> None:
        size = self.path.stat().st_size
        with self.path.open('rb', buffering=1 << 20) as f:
            data_end, chunks, stats = self._summary(f, size)
            data_crc = 0
            if not self.truncated and data_end >= len(MCAP_MAGIC) + _DATA_END_SIZE:
                f.seek(data_end - _DATA_END_SIZE)
                tail = f.read(_DATA_END_SIZE)
                opcode, length = PREFIX.unpack_from(tail, 0)
                if opcode == OP.DATA_END and length == 4:
                    data_crc = struct.unpack_from('<I', tail, 9)[0]
            f.seek(0)
            self.check_chunks = self.chunk_crcs or data_crc == 0
            src = _Source(f, size, crc=data_crc != 0)
            src.read(len(MCAP_MAGIC))
            self._scan(src, data_end, chunks, data_crc)
        self._check_counts(stats)

    def _scan(
        self, src: _Source, data_end: int, chunks: list[ChunkLocation] | None, data_crc: int
    ) -> None:
        known = {c.start: c for c in chunks} if chunks is not None else {}
        starts = sorted(known)
        pending: tuple[int, bytes, list[bytes]] | None = (
            None  # a chunk waiting for its message indexes
        )
        data_end_seen = False
        last_bar = 0

        def flush_pending() -> None:
            nonlocal pending
            if pending is not None:
                at, body, idx = pending
                pending = None
                self._chunk(at, body, b''.join(idx))

        def resync(at: int, why: str) -> bool:
            """Continue at the next chunk the summary lists (True), or stop (False)."""
            nxt = next((s for s in starts if s > at), None)
            if nxt is None:
                self._warn(f'{why} at byte {at}; nothing readable after it')
                return False
            self._warn(f'{why} at byte {at}; skipped to the next chunk at byte {nxt}')
            src.skip_to(nxt)
            return True

        while src.pos < data_end:
            at = src.pos
            crc_before = src.crc
            if self.bar is not None and at - last_bar > (1 << 22):
                self.bar.update(at - last_bar)
                last_bar = at
            prefix = src.read(min(9, data_end - at))
            if len(prefix) < 9:
                if not self.truncated and not resync(at, 'an incomplete record'):
                    break
                if self.truncated:
                    break
                continue
            opcode, length = PREFIX.unpack_from(prefix, 0)
            loc = known.get(at)
            if loc is not None and (opcode != OP.CHUNK or length != loc.length - 9):
                flush_pending()
                src.skip_to(loc.start + loc.length)
                self._lose(
                    at,
                    f'its record starts as opcode {opcode:#04x} length {length}, not as its index '
                    'says',
                    src.read(loc.index_length) if loc.index_length else None,
                )
                continue
            if at + 9 + length > data_end:
                flush_pending()
                if self.truncated:
                    if opcode == OP.CHUNK:
                        self._partial_chunk(at, src.read(data_end - at - 9))
                    break
                if resync(at, f'a record (opcode {opcode:#04x}) runs past the end of the data'):
                    continue
                break
            if opcode == OP.MESSAGE_INDEX:
                body = src.read(length)
                if pending is not None:
                    pending[2].append(prefix + body)
                continue
            flush_pending()
            if opcode == OP.CHUNK:
                self._flush_loose()
                if (
                    loc is not None
                    and loc.index_offsets
                    and not self._wants_any(loc.index_offsets)
                ):
                    src.skip_to(
                        loc.start + loc.length + loc.index_length
                    )  # through the CRC if it runs
                    continue
                pending = (at, src.read(length), [])
                if (
                    loc is not None
                ):  # the summary says where its indexes end: one read (through the CRC)
                    pending[2].append(src.read(loc.index_length))
                    flush_pending()
                continue
            if opcode not in _KNOWN_OPCODES:
                if resync(at, f'unknown record opcode {opcode:#04x}'):
                    continue
                break
            body = src.read(length)
            if opcode == OP.MESSAGE:
                if length >= MESSAGE_FIXED:
                    self.loose.append(prefix + body)
                    self.loose_bytes += 9 + length
                    if self.loose_bytes >= _LOOSE_BATCH_BYTES:
                        self._flush_loose()
                else:
                    self._warn(
                        f'message record at byte {at} is shorter than its fixed fields; skipped it'
                    )
                continue
            if opcode == OP.DATA_END:
                data_end_seen = True
                expected = struct.unpack_from('<I', body, 0)[0] if length >= 4 else 0
                verified = bool(data_crc) and crc_before is not None and crc_before == expected
                if not self.check_chunks and not verified:
                    raise _Unverified
                if data_crc and crc_before is not None and crc_before != expected:
                    self._warn(
                        'data-section CRC mismatch: bytes outside the message chunks are damaged '
                        '(metadata, definitions or indexes); every chunk read passed its own CRC'
                    )
                break
            if opcode == OP.FOOTER:
                break
            if opcode in (OP.SCHEMA, OP.CHANNEL, OP.METADATA):
                try:
                    self._definition(opcode, body)
                except RecordDamaged as exc:
                    self._warn(
                        f'record at byte {at} (opcode {opcode:#04x}) does not parse ({exc}); '
                        'skipped it'
                    )
        flush_pending()
        self._flush_loose()
        self._flush_batch()
        if not self.check_chunks and not data_end_seen:
            raise _Unverified
        if self.bar is not None:
            self.bar.update(max(src.pos - last_bar, 0))
        if self.truncated:
            self._warn(
                f'file ends early or is corrupt near byte {src.pos} of {src.size} (no footer); '
                'read '
                'every complete record before it (killed writer?)'
            )
        elif not data_end_seen:
            self._warn(
                'no DataEnd record where the footer says the data ends (damaged end of the data '
                'section)'
            )

    def _partial_chunk(self, at: int, body: bytes) -> None:
        """The complete records of an uncompressed chunk cut by the end of the file (not
        CRC-checked)."""
        self._flush_loose()
        self._flush_batch()
        try:
            c = Cursor(body)
            for _ in range(3):
                c.u64()
            c.u32()
            compression = c.string()
            c.u64()
        except RecordDamaged:
            return
        if compression:
            self._warn(
                f'the {compression} chunk at byte {at} is cut by the end of the file; its '
                'messages are lost'
            )
            return
        records = memoryview(body)[c.pos :]
        msgs, _ = locate_messages(records, None)
        if msgs.count:
            self._warn(
                f'chunk at byte {at} is cut by the end of the file: kept its {msgs.count} '
                'complete '
                'message(s), which no CRC can check'
            )
        self._deliver(msgs, records)

    def _check_counts(self, stats: Statistics | None) -> None:
        """Compare what was read (plus what was reported lost) with the Statistics record."""
        if stats is None or self.unknown_loss:
            return
        for cid, sink in self.sinks.items():
            if sink is None or cid not in stats.channel_message_counts:
                continue
            expected = stats.channel_message_counts[cid]
            got = self.read_counts.get(cid, 0) + self.lost_counts.get(cid, 0)
            if got != expected:
                self._warn(
                    f'topic {self.channels[cid].topic}: the summary counts {expected} message(s), '
                    f'{self.read_counts.get(cid, 0)} were read'
                )


_KNOWN_OPCODES = frozenset(range(0x01, 0x10))


def _progress(total_bytes: int, show: bool | None, label: str):  # noqa: ANN202 - tqdm or None
    """A byte-based progress bar on stderr, only for long reads on a terminal (or when forced)."""
    if show is None:
        show = total_bytes >= _PROGRESS_MIN_BYTES and sys.stderr.isatty()
    if not show:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total_bytes,
        unit='B',
        unit_scale=True,
        desc=f'reading {label}',
        file=sys.stderr,
        leave=False,
    )


def read_raw_bag(
    path: str | Path,
    *,
    topics: Iterable[str] | Callable[[str], bool] | None = None,
    decoders: Mapping[str, Decoder] | Callable[[str, str], Decoder | None] | None = None,
    progress: bool | None = None,
) -> RawBag:
    """Read a bag's messages per topic, checked, streaming, tolerating damage and truncation
    (module docstring).

    Parameters
    ----------
    path : str or Path
        Bag directory (all its .mcap files, a split bag in order) or one .mcap file.
    topics : iterable of str or callable, optional, keyword-only
        Keep only these topics (full names), or those for which ``topics(name)`` is true; default
        all.
    decoders : mapping or callable, optional, keyword-only
        Per kept topic, a decoder (:data:`Decoder`) applied chunk by chunk: a mapping from topic
        name, or ``decoders(topic, schema_name)`` returning a decoder or None. Decoded topics go to
        :attr:`RawBag.decoded` instead of :attr:`RawBag.topics`.
    progress : bool, optional, keyword-only
        Force the progress bar on or off; default: on for reads >= 32 MiB when stderr is a
        terminal.

    Returns
    -------
    RawBag

    Raises
    ------
    BagError
        Not an MCAP file, empty, a topic with two types, or nothing readable at all.
    """
    files, label = resolve_mcap_paths(path)
    if topics is None:
        keep_topic: Callable[[str], bool] = lambda _name: True  # noqa: E731
    elif callable(topics):
        keep_topic = topics
    else:
        names = set(topics)
        keep_topic = names.__contains__
    if decoders is None:
        pick: Callable[[str, str], Decoder | None] = lambda _t, _s: None  # noqa: E731
    elif callable(decoders):
        pick = decoders
    else:
        table = dict(decoders)
        pick = lambda t, _s: table.get(t)  # noqa: E731
    sinks: dict[str, Any] = {}

    def keep(topic: str, info: ChannelInfo) -> Any:
        if not keep_topic(topic):
            return None
        if topic not in sinks:
            decoder = pick(topic, info.schema_name)
            sinks[topic] = (
                _RawSink(topic, info) if decoder is None else _DecodedSink(topic, info, decoder)
            )
        return sinks[topic]

    warnings: list[str] = []
    metadata: dict[str, dict[str, str]] = {}
    channel_types: dict[str, str] = {}
    lost: dict[str, int] = {}
    truncated = False
    bar = _progress(sum(f.stat().st_size for f in files), progress, label)
    try:
        for file in files:
            marks = {t: sink.mark() for t, sink in sinks.items()}
            before = (len(warnings), dict(lost), dict(metadata), dict(channel_types))
            reader = _FileReader(file, keep, warnings, metadata, channel_types, lost, bar)
            try:
                reader.read()
            except (
                _Unverified
            ):  # damage somewhere: forget this file's first pass, check chunk by chunk
                for t in [t for t in sinks if t not in marks]:
                    del sinks[t]
                for t, m in marks.items():
                    sinks[t].rollback(m)
                del warnings[before[0] :]
                lost.clear()
                lost.update(before[1])
                metadata.clear()
                metadata.update(before[2])
                channel_types.clear()
                channel_types.update(before[3])
                reader = _FileReader(
                    file, keep, warnings, metadata, channel_types, lost, bar, chunk_crcs=True
                )
                reader.read()
            truncated |= reader.truncated
            if reader.truncated and not reader.channels:
                if len(files) == 1:
                    raise BagError(
                        f'{file}: no complete record could be read (file cut short before the '
                        'first channel was written)'
                    )
    finally:
        if bar is not None:
            bar.close()
    raw_topics = {t: s.finish() for t, s in sinks.items() if isinstance(s, _RawSink)}
    decoded = {t: s.finish() for t, s in sinks.items() if isinstance(s, _DecodedSink)}
    return RawBag(
        files[0],
        label,
        raw_topics,
        channel_types,
        metadata,
        truncated,
        warnings,
        decoded,
        files,
        lost,
    )
