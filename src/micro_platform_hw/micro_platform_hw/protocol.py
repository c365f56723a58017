"""Link protocol v2 between the host bridge and the DAC/encoder board (pure encode/decode, no I/O).

The byte layout is specified in ``docs/hw_protocol.md``; this module is its only implementation.
All fields are little-endian. One frame is

    header (16 B) | payload | tag (16 B)

with header ``magic u16 = 0xA55A, version u8 = 2, msg_type u8, session_id u32, seq u32,
host_time_us u32`` and ``tag = HMAC-SHA256(key, header + payload)[:16]``, the key being the
sender's per-session key (:func:`~micro_platform_hw.link_crypto.session_keys`). The one frame
without a key is HELLO (it opens a session; its tag is 16 zero bytes). Over UDP one datagram
carries one frame; over a byte stream (serial, USB-CDC, pty) each frame is COBS-encoded and
terminated by a 0x00 delimiter. The session logic (handshake, replay window, peer binding) is in
:mod:`micro_platform_hw.link_session`.

DAC codes map the DAC range linearly: ``code = round((v - v_lo) / (v_hi - v_lo) * 65535)``, by
default ``v_lo = 0 V``, ``v_hi = 10 V`` (one code = 152.6 uV).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control.errors import HardwareError
from micro_platform_hw.link_crypto import NONCE_SIZE, TAG_SIZE, frame_tag, tags_equal

__all__ = [
    'MAGIC',
    'VERSION',
    'HEADER_SIZE',
    'TAG_SIZE',
    'CODE_MAX',
    'RESERVED_TYPES',
    'MsgType',
    'CmdFlags',
    'Status',
    'DeviceFault',
    'ProtocolError',
    'Header',
    'CmdSet',
    'CmdClearFault',
    'CmdConfig',
    'Hello',
    'Challenge',
    'RspState',
    'Message',
    'CmdCoarseSet',
    'RspCoarseState',
    'CoarseFlags',
    'CoarseStatus',
    'COARSE_POSITION_LSB_M',
    'COARSE_VELOCITY_LSB_M_S',
    'encode',
    'decode',
    'peek',
    'cobs_encode',
    'cobs_decode',
    'StreamDeframer',
    'volts_to_codes',
    'codes_to_volts',
    'seq_newer',
    'u32_delta',
    'i32_delta',
]

MAGIC = 0xA55A
VERSION = 2
HEADER_SIZE = 16
CODE_MAX = 65535
_ZERO_TAG = bytes(TAG_SIZE)

_HEADER = struct.Struct('<HBBIII')
_CMD_SET = struct.Struct('<3HH')
_CMD_CLEAR = struct.Struct('<I')
_CMD_CONFIG = struct.Struct('<HH3H')
_HELLO = struct.Struct(f'<{NONCE_SIZE}s')
_CHALLENGE = struct.Struct(f'<{NONCE_SIZE}s{NONCE_SIZE}sI')
_RSP_STATE = struct.Struct('<II3i3HHI')
_CMD_COARSE_SET = struct.Struct('<3i3iHH')
_RSP_COARSE_STATE = struct.Struct('<II3i3i3iHH')

#: Coarse axes on the wire (CMD_COARSE_SET, RSP_COARSE_STATE): signed 32-bit fixed point, 1 nm per
#: LSB for positions (range +/-2.1 m) and 1 nm/s per LSB for velocities (+/-2.1 m/s); ``round(value
#: / LSB)``.
COARSE_POSITION_LSB_M = 1e-9
COARSE_VELOCITY_LSB_M_S = 1e-9


class MsgType(IntEnum):
    """Message types (``msg_type`` header byte). 0x01-0x0F host -> device commands, 0x10 the
    handshake opener, 0x81-0x8F device -> host state, 0x90 the handshake answer."""

    CMD_SET = 0x01
    CMD_CLEAR_FAULT = 0x02
    CMD_CONFIG = 0x03
    CMD_COARSE_SET = 0x04
    HELLO = 0x10
    RSP_STATE = 0x81
    RSP_COARSE_STATE = 0x82
    CHALLENGE = 0x90


#: Type code reserved for the coarse axes; not implemented by this version (the device's coarse
#: limits are its own): a device drops it as an unknown type, a host never sends it.
RESERVED_TYPES = {
    0x05: 'CMD_COARSE_CONFIG (host -> device: coarse limits, speeds; configuring state only)',
}


class CmdFlags(IntFlag):
    """``flags`` of CMD_SET."""

    NONE = 0
    ENABLE = 1 << 0
    REQUEST_STATUS = 1 << 1
    KEEPALIVE = (
        1 << 2
    )  # not a sample: feeds the watchdog; a lockstep device does not advance its plant


class Status(IntFlag):
    """``status`` bits of RSP_STATE (state at the moment the reply was built)."""

    NONE = 0
    ENABLED = 1 << 0
    WATCHDOG_TRIPPED = 1 << 1
    BAD_FRAMES = (
        1 << 2
    )  # at least one frame failed format, tag, session or replay checks since the last reply
    ENCODER_ERROR_1 = 1 << 3
    ENCODER_ERROR_2 = 1 << 4
    ENCODER_ERROR_3 = 1 << 5
    CLAMP_ACTIVE = 1 << 6
    SLEW_LIMITED = 1 << 7
    CONFIGURED = 1 << 8  # a CMD_CONFIG was accepted in this session
    CONFIG_REFUSED = (
        1 << 9
    )  # the CMD_CONFIG answered was refused (not configuring, or a zero watchdog/slew)


ENCODER_ERRORS = Status.ENCODER_ERROR_1 | Status.ENCODER_ERROR_2 | Status.ENCODER_ERROR_3
_STATUS_MASK = 0x3FF


class DeviceFault(IntFlag):
    """``fault_latched`` bits of RSP_STATE (cleared only by an authenticated CMD_CLEAR_FAULT)."""

    NONE = 0
    WATCHDOG = 1 << 0
    ENCODER = 1 << 1


class ProtocolError(HardwareError):
    """A frame could not be decoded; ``reason`` is one of
    short/magic/version/type/length/tag/cobs/range."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f'link protocol: {reason}: {detail}')
        self.reason = reason


