"""Link protocol v1: byte layout, CRC, COBS framing, sequence arithmetic (references built independently)."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from micro_platform_hw import protocol as P


def _crc32_bitwise(data: bytes) -> int:
    """CRC-32/ISO-HDLC written out bit by bit (reflected poly 0xEDB88320), independent of zlib."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def test_crc_is_crc32_iso_hdlc() -> None:
    """The catalogue check value of CRC-32/ISO-HDLC is 0xCBF43926 for b'123456789'."""
    assert _crc32_bitwise(b'123456789') == 0xCBF43926
    frame = P.encode(P.CmdSet((1, 2, 3)), seq=7, host_time_us=9)
    assert struct.unpack('<I', frame[-4:])[0] == _crc32_bitwise(frame[:-4])


def test_cmd_set_golden_bytes() -> None:
    """CMD_SET layout written out by hand from docs/hw_protocol.md (24 bytes, little-endian)."""
    frame = P.encode(P.CmdSet((0x1234, 0x0000, 0xFFFF), P.CmdFlags.ENABLE | P.CmdFlags.REQUEST_STATUS),
                     seq=0x01020304, host_time_us=0xAABBCCDD)
    body = bytes([0x5A, 0xA5, 0x01, 0x01, 0x04, 0x03, 0x02, 0x01, 0xDD, 0xCC, 0xBB, 0xAA,
                  0x34, 0x12, 0x00, 0x00, 0xFF, 0xFF, 0x03, 0x00])
    assert frame == body + struct.pack('<I', _crc32_bitwise(body))
    assert len(frame) == 24


def test_rsp_state_layout_and_size() -> None:
    """RSP_STATE is 48 bytes; negative counts travel as int32."""
    rsp = P.RspState(5, 123456, (-1, 2**31 - 1, -2**31), (0, 32768, 65535),
                     P.Status.ENABLED | P.Status.CONFIGURED, P.DeviceFault.WATCHDOG)
    frame = P.encode(rsp, seq=1, host_time_us=2)
    assert len(frame) == 48
    assert frame[12:16] == struct.pack('<I', 5)
    assert frame[20:24] == b'\xff\xff\xff\xff'
    assert P.decode(frame).payload == rsp


@pytest.mark.parametrize('payload', [
    P.CmdSet((0, 1, 65535), P.CmdFlags.NONE), P.CmdClearFault(), P.CmdClearFault(0x1, 0),
    P.CmdConfig(20, 6553, (0, 32768, 65535)),
    P.RspState(0xFFFFFFFF, 0, (0, -5, 7), (1, 2, 3), P.Status.WATCHDOG_TRIPPED, P.DeviceFault.NONE),
])
def test_roundtrip_every_message(payload: P.Payload) -> None:
    """encode -> decode gives back the same header and payload."""
    msg = P.decode(P.encode(payload, seq=0xFFFFFFFF, host_time_us=2**32 + 5))
    assert msg.payload == payload
    assert msg.header.seq == 0xFFFFFFFF and msg.header.host_time_us == 5


def test_every_single_bit_flip_is_detected() -> None:
    """CRC-32 catches every single-bit error in a frame (each of 24 * 8 flips raises ProtocolError)."""
    frame = P.encode(P.CmdSet((100, 200, 300)), seq=1, host_time_us=1)
    for i in range(len(frame)):
        for bit in range(8):
            bad = bytearray(frame)
            bad[i] ^= 1 << bit
            with pytest.raises(P.ProtocolError):
                P.decode(bytes(bad))


def _frame(head: bytes, body: bytes) -> bytes:
    return head + body + struct.pack('<I', _crc32_bitwise(head + body))


