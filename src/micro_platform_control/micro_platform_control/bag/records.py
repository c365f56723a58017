"""MCAP record layouts and checked parsers (the subset a rosbag2 reader needs), no per-message
objects.

Layouts (MCAP specification, little endian; ``string`` = u32 byte length + UTF-8, ``bytes`` = u32
length + bytes, ``map`` = u32 byte length + key/value pairs). Every record is ``opcode u8 | length
u64 | body``:

==========  ======  ===================================================================================
record      opcode  body
==========  ======  ===================================================================================
Header      0x01    profile string, library string
Footer      0x02    summary_start u64, summary_offset_start u64, summary_crc u32
Schema      0x03    id u16, name string, encoding string, data bytes
Channel     0x04    id u16, schema_id u16, topic string, message_encoding string, metadata map<string,string>
Message     0x05    channel_id u16, sequence u32, log_time u64, publish_time u64, data (rest of the body)
Chunk       0x06    message_start_time u64, message_end_time u64, uncompressed_size u64,
                    uncompressed_crc u32, compression string, records (u64 length + bytes)
MsgIndex    0x07    channel_id u16, entries (u32 byte length) of (log_time u64, offset u64)
ChunkIndex  0x08    message_start_time u64, message_end_time u64, chunk_start_offset u64, chunk_length u64,
                    message_index_offsets map<u16,u64>, message_index_length u64, compression
                    string, compressed_size u64, uncompressed_size u64
Statistics  0x0B    message_count u64, schema_count u16, channel_count u32, attachment_count u32,
                    metadata_count u32, chunk_count u32, message_start_time u64, message_end_time
                    u64, channel_message_counts map<u16,u64>
Metadata    0x0C    name string, metadata map<string,string>
MetaIndex   0x0D    offset u64, length u64, name string
DataEnd     0x0F    data_section_crc u32
==========  ======  ===================================================================================

CRCs are ``zlib.crc32`` (0 = not computed): a Chunk's ``uncompressed_crc`` over its decompressed
records; DataEnd's ``data_section_crc`` over every byte from the start of the file (magic included)
to the DataEnd record; the Footer's ``summary_crc`` over the summary section and the Footer's
fields before it.

Every parser here checks lengths against the bytes it has and raises :class:`RecordDamaged` instead
of reading past them, so a damaged byte becomes one reported problem, never a traceback.
"""  # noqa: E501

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = [
    'MCAP_MAGIC',
    'OP',
    'RecordDamaged',
    'Cursor',
    'ChannelInfo',
    'ChunkHeader',
    'ChunkLocation',
    'Statistics',
    'Footer',
    'parse_schema',
    'parse_channel',
    'parse_metadata',
    'parse_chunk_header',
    'parse_chunk_index',
    'parse_statistics',
    'parse_footer',
    'parse_message_indexes',
    'decompress',
    'decompress_into',
    'FOOTER_SIZE',
    'MESSAGE_FIXED',
]

#: The 8 magic bytes that open (and close) every MCAP file.
MCAP_MAGIC = b'\x89MCAP0\r\n'


class OP:
    """Record opcodes."""

    HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = (
        1,
        2,
        3,
        4,
        5,
        6,
        7,
        8,
    )
    STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F


#: Record prefix (opcode u8, length u64).
PREFIX = struct.Struct('<BQ')
#: Bytes of a Footer record including its prefix, plus the closing magic.
FOOTER_SIZE = 9 + 20
#: Largest uncompressed chunk accepted (4 GiB; writers use 64 KiB .. a few MiB): a larger size is
#: damage.
MAX_CHUNK_BYTES = 1 << 32
#: Fixed part of a Message body: channel_id u16, sequence u32, log_time u64, publish_time u64.
MESSAGE_FIXED = 2 + 4 + 8 + 8
#: The Chunk body before its records: 3 x u64, u32, compression string (>= 4), u64 records length.
_CHUNK_HEAD_MIN = 8 * 3 + 4 + 4 + 8


class RecordDamaged(Exception):
    """A record does not parse: lengths that run past its bytes, bad UTF-8, an impossible value."""