class CoarseFlags(IntFlag):
    """``flags`` of CMD_COARSE_SET."""

    NONE = 0
    ENABLE = 1 << 0  # follow the set-point; without it the axes hold where they are (velocity 0)


class CoarseStatus(IntFlag):
    """``status`` bits of RSP_COARSE_STATE."""

    NONE = 0
    ENABLED = 1 << 0  # the axes follow the host's set-points (else they hold)
    LIMIT_1 = 1 << 1  # the set-point of axis 1 was outside its travel and was clamped
    LIMIT_2 = 1 << 2
    LIMIT_3 = 1 << 3
    HOLDING = (
        1 << 4
    )  # holding: no set-point in this session yet, not enabled, a fine fault latched


COARSE_LIMITS = CoarseStatus.LIMIT_1 | CoarseStatus.LIMIT_2 | CoarseStatus.LIMIT_3


@dataclass(frozen=True)
class Header:
    """Frame header: type, session, sequence number and the host time echoed for round-trip
    timing."""

    msg_type: MsgType
    seq: int
    host_time_us: int
    session_id: int = 0


@dataclass(frozen=True)
class CmdSet:
    """Set-point: three DAC codes (0..65535) and flags (bit0 enable, bit1 request status, bit2
    keep-alive)."""

    dac: tuple[int, int, int]
    flags: CmdFlags = CmdFlags.ENABLE | CmdFlags.REQUEST_STATUS


@dataclass(frozen=True)
class CmdClearFault:
    """Clear the latched faults in ``fault_mask`` (authenticated like every frame; no token)."""

    fault_mask: int = 0xFFFFFFFF


@dataclass(frozen=True)
class CmdConfig:
    """Device configuration: watchdog (ms, >= 1), slew limit (codes per ms, >= 1) and the safe
    codes."""

    watchdog_ms: int
    slew_codes_per_ms: int
    safe_code: tuple[int, int, int]


@dataclass(frozen=True)
class Hello:
    """Opens a session: the host's fresh random nonce."""

    host_nonce: bytes


@dataclass(frozen=True)
class Challenge:
    """The device's answer to HELLO: the host nonce echoed, the device's nonce, its boot id (random
    at power-up). Tagged with the new session's device key: verifying it proves the device holds
    the key."""

    host_nonce: bytes
    device_nonce: bytes
    boot_id: int


@dataclass(frozen=True)
class RspState:
    """Device state: echoed seq, counter latch time (us), three counters, applied codes, status,
    faults."""

    echo_seq: int
    dev_time_us: int
    count: tuple[int, int, int]
    dac_applied: tuple[int, int, int]
    status: Status
    fault_latched: DeviceFault


