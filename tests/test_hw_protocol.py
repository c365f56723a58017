"""Link protocol v2: byte layout, tags, COBS framing, sequence arithmetic (references built
independently)."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from micro_platform_hw import protocol as P


KEY = bytes(range(32))


def _tag(key: bytes, data: bytes) -> bytes:
    """Reference tag: HMAC-SHA256 from the cryptography package (independent of hmac/hashlib),
    first 16 bytes."""
    from cryptography.hazmat.primitives import hashes, hmac

    h = hmac.HMAC(key, hashes.SHA256())
    h.update(data)
    return h.finalize()[:16]


def test_cmd_set_golden_bytes() -> None:
    """CMD_SET layout written out by hand from docs/hw_protocol.md (40 bytes, little-endian), tag
    from an independent HMAC implementation."""
    frame = P.encode(
        P.CmdSet((0x1234, 0x0000, 0xFFFF), P.CmdFlags.ENABLE | P.CmdFlags.REQUEST_STATUS),
        seq=0x01020304,
        host_time_us=0xAABBCCDD,
        session_id=0x11223344,
        key=KEY,
    )
    body = bytes(
        [
            0x5A,
            0xA5,
            0x02,
            0x01,
            0x44,
            0x33,
            0x22,
            0x11,
            0x04,
            0x03,
            0x02,
            0x01,
            0xDD,
            0xCC,
            0xBB,
            0xAA,
            0x34,
            0x12,
            0x00,
            0x00,
            0xFF,
            0xFF,
            0x03,
            0x00,
        ]
    )
    assert frame == body + _tag(KEY, body)
    assert len(frame) == 40


def test_rsp_state_layout_and_size() -> None:
    """RSP_STATE is 64 bytes; negative counts travel as int32."""
    rsp = P.RspState(
        5,
        123456,
        (-1, 2**31 - 1, -(2**31)),
        (0, 32768, 65535),
        P.Status.ENABLED | P.Status.CONFIGURED,
        P.DeviceFault.WATCHDOG,
    )
    frame = P.encode(rsp, seq=1, host_time_us=2, key=KEY)
    assert len(frame) == 64
    assert frame[16:20] == struct.pack('<I', 5)
    assert frame[24:28] == b'\xff\xff\xff\xff'
    assert P.decode(frame, key=KEY).payload == rsp


@pytest.mark.parametrize(
    'payload',
    [
        P.CmdSet((0, 1, 65535), P.CmdFlags.NONE),
        P.CmdClearFault(),
        P.CmdClearFault(0x1),
        P.CmdConfig(20, 6553, (0, 32768, 65535)),
        P.Hello(bytes(range(16))),
        P.Challenge(bytes(16), bytes(range(16, 32)), 0xDEADBEEF),
        P.RspState(
            0xFFFFFFFF,
            0,
            (0, -5, 7),
            (1, 2, 3),
            P.Status.WATCHDOG_TRIPPED | P.Status.CONFIG_REFUSED,
            P.DeviceFault.NONE,
        ),
    ],
)
def test_roundtrip_every_message(payload: P.Payload) -> None:
    """encode -> decode gives back the same header and payload."""
    key = None if isinstance(payload, P.Hello) else KEY
    msg = P.decode(
        P.encode(payload, seq=0xFFFFFFFF, host_time_us=2**32 + 5, session_id=7, key=key), key=key
    )
    assert msg.payload == payload
    assert (
        msg.header.seq == 0xFFFFFFFF
        and msg.header.host_time_us == 5
        and msg.header.session_id == 7
    )


def test_every_single_bit_flip_is_detected() -> None:
    """The tag catches every single-bit error (each of 40 * 8 flips raises ProtocolError)."""
    frame = P.encode(P.CmdSet((100, 200, 300)), seq=1, host_time_us=1, key=KEY)
    for i in range(len(frame)):
        for bit in range(8):
            bad = bytearray(frame)
            bad[i] ^= 1 << bit
            with pytest.raises(P.ProtocolError):
                P.decode(bytes(bad), key=KEY)


def test_wrong_key_and_missing_key_fail_authentication() -> None:
    """A frame sealed with another key, or decoded without one, fails with reason 'tag'; only HELLO
    has no tag."""
    frame = P.encode(P.CmdSet((1, 2, 3)), seq=1, host_time_us=0, key=KEY)
    for key in (bytes(32), None):
        with pytest.raises(P.ProtocolError) as info:
            P.decode(frame, key=key)
        assert info.value.reason == 'tag'
    with pytest.raises(P.ProtocolError, match='needs a session key'):
        P.encode(P.CmdConfig(1, 1, (0, 0, 0)), seq=1, host_time_us=0, key=None)


def _frame(head: bytes, body: bytes) -> bytes:
    return head + body + _tag(KEY, head + body)


@pytest.mark.parametrize(
    'frame, reason',
    [
        (b'', 'short'),
        (b'\x5a\xa5\x02', 'short'),
        (_frame(struct.pack('<HBBIII', 0x1234, 2, 1, 0, 0, 0), b'\x00' * 8), 'magic'),
        (_frame(struct.pack('<HBBIII', 0xA55A, 1, 1, 0, 0, 0), b'\x00' * 8), 'version'),
        (_frame(struct.pack('<HBBIII', 0xA55A, 2, 0x7F, 0, 0, 0), b'\x00' * 8), 'type'),
        (
            _frame(struct.pack('<HBBIII', 0xA55A, 2, 0x05, 0, 0, 0), b'\x00' * 8),
            'type',
        ),  # reserved: coarse config
        (_frame(struct.pack('<HBBIII', 0xA55A, 2, 1, 0, 0, 0), b'\x00' * 7), 'length'),
    ],
)
def test_malformed_frames_have_a_reason(frame: bytes, reason: str) -> None:
    """Each kind of bad frame raises ProtocolError with its reason."""
    with pytest.raises(P.ProtocolError) as info:
        P.decode(frame, key=KEY)
    assert info.value.reason == reason


def test_reserved_coarse_types_are_not_message_types() -> None:
    """The code still reserved for the coarse axes (configuration) is documented and not a
    decodable type."""
    assert set(P.RESERVED_TYPES) == {0x05}
    assert not set(P.RESERVED_TYPES) & {int(t) for t in P.MsgType}


@pytest.mark.parametrize(
    'raw, encoded',
    [
        (b'\x00', b'\x01\x01'),
        (b'\x00\x00', b'\x01\x01\x01'),
        (b'\x11\x22\x00\x33', b'\x03\x11\x22\x02\x33'),
        (b'\x11\x22\x33\x44', b'\x05\x11\x22\x33\x44'),
        (b'\x11\x00\x00\x00', b'\x02\x11\x01\x01\x01'),
        (bytes(range(1, 255)), b'\xff' + bytes(range(1, 255))),
        (bytes(range(0, 255)), b'\x01\xff' + bytes(range(1, 255))),
        (bytes(range(1, 256)), b'\xff' + bytes(range(1, 255)) + b'\x02\xff'),
    ],
)
def test_cobs_reference_vectors(raw: bytes, encoded: bytes) -> None:
    """The published COBS examples (Cheshire & Baker's scheme, as tabulated in the common
    references)."""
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
    """Frames split over reads are reassembled; garbage between delimiters is counted, not
    fatal."""
    f1 = P.encode(P.CmdSet((1, 2, 3)), seq=1, host_time_us=0, key=KEY)
    f2 = P.encode(P.CmdClearFault(), seq=2, host_time_us=0, key=KEY)
    stream = b'\x00' + P.cobs_encode(f1) + b'\x00' + b'\x05\x01\x00' + P.cobs_encode(f2) + b'\x00'
    d = P.StreamDeframer()
    got = []
    for i in range(0, len(stream), 5):
        got.extend(d.feed(stream[i : i + 5]))
    assert got[0] == f1 and got[-1] == f2
    assert d.errors == 1  # the '05 01' block runs past its end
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
    assert P.i32_delta(-(2**31), 2**31 - 1) == 1
    assert P.i32_delta(2**31 - 1, -(2**31)) == -1
