"""Link protocol v1 between the host bridge and the DAC/encoder board (pure encode/decode, no I/O).

The byte layout is specified in ``docs/hw_protocol.md``; this module is its only implementation. All fields
are little-endian. One frame is

    header (12 B) | payload | crc32 (4 B)

with header ``magic u16 = 0xA55A, version u8 = 1, msg_type u8, seq u32, host_time_us u32`` and
``crc32 = zlib.crc32(header + payload)`` (CRC-32/ISO-HDLC). Over UDP one datagram carries one frame; over a
byte stream (serial, USB-CDC, pty) each frame is COBS-encoded and terminated by a 0x00 delimiter.

DAC codes map the DAC range linearly: ``code = round((v - v_lo) / (v_hi - v_lo) * 65535)``, by default
``v_lo = 0 V``, ``v_hi = 10 V`` (one code = 152.6 uV).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control.errors import HardwareError

__all__ = [
    'MAGIC', 'VERSION', 'HEADER_SIZE', 'CRC_SIZE', 'CODE_MAX', 'CLEAR_FAULT_TOKEN',
    'MsgType', 'CmdFlags', 'Status', 'DeviceFault', 'ProtocolError',
    'Header', 'CmdSet', 'CmdClearFault', 'CmdConfig', 'RspState', 'Message',
    'encode', 'decode', 'cobs_encode', 'cobs_decode', 'StreamDeframer',
    'volts_to_codes', 'codes_to_volts', 'seq_newer', 'u32_delta', 'i32_delta',
]

MAGIC = 0xA55A
VERSION = 1
HEADER_SIZE = 12
CRC_SIZE = 4
CODE_MAX = 65535
#: Constant a CLEAR_FAULT must carry, so that a stray frame cannot clear a latched fault by accident.
CLEAR_FAULT_TOKEN = 0xC1EA12F0

_HEADER = struct.Struct('<HBBII')
_CMD_SET = struct.Struct('<3HH')
_CMD_CLEAR = struct.Struct('<II')
_CMD_CONFIG = struct.Struct('<HH3H')
_RSP_STATE = struct.Struct('<II3i3HHI')


class MsgType(IntEnum):
    """Message types (``msg_type`` header byte)."""

    CMD_SET = 0x01
    CMD_CLEAR_FAULT = 0x02
    CMD_CONFIG = 0x03
    RSP_STATE = 0x81


class CmdFlags(IntFlag):
    """``flags`` of CMD_SET."""

    NONE = 0
    ENABLE = 1 << 0
    REQUEST_STATUS = 1 << 1
    KEEPALIVE = 1 << 2        # not a sample: feeds the watchdog; a lockstep device does not advance its plant


class Status(IntFlag):
    """``status`` bits of RSP_STATE (state at the moment the reply was built)."""

    NONE = 0
    ENABLED = 1 << 0
    WATCHDOG_TRIPPED = 1 << 1
    CRC_ERRORS = 1 << 2          # at least one bad frame since the previous reply
    ENCODER_ERROR_1 = 1 << 3
    ENCODER_ERROR_2 = 1 << 4
    ENCODER_ERROR_3 = 1 << 5
    CLAMP_ACTIVE = 1 << 6
    SLEW_LIMITED = 1 << 7
    CONFIGURED = 1 << 8


ENCODER_ERRORS = Status.ENCODER_ERROR_1 | Status.ENCODER_ERROR_2 | Status.ENCODER_ERROR_3


class DeviceFault(IntFlag):
    """``fault_latched`` bits of RSP_STATE (cleared only by CMD_CLEAR_FAULT)."""

    NONE = 0
    WATCHDOG = 1 << 0
    ENCODER = 1 << 1


class ProtocolError(HardwareError):
    """A frame could not be decoded; ``reason`` is one of short/magic/version/type/length/crc/cobs."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f'link protocol: {reason}: {detail}')
        self.reason = reason


@dataclass(frozen=True)
class Header:
    """Frame header: message type, sequence number and the host time echoed for round-trip timing."""

    msg_type: MsgType
    seq: int
    host_time_us: int


@dataclass(frozen=True)
class CmdSet:
    """Set-point: three DAC codes (0..65535) and flags (bit0 enable, bit1 request status)."""

    dac: tuple[int, int, int]
    flags: CmdFlags = CmdFlags.ENABLE | CmdFlags.REQUEST_STATUS


@dataclass(frozen=True)
class CmdClearFault:
    """Clear the faults in ``fault_mask`` (token must be :data:`CLEAR_FAULT_TOKEN`)."""

    fault_mask: int = 0xFFFFFFFF
    token: int = CLEAR_FAULT_TOKEN