@dataclass(frozen=True)
class CmdCoarseSet:
    """Coarse set-points of Y_C1..3 with their velocity feedforward, in wire units (nm, nm/s; i32),
    and flags. Applied by the next CMD_SET that is a sample; not answered on its own."""

    position_nm: tuple[int, int, int]
    velocity_nm_s: tuple[int, int, int]
    flags: CoarseFlags = CoarseFlags.ENABLE


@dataclass(frozen=True)
class RspCoarseState:
    """Coarse state sent just before the RSP_STATE of the same CMD_SET (same ``echo_seq`` and
    ``dev_time_us``): encoder positions (nm), velocities (nm/s), the set-point in force (nm, after
    the travel clamp), status."""

    echo_seq: int
    dev_time_us: int
    position_nm: tuple[int, int, int]
    velocity_nm_s: tuple[int, int, int]
    setpoint_nm: tuple[int, int, int]
    status: CoarseStatus


Payload = (
    CmdSet
    | CmdClearFault
    | CmdConfig
    | Hello
    | Challenge
    | RspState
    | CmdCoarseSet
    | RspCoarseState
)


@dataclass(frozen=True)
class Message:
    """A decoded frame."""

    header: Header
    payload: Payload = field(repr=True)


_PAYLOAD_OF = {
    CmdSet: MsgType.CMD_SET,
    CmdClearFault: MsgType.CMD_CLEAR_FAULT,
    CmdConfig: MsgType.CMD_CONFIG,
    Hello: MsgType.HELLO,
    Challenge: MsgType.CHALLENGE,
    RspState: MsgType.RSP_STATE,
    CmdCoarseSet: MsgType.CMD_COARSE_SET,
    RspCoarseState: MsgType.RSP_COARSE_STATE,
}
_SIZE_OF = {
    MsgType.CMD_SET: _CMD_SET.size,
    MsgType.CMD_CLEAR_FAULT: _CMD_CLEAR.size,
    MsgType.CMD_CONFIG: _CMD_CONFIG.size,
    MsgType.HELLO: _HELLO.size,
    MsgType.CHALLENGE: _CHALLENGE.size,
    MsgType.RSP_STATE: _RSP_STATE.size,
    MsgType.CMD_COARSE_SET: _CMD_COARSE_SET.size,
    MsgType.RSP_COARSE_STATE: _RSP_COARSE_STATE.size,
}


def _u16(value: int, name: str) -> int:
    if not 0 <= int(value) <= 0xFFFF:
        raise ProtocolError('range', f'{name} = {value} does not fit u16')
    return int(value)


def _nonce(value: bytes, name: str) -> bytes:
    if len(value) != NONCE_SIZE:
        raise ProtocolError('range', f'{name} must be {NONCE_SIZE} bytes, got {len(value)}')
    return bytes(value)


def _i32(value: int, name: str) -> int:
    if not -(2**31) <= int(value) < 2**31:
        raise ProtocolError('range', f'{name} = {value} does not fit i32')
    return int(value)


def _wrap_i32(value: int) -> int:
    """Two's-complement wrap of an encoder count to int32 (counters are 32-bit on the device)."""
    return ((int(value) + 2**31) % 2**32) - 2**31