class Cursor:
    """Bounds-checked little-endian reads from one record body."""

    __slots__ = ('buf', 'pos', 'end')

    def __init__(self, buf: bytes | memoryview, pos: int = 0, end: int | None = None) -> None:
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end

    def _take(self, n: int) -> int:
        p = self.pos
        if n < 0 or p + n > self.end:
            raise RecordDamaged(f'field of {n} bytes runs past the record end')
        self.pos = p + n
        return p

    def u8(self) -> int:
        return self.buf[self._take(1)]

    def u16(self) -> int:
        return struct.unpack_from('<H', self.buf, self._take(2))[0]

    def u32(self) -> int:
        return struct.unpack_from('<I', self.buf, self._take(4))[0]

    def u64(self) -> int:
        return struct.unpack_from('<Q', self.buf, self._take(8))[0]

    def raw(self, n: int) -> bytes:
        p = self._take(n)
        return bytes(self.buf[p : p + n])

    def string(self) -> str:
        n = self.u32()
        try:
            return self.raw(n).decode('utf-8')
        except UnicodeDecodeError:
            raise RecordDamaged('a string is not valid UTF-8') from None

    def string_map(self) -> dict[str, str]:
        n = self.u32()
        sub = Cursor(self.buf, self._take(n), self.pos)
        out: dict[str, str] = {}
        while sub.pos < sub.end:
            key = sub.string()
            out[key] = sub.string()
        return out

    def u16_u64_map(self) -> dict[int, int]:
        n = self.u32()
        if n % 10:
            raise RecordDamaged(f'a map<u16,u64> of {n} bytes is not a whole number of entries')
        sub = Cursor(self.buf, self._take(n), self.pos)
        out: dict[int, int] = {}
        while sub.pos < sub.end:
            key = sub.u16()
            out[key] = sub.u64()
        return out

    def done(self) -> None:
        """Raise unless every byte of the body was consumed (a length field that disagrees with the
        body)."""
        if self.pos != self.end:
            raise RecordDamaged(
                f'{self.end - self.pos} unexplained bytes at the end of the record'
            )


@dataclass(frozen=True)
class ChannelInfo:
    """A channel: topic, schema name (``''`` without a schema) and message encoding."""

    topic: str
    schema_name: str
    encoding: str


def parse_schema(body: bytes | memoryview) -> tuple[int, str]:
    """(id, name) of a Schema body."""
    c = Cursor(body)
    sid = c.u16()
    name = c.string()
    c.string()  # encoding
    c.raw(c.u32())  # data
    c.done()
    return sid, name


def parse_channel(body: bytes | memoryview, schemas: dict[int, str]) -> tuple[int, ChannelInfo]:
    """(id, info) of a Channel body; the schema name comes from ``schemas`` (``''`` for schema id
    0)."""
    c = Cursor(body)
    cid = c.u16()
    schema_id = c.u16()
    topic = c.string()
    encoding = c.string()
    c.string_map()
    c.done()
    if schema_id and schema_id not in schemas:
        raise RecordDamaged(
            f'channel {cid} ({topic}) names schema {schema_id}, which is not defined'
        )
    return cid, ChannelInfo(topic, schemas.get(schema_id, ''), encoding)


def parse_metadata(body: bytes | memoryview) -> tuple[str, dict[str, str]]:
    """(name, key/value map) of a Metadata body."""
    c = Cursor(body)
    name = c.string()
    values = c.string_map()
    c.done()
    return name, values


@dataclass(frozen=True)
class ChunkHeader:
    """The fields of a Chunk before its records; ``records_at`` is the records' offset in the
    body."""

    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    records_length: int
    records_at: int


def parse_chunk_header(body: bytes | memoryview) -> ChunkHeader:
    """The Chunk header; raises RecordDamaged if the declared records length disagrees with the
    body."""
    c = Cursor(body)
    c.u64()
    c.u64()  # message start / end time: not used
    size = c.u64()
    crc = c.u32()
    compression = c.string()
    length = c.u64()
    at = c.pos
    if at + length != len(body):
        raise RecordDamaged(f'chunk declares {length} record bytes but holds {len(body) - at}')
    return ChunkHeader(size, crc, compression, length, at)


@dataclass(frozen=True)
class ChunkLocation:
    """Where one chunk and its message indexes are (from a ChunkIndex)."""

    start: int
    length: int
    index_offsets: dict[int, int]
    index_length: int
    compression: str
    uncompressed_size: int


def parse_chunk_index(body: bytes | memoryview) -> ChunkLocation:
    """A ChunkIndex body."""
    c = Cursor(body)
    c.u64()
    c.u64()
    start = c.u64()
    length = c.u64()
    offsets = c.u16_u64_map()
    index_length = c.u64()
    compression = c.string()
    c.u64()  # compressed size
    size = c.u64()
    c.done()
    return ChunkLocation(start, length, offsets, index_length, compression, size)


@dataclass(frozen=True)
class Statistics:
    """The counts of a Statistics record that the reader checks against."""

    message_count: int
    chunk_count: int
    channel_message_counts: dict[int, int] = field(default_factory=dict)


def parse_statistics(body: bytes | memoryview) -> Statistics:
    """A Statistics body."""
    c = Cursor(body)
    count = c.u64()
    c.u16()
    c.u32()
    c.u32()
    c.u32()
    chunks = c.u32()
    c.u64()
    c.u64()
    per_channel = c.u16_u64_map()
    c.done()
    return Statistics(count, chunks, per_channel)


@dataclass(frozen=True)
class Footer:
    """Footer fields."""

    summary_start: int
    summary_offset_start: int
    summary_crc: int