@dataclass(frozen=True)
class CmdConfig:
    """Device configuration: watchdog (ms), slew limit (codes per ms, 0 = off) and the safe codes."""

    watchdog_ms: int
    slew_codes_per_ms: int
    safe_code: tuple[int, int, int]


@dataclass(frozen=True)
class RspState:
    """Device state: echoed seq, counter latch time (us), three counters, applied codes, status, faults."""

    echo_seq: int
    dev_time_us: int
    count: tuple[int, int, int]
    dac_applied: tuple[int, int, int]
    status: Status
    fault_latched: DeviceFault


Payload = CmdSet | CmdClearFault | CmdConfig | RspState


@dataclass(frozen=True)
class Message:
    """A decoded frame."""

    header: Header
    payload: Payload = field(repr=True)


_PAYLOAD_OF = {CmdSet: MsgType.CMD_SET, CmdClearFault: MsgType.CMD_CLEAR_FAULT,
               CmdConfig: MsgType.CMD_CONFIG, RspState: MsgType.RSP_STATE}
_SIZE_OF = {MsgType.CMD_SET: _CMD_SET.size, MsgType.CMD_CLEAR_FAULT: _CMD_CLEAR.size,
            MsgType.CMD_CONFIG: _CMD_CONFIG.size, MsgType.RSP_STATE: _RSP_STATE.size}


def _u16(value: int, name: str) -> int:
    if not 0 <= int(value) <= 0xFFFF:
        raise ProtocolError('range', f'{name} = {value} does not fit u16')
    return int(value)


def _wrap_i32(value: int) -> int:
    """Two's-complement wrap of an encoder count to int32 (counters are 32-bit on the device)."""
    return ((int(value) + 2**31) % 2**32) - 2**31


def encode(payload: Payload, *, seq: int, host_time_us: int) -> bytes:
    """Build one frame (header + payload + CRC-32) for ``payload``.

    ``seq`` and ``host_time_us`` are taken modulo 2**32.
    """
    msg_type = _PAYLOAD_OF[type(payload)]
    head = _HEADER.pack(MAGIC, VERSION, int(msg_type), int(seq) & 0xFFFFFFFF, int(host_time_us) & 0xFFFFFFFF)
    if isinstance(payload, CmdSet):
        body = _CMD_SET.pack(*(_u16(c, 'dac') for c in payload.dac), int(payload.flags) & 0xFFFF)
    elif isinstance(payload, CmdClearFault):
        body = _CMD_CLEAR.pack(int(payload.fault_mask) & 0xFFFFFFFF, int(payload.token) & 0xFFFFFFFF)
    elif isinstance(payload, CmdConfig):
        body = _CMD_CONFIG.pack(_u16(payload.watchdog_ms, 'watchdog_ms'),
                                _u16(payload.slew_codes_per_ms, 'slew_codes_per_ms'),
                                *(_u16(c, 'safe_code') for c in payload.safe_code))
    else:
        body = _RSP_STATE.pack(int(payload.echo_seq) & 0xFFFFFFFF, int(payload.dev_time_us) & 0xFFFFFFFF,
                               *(_wrap_i32(c) for c in payload.count),
                               *(_u16(c, 'dac_applied') for c in payload.dac_applied),
                               int(payload.status) & 0xFFFF, int(payload.fault_latched) & 0xFFFFFFFF)
    frame = head + body
    return frame + struct.pack('<I', zlib.crc32(frame))


def decode(frame: bytes) -> Message:
    """Parse and check one frame.

    Raises
    ------
    ProtocolError
        With ``reason`` short, crc, magic, version, type or length.
    """
    if len(frame) < HEADER_SIZE + CRC_SIZE:
        raise ProtocolError('short', f'{len(frame)} bytes, need at least {HEADER_SIZE + CRC_SIZE}')
    body, (crc,) = frame[:-CRC_SIZE], struct.unpack('<I', frame[-CRC_SIZE:])
    if zlib.crc32(body) != crc:
        raise ProtocolError('crc', f'crc32 0x{zlib.crc32(body):08x} != 0x{crc:08x} in a {len(frame)} byte frame')
    magic, version, msg_type, seq, host_time_us = _HEADER.unpack_from(body)
    if magic != MAGIC:
        raise ProtocolError('magic', f'0x{magic:04x} != 0x{MAGIC:04x}')
    if version != VERSION:
        raise ProtocolError('version', f'{version} != {VERSION}')
    try:
        mtype = MsgType(msg_type)
    except ValueError:
        raise ProtocolError('type', f'unknown msg_type 0x{msg_type:02x}') from None
    payload_bytes = body[HEADER_SIZE:]
    if len(payload_bytes) != _SIZE_OF[mtype]:
        raise ProtocolError('length', f'{mtype.name} payload has {len(payload_bytes)} bytes, expected {_SIZE_OF[mtype]}')
    header = Header(mtype, seq, host_time_us)
    if mtype is MsgType.CMD_SET:
        c0, c1, c2, flags = _CMD_SET.unpack(payload_bytes)
        payload: Payload = CmdSet((c0, c1, c2), CmdFlags(flags & 0x7))
    elif mtype is MsgType.CMD_CLEAR_FAULT:
        payload = CmdClearFault(*_CMD_CLEAR.unpack(payload_bytes))
    elif mtype is MsgType.CMD_CONFIG:
        wd, slew, s0, s1, s2 = _CMD_CONFIG.unpack(payload_bytes)
        payload = CmdConfig(wd, slew, (s0, s1, s2))
    else:
        echo, dev_t, n0, n1, n2, d0, d1, d2, status, faults = _RSP_STATE.unpack(payload_bytes)
        payload = RspState(echo, dev_t, (n0, n1, n2), (d0, d1, d2), Status(status & 0x1FF),
                           DeviceFault(faults & 0x3))
    return Message(header, payload)