def _body(payload: Payload) -> bytes:
    if isinstance(payload, CmdSet):
        return _CMD_SET.pack(*(_u16(c, 'dac') for c in payload.dac), int(payload.flags) & 0xFFFF)
    if isinstance(payload, CmdClearFault):
        return _CMD_CLEAR.pack(int(payload.fault_mask) & 0xFFFFFFFF)
    if isinstance(payload, CmdConfig):
        return _CMD_CONFIG.pack(
            _u16(payload.watchdog_ms, 'watchdog_ms'),
            _u16(payload.slew_codes_per_ms, 'slew_codes_per_ms'),
            *(_u16(c, 'safe_code') for c in payload.safe_code),
        )
    if isinstance(payload, Hello):
        return _HELLO.pack(_nonce(payload.host_nonce, 'host_nonce'))
    if isinstance(payload, CmdCoarseSet):
        return _CMD_COARSE_SET.pack(
            *(_i32(v, 'position_nm') for v in payload.position_nm),
            *(_i32(v, 'velocity_nm_s') for v in payload.velocity_nm_s),
            int(payload.flags) & 0xFFFF,
            0,
        )
    if isinstance(payload, RspCoarseState):
        return _RSP_COARSE_STATE.pack(
            int(payload.echo_seq) & 0xFFFFFFFF,
            int(payload.dev_time_us) & 0xFFFFFFFF,
            *(_i32(v, 'position_nm') for v in payload.position_nm),
            *(_i32(v, 'velocity_nm_s') for v in payload.velocity_nm_s),
            *(_i32(v, 'setpoint_nm') for v in payload.setpoint_nm),
            int(payload.status) & 0xFFFF,
            0,
        )
    if isinstance(payload, Challenge):
        return _CHALLENGE.pack(
            _nonce(payload.host_nonce, 'host_nonce'),
            _nonce(payload.device_nonce, 'device_nonce'),
            int(payload.boot_id) & 0xFFFFFFFF,
        )
    return _RSP_STATE.pack(
        int(payload.echo_seq) & 0xFFFFFFFF,
        int(payload.dev_time_us) & 0xFFFFFFFF,
        *(_wrap_i32(c) for c in payload.count),
        *(_u16(c, 'dac_applied') for c in payload.dac_applied),
        int(payload.status) & 0xFFFF,
        int(payload.fault_latched) & 0xFFFFFFFF,
    )


def encode(
    payload: Payload, *, seq: int, host_time_us: int, session_id: int = 0, key: bytes | None
) -> bytes:
    """Build one frame: header + payload + tag (``HMAC-SHA256(key, header + payload)[:16]``).

    ``key`` is the sender's session key; only a HELLO goes without one (``key=None``, zero tag).
    ``seq``, ``session_id`` and ``host_time_us`` are taken modulo 2**32.
    """
    msg_type = _PAYLOAD_OF[type(payload)]
    if key is None and msg_type is not MsgType.HELLO:
        raise ProtocolError('tag', f'{msg_type.name} needs a session key')
    head = _HEADER.pack(
        MAGIC,
        VERSION,
        int(msg_type),
        int(session_id) & 0xFFFFFFFF,
        int(seq) & 0xFFFFFFFF,
        int(host_time_us) & 0xFFFFFFFF,
    )
    frame = head + _body(payload)
    return frame + (_ZERO_TAG if key is None else frame_tag(key, frame))


def peek(frame: bytes) -> Header:
    """Check the structure of ``frame`` (size, magic, version, type, length) and return its header,
    without authenticating it: use only to pick the key (the session) for :func:`decode`.

    Raises
    ------
    ProtocolError
        With ``reason`` short, magic, version, type or length.
    """
    if len(frame) < HEADER_SIZE + TAG_SIZE:
        raise ProtocolError('short', f'{len(frame)} bytes, need at least {HEADER_SIZE + TAG_SIZE}')
    magic, version, msg_type, session_id, seq, host_time_us = _HEADER.unpack_from(frame)
    if magic != MAGIC:
        raise ProtocolError('magic', f'0x{magic:04x} != 0x{MAGIC:04x}')
    if version != VERSION:
        raise ProtocolError('version', f'{version} != {VERSION} (a protocol v{version} peer?)')
    try:
        mtype = MsgType(msg_type)
    except ValueError:
        what = RESERVED_TYPES.get(msg_type, 'unknown')
        raise ProtocolError('type', f'msg_type 0x{msg_type:02x} ({what.split(" ")[0]})') from None
    n = len(frame) - HEADER_SIZE - TAG_SIZE
    if n != _SIZE_OF[mtype]:
        raise ProtocolError(
            'length', f'{mtype.name} payload has {n} bytes, expected {_SIZE_OF[mtype]}'
        )
    return Header(mtype, seq, host_time_us, session_id)