@pytest.mark.parametrize('frame, reason', [
    (b'', 'short'), (b'\x5a\xa5\x01', 'short'),
    (_frame(struct.pack('<HBBII', 0x1234, 1, 1, 0, 0), b'\x00' * 8), 'magic'),
    (_frame(struct.pack('<HBBII', 0xA55A, 2, 1, 0, 0), b'\x00' * 8), 'version'),
    (_frame(struct.pack('<HBBII', 0xA55A, 1, 0x7F, 0, 0), b'\x00' * 8), 'type'),
    (_frame(struct.pack('<HBBII', 0xA55A, 1, 1, 0, 0), b'\x00' * 7), 'length'),
])
def test_malformed_frames_have_a_reason(frame: bytes, reason: str) -> None:
    """Each kind of bad frame raises ProtocolError with its reason."""
    with pytest.raises(P.ProtocolError) as info:
        P.decode(frame)
    assert info.value.reason == reason


@pytest.mark.parametrize('raw, encoded', [
    (b'\x00', b'\x01\x01'), (b'\x00\x00', b'\x01\x01\x01'), (b'\x11\x22\x00\x33', b'\x03\x11\x22\x02\x33'),
    (b'\x11\x22\x33\x44', b'\x05\x11\x22\x33\x44'), (b'\x11\x00\x00\x00', b'\x02\x11\x01\x01\x01'),
    (bytes(range(1, 255)), b'\xff' + bytes(range(1, 255))),
    (bytes(range(0, 255)), b'\x01\xff' + bytes(range(1, 255))),
    (bytes(range(1, 256)), b'\xff' + bytes(range(1, 255)) + b'\x02\xff'),
])
def test_cobs_reference_vectors(raw: bytes, encoded: bytes) -> None:
    """The published COBS examples (Cheshire & Baker's scheme, as tabulated in the common references)."""
    assert P.cobs_encode(raw) == encoded
    assert P.cobs_decode(encoded) == raw


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=600))
def test_cobs_roundtrip_and_no_zero(data: bytes) -> None:
    """COBS output never holds 0x00 and decodes back."""
    enc = P.cobs_encode(data)
    assert 0 not in enc
    assert P.cobs_decode(enc) == data


def test_stream_deframer_survives_garbage_and_split_frames() -> None:
    """Frames split over reads are reassembled; garbage between delimiters is counted, not fatal."""
    f1 = P.encode(P.CmdSet((1, 2, 3)), seq=1, host_time_us=0)
    f2 = P.encode(P.CmdClearFault(), seq=2, host_time_us=0)
    stream = b'\x00' + P.cobs_encode(f1) + b'\x00' + b'\x05\x01\x00' + P.cobs_encode(f2) + b'\x00'
    d = P.StreamDeframer()
    got = []
    for i in range(0, len(stream), 5):
        got.extend(d.feed(stream[i:i + 5]))
    assert got[0] == f1 and got[-1] == f2
    assert d.errors == 1             # the '05 01' block runs past its end
    d2 = P.StreamDeframer(max_frame=16)
    assert d2.feed(b'\x01' * 100) == [] and d2.errors >= 1


def test_codes_and_volts() -> None:
    """0 V -> 0, 10 V -> 65535, 5 V -> 32768 (round half to even of 32767.5), clipped outside."""
    assert P.volts_to_codes([0.0, 10.0, 5.0]).tolist() == [0, 65535, 32768]
    assert P.volts_to_codes([-1.0, 11.0, 2.5]).tolist() == [0, 65535, 16384]
    assert P.codes_to_volts([65535])[0] == 10.0
    assert P.volts_to_codes([5.0], v_lo=-10.0, v_hi=10.0).tolist() == [49151]


def test_sequence_arithmetic_wraps() -> None:
    """seq_newer uses a 2**31 window mod 2**32; counter deltas unwrap int32."""
    assert P.seq_newer(1, 0) and not P.seq_newer(0, 1) and not P.seq_newer(5, 5)
    assert P.seq_newer(0, 0xFFFFFFFF) and P.seq_newer(10, 0xFFFFFFF0)
    assert not P.seq_newer(0x80000000, 0)
    assert P.i32_delta(-2**31, 2**31 - 1) == 1
    assert P.i32_delta(2**31 - 1, -2**31) == -1