# ---------------------------------------------------------------------------------------------- framing
def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the result holds no 0x00 (the delimiter is not appended).

    A block of 254 non-zero bytes is emitted with code 0xFF and carries no implied zero; a trailing empty
    block after such a block at the very end of the data is not emitted (the canonical encoding).
    """
    out = bytearray()
    block = bytearray()
    full_at_end = False
    for byte in data:
        full_at_end = False
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
                full_at_end = True
    if not full_at_end:
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode` (input without the 0x00 delimiter).

    Raises
    ------
    ProtocolError
        reason ``cobs`` if the input holds a zero byte or a code runs past the end.
    """
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise ProtocolError('cobs', f'zero byte at offset {i}')
        end = i + code
        chunk = data[i + 1:end]
        if len(chunk) != code - 1:
            raise ProtocolError('cobs', f'code {code} at offset {i} runs past the end ({n} bytes)')
        if 0 in chunk:
            raise ProtocolError('cobs', f'zero byte inside block at offset {i}')
        out += chunk
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)


class StreamDeframer:
    """Split a byte stream into COBS frames at 0x00 delimiters (bounded buffer).

    ``feed(data)`` returns the decoded frames completed by ``data``; frames that fail COBS decoding are
    counted in ``errors`` and skipped, and a buffer that grows past ``max_frame`` bytes without a delimiter
    is discarded (counted too), so a noisy line can never exhaust memory.
    """

    def __init__(self, *, max_frame: int = 512) -> None:
        self._buf = bytearray()
        self.max_frame = max_frame
        self.errors = 0

    def feed(self, data: bytes) -> list[bytes]:
        """Add ``data``; return the complete frames (COBS-decoded, delimiter removed)."""
        frames: list[bytes] = []
        for byte in data:
            if byte == 0:
                if self._buf:
                    try:
                        frames.append(cobs_decode(bytes(self._buf)))
                    except ProtocolError:
                        self.errors += 1
                self._buf.clear()
            else:
                self._buf.append(byte)
                if len(self._buf) > self.max_frame:
                    self._buf.clear()
                    self.errors += 1
        return frames


# ---------------------------------------------------------------------------------------------- numbers
def volts_to_codes(volts: ArrayLike, *, v_lo: float = 0.0, v_hi: float = 10.0) -> NDArray[np.int64]:
    """DAC codes for ``volts``: ``round((v - v_lo) / (v_hi - v_lo) * 65535)`` clipped to 0..65535.

    The caller must pass finite volts (the safety supervisor guarantees it).
    """
    v = np.asarray(volts, dtype=float)
    codes = np.rint((v - v_lo) / (v_hi - v_lo) * CODE_MAX)
    return np.clip(codes, 0, CODE_MAX).astype(np.int64)


def codes_to_volts(codes: ArrayLike, *, v_lo: float = 0.0, v_hi: float = 10.0) -> NDArray[np.float64]:
    """Volts for DAC ``codes``: ``v_lo + code / 65535 * (v_hi - v_lo)``."""
    return v_lo + np.asarray(codes, dtype=float) / CODE_MAX * (v_hi - v_lo)


def u32_delta(new: int, old: int) -> int:
    """Signed difference ``new - old`` of two u32 counters (serial-number arithmetic, window 2**31)."""
    d = (int(new) - int(old)) & 0xFFFFFFFF
    return d - 0x100000000 if d >= 0x80000000 else d


def seq_newer(new: int, old: int) -> bool:
    """True if sequence number ``new`` is newer than ``old`` (mod 2**32, window 2**31)."""
    return u32_delta(new, old) > 0


def i32_delta(new: int, old: int) -> int:
    """Wrap-aware difference of two int32 encoder counters (used to unwrap them to int64)."""
    return u32_delta(int(new) & 0xFFFFFFFF, int(old) & 0xFFFFFFFF)