def decode(frame: bytes, *, key: bytes | None) -> Message:
    """Parse ``frame`` and verify its tag with ``key`` (constant time) before reading the payload.

    A HELLO carries no tag (``key`` is ignored for it); any other frame with ``key=None`` fails.

    Raises
    ------
    ProtocolError
        With ``reason`` short, magic, version, type, length or tag.
    """
    header = peek(frame)
    data, tag = frame[:-TAG_SIZE], frame[-TAG_SIZE:]
    if header.msg_type is not MsgType.HELLO:
        if key is None or not tags_equal(frame_tag(key, data), tag):
            raise ProtocolError(
                'tag',
                f'{header.msg_type.name} frame fails authentication (session '
                f'0x{header.session_id:08x}, seq {header.seq})',
            )
    payload_bytes = data[HEADER_SIZE:]
    mtype = header.msg_type
    if mtype is MsgType.CMD_SET:
        c0, c1, c2, flags = _CMD_SET.unpack(payload_bytes)
        payload: Payload = CmdSet((c0, c1, c2), CmdFlags(flags & 0x7))
    elif mtype is MsgType.CMD_CLEAR_FAULT:
        payload = CmdClearFault(*_CMD_CLEAR.unpack(payload_bytes))
    elif mtype is MsgType.CMD_CONFIG:
        wd, slew, s0, s1, s2 = _CMD_CONFIG.unpack(payload_bytes)
        payload = CmdConfig(wd, slew, (s0, s1, s2))
    elif mtype is MsgType.HELLO:
        payload = Hello(*_HELLO.unpack(payload_bytes))
    elif mtype is MsgType.CHALLENGE:
        payload = Challenge(*_CHALLENGE.unpack(payload_bytes))
    elif mtype is MsgType.CMD_COARSE_SET:
        v = _CMD_COARSE_SET.unpack(payload_bytes)
        payload = CmdCoarseSet((v[0], v[1], v[2]), (v[3], v[4], v[5]), CoarseFlags(v[6] & 0x1))
    elif mtype is MsgType.RSP_COARSE_STATE:
        v = _RSP_COARSE_STATE.unpack(payload_bytes)
        payload = RspCoarseState(
            v[0],
            v[1],
            (v[2], v[3], v[4]),
            (v[5], v[6], v[7]),
            (v[8], v[9], v[10]),
            CoarseStatus(v[11] & 0x1F),
        )
    else:
        echo, dev_t, n0, n1, n2, d0, d1, d2, status, faults = _RSP_STATE.unpack(payload_bytes)
        payload = RspState(
            echo,
            dev_t,
            (n0, n1, n2),
            (d0, d1, d2),
            Status(status & _STATUS_MASK),
            DeviceFault(faults & 0x3),
        )
    return Message(header, payload)


# ---------------------------------------------------------------------------------------------- fr
def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the result holds no 0x00 (the delimiter is not appended).

    A block of 254 non-zero bytes is emitted with code 0xFF and carries no implied zero; a trailing
    empty block after such a block at the very end of the data is not emitted (the canonical
    encoding).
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
        chunk = data[i + 1 : end]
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

    ``feed(data)`` returns the decoded frames completed by ``data``; frames that fail COBS decoding
    are counted in ``errors`` and skipped, and a buffer that grows past ``max_frame`` bytes without
    a delimiter is discarded (counted too), so a noisy line can never exhaust memory.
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


# ---------------------------------------------------------------------------------------------- nu
def volts_to_codes(
    volts: ArrayLike, *, v_lo: float = 0.0, v_hi: float = 10.0
) -> NDArray[np.int64]:
    """DAC codes for ``volts``: ``round((v - v_lo) / (v_hi - v_lo) * 65535)`` clipped to 0..65535.

    The caller must pass finite volts (the safety supervisor guarantees it).
    """
    v = np.asarray(volts, dtype=float)
    codes = np.rint((v - v_lo) / (v_hi - v_lo) * CODE_MAX)
    return np.clip(codes, 0, CODE_MAX).astype(np.int64)


def codes_to_volts(
    codes: ArrayLike, *, v_lo: float = 0.0, v_hi: float = 10.0
) -> NDArray[np.float64]:
    """Volts for DAC ``codes``: ``v_lo + code / 65535 * (v_hi - v_lo)``."""
    return v_lo + np.asarray(codes, dtype=float) / CODE_MAX * (v_hi - v_lo)


def u32_delta(new: int, old: int) -> int:
    """Signed difference ``new - old`` of two u32 counters (serial-number arithmetic, window
    2**31)."""
    d = (int(new) - int(old)) & 0xFFFFFFFF
    return d - 0x100000000 if d >= 0x80000000 else d


def seq_newer(new: int, old: int) -> bool:
    """True if sequence number ``new`` is newer than ``old`` (mod 2**32, window 2**31)."""
    return u32_delta(new, old) > 0


def i32_delta(new: int, old: int) -> int:
    """Wrap-aware difference of two int32 encoder counters (used to unwrap them to int64)."""
    return u32_delta(int(new) & 0xFFFFFFFF, int(old) & 0xFFFFFFFF)