def parse_footer(record: bytes) -> Footer:
    """The Footer from the last ``FOOTER_SIZE + 8`` bytes of a file (record + closing magic)."""
    if len(record) != FOOTER_SIZE + len(MCAP_MAGIC) or record[FOOTER_SIZE:] != MCAP_MAGIC:
        raise RecordDamaged('the file does not end with the MCAP magic')
    opcode, length = PREFIX.unpack_from(record, 0)
    if opcode != OP.FOOTER or length != 20:
        raise RecordDamaged(
            f'no Footer record before the closing magic (opcode {opcode:#04x}, length {length})'
        )
    start, offset_start, crc = struct.unpack_from('<QQI', record, 9)
    return Footer(start, offset_start, crc)


#: One MessageIndex entry.
INDEX_ENTRY = np.dtype([('log_time', '<u8'), ('offset', '<u8')])


def parse_message_indexes(buf: bytes | memoryview) -> dict[int, NDArray]:
    """Every MessageIndex record in ``buf`` (the bytes after a chunk): channel id -> entries
    (INDEX_ENTRY).

    Raises RecordDamaged on anything but whole MessageIndex records (opcode 0x07) filling ``buf``.
    """
    out: dict[int, NDArray] = {}
    pos, end = 0, len(buf)
    while pos < end:
        if pos + 9 > end:
            raise RecordDamaged('a message index record is cut short')
        opcode, length = PREFIX.unpack_from(buf, pos)
        if opcode != OP.MESSAGE_INDEX or pos + 9 + length > end or length < 6:
            raise RecordDamaged(
                f'expected a message index record, found opcode {opcode:#04x} length {length}'
            )
        cid, nbytes = struct.unpack_from('<HI', buf, pos + 9)
        if nbytes != length - 6 or nbytes % 16:
            raise RecordDamaged(
                f'message index of channel {cid} declares {nbytes} entry bytes in a '
                f'{length}-byte record'
            )
        if cid in out:
            raise RecordDamaged(f'two message indexes for channel {cid} after one chunk')
        out[cid] = np.frombuffer(buf, INDEX_ENTRY, nbytes // 16, pos + 15)
        pos += 9 + length
    return out


_ZSTD: list[object] = []


def _zstd():  # noqa: ANN202 - zstandard.ZstdDecompressor
    """One reusable zstd decompressor (creating one per chunk costs more than a small chunk's
    data)."""
    if not _ZSTD:
        import zstandard

        _ZSTD.append(zstandard.ZstdDecompressor())
    return _ZSTD[0]


def decompress(
    compression: str, data: bytes | memoryview, uncompressed_size: int
) -> bytes | memoryview:
    """Chunk records decompressed (``''``, ``zstd``, ``lz4``); RecordDamaged if they do not
    decompress to exactly ``uncompressed_size`` bytes (at most :data:`MAX_CHUNK_BYTES`)."""
    if not 0 <= uncompressed_size <= MAX_CHUNK_BYTES:
        raise RecordDamaged(
            f'chunk header gives an impossible uncompressed size ({uncompressed_size} bytes)'
        )
    if compression == '':
        out = data
    elif compression == 'zstd':
        import zstandard

        try:
            out = _zstd().decompress(data, max_output_size=uncompressed_size)
        except (zstandard.ZstdError, ValueError, MemoryError) as exc:
            raise RecordDamaged(f'zstd chunk does not decompress ({exc})') from None
    elif compression == 'lz4':
        import lz4.frame

        try:
            out = lz4.frame.decompress(data)
        except (RuntimeError, ValueError, MemoryError) as exc:
            raise RecordDamaged(f'lz4 chunk does not decompress ({exc})') from None
    else:
        raise RecordDamaged(
            f'unsupported chunk compression {compression!r} (expected zstd, lz4 or none)'
        )
    if len(out) != uncompressed_size:
        raise RecordDamaged(
            f'chunk records are {len(out)} bytes, the chunk header says {uncompressed_size}'
        )
    return out


def decompress_into(compression: str, data: bytes | memoryview, out: memoryview) -> None:
    """Chunk records decompressed straight into ``out`` (whose length is the header's uncompressed
    size): zstd is decoded into it without an intermediate bytes object
    (``stream_reader.readinto``, about a third less CPU than a one-shot ``decompress`` of a 64 KiB
    chunk, and no copy); lz4 and uncompressed records are copied in. RecordDamaged as for
    :func:`decompress` (also when the frame holds more or fewer bytes)."""
    size = len(out)
    if not 0 <= size <= MAX_CHUNK_BYTES:
        raise RecordDamaged(f'chunk header gives an impossible uncompressed size ({size} bytes)')
    if compression != 'zstd':
        records = decompress(compression, data, size)
        out[:] = records
        return
    import zstandard

    filled = 0
    try:
        with _zstd().stream_reader(data, read_across_frames=False) as reader:
            while filled < size:
                got = reader.readinto(out[filled:])
                if not got:
                    break
                filled += got
            extra = reader.read(1) if filled == size else b''
    except (zstandard.ZstdError, ValueError, MemoryError) as exc:
        raise RecordDamaged(f'zstd chunk does not decompress ({exc})') from None
    if filled != size or extra:
        more = 'more than' if extra else f'{filled} bytes, not'
        raise RecordDamaged(
            f'chunk records decompress to {more} the {size} bytes the chunk header says'
        )
