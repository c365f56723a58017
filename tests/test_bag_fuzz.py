"""Bag fuzz test: seeded single-byte corruptions of a small bag written by our recorder's writer.

Every corruption must be **detected** or **harmless**; nothing may change silently.

* *Detected*: :func:`read_raw_bag` raises :class:`BagError` (one clear line), or returns with at
  least one line in ``RawBag.warnings`` (a CRC mismatch, a framing or index problem, a damaged
  chunk skipped with its messages counted, a footer or summary that does not check out).
* *Harmless*: no error and no warning, and the result is identical to the clean file's: the same
  topics with the same log times and payload bytes, the same topic types and the same metadata
  records. Only a byte that the reader provably never lets into its result may be harmless: a byte
  it does not read, or one read into a field it ignores. In a bag from our writer that set is
  empty: every byte of the file lies under a CRC (the data-section CRC from the first magic byte to
  the DataEnd record, the summary CRC over the summary and the footer's offsets, each chunk's CRC
  over its records; the CRC fields themselves and the framing around them are checked by comparing
  them), so the test expects every flip to be detected and fails on any that is not, naming its
  offset.

A flip XORs one byte at a seeded random offset with a seeded random non-zero value (1..255), so the
byte always changes. Writers that leave the CRCs at 0 (rosbags) cannot be protected this way; the
reader's structural checks still catch framing damage there, but not a changed float.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import analysis_bagfactory as fac
from micro_platform_control.bag.reader import read_raw_bag
from micro_platform_control.bag.writer import BagWriter
from micro_platform_control.errors import BagError

FLIPS = 1000


def _small_bag(path: Path, *, compression: str) -> Path:
    """Two topics, 120 samples each, 1 KiB chunks (about 25 chunks), one metadata record. Messages
    are serialised by rosbags, which zeroes the CDR padding (rclpy leaves whatever was in memory
    there, which would make the bag, and so the seeded flips, differ from run to run)."""
    with BagWriter(path, chunk_size=1024, compression=compression) as w:
        w.add_topic('/platform/pose', fac.POSE_T)
        w.add_topic('/platform/fine/voltage_cmd', fac.ARRAY_T)
        w.add_metadata('micro_platform_run', {'controller': 'hinf'})
        for i in range(120):
            pose = fac.pose_msg(i * 1_000_000, i * 1e-9, 0.0, 0.0)
            w.write(
                '/platform/pose',
                bytes(fac.TS.serialize_cdr(pose, fac.POSE_T)),
                log_time_ns=i * 1_000_000,
            )
            volts = fac.array_msg([5.0 + i * 1e-3, 5.0, 4.0])
            w.write(
                '/platform/fine/voltage_cmd',
                bytes(fac.TS.serialize_cdr(volts, fac.ARRAY_T)),
                log_time_ns=i * 1_000_000 + 1,
            )
    return next(path.glob('*.mcap'))


def _snapshot(path: Path) -> tuple[object, list[str]]:
    """Everything a caller can see of a read, and its warnings."""
    raw = read_raw_bag(path)
    topics = {
        name: (t.log_time_ns.tolist(), [t.payload(k) for k in range(t.count)])
        for name, t in raw.topics.items()
    }
    return (topics, dict(raw.channel_types), raw.metadata), raw.warnings


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_every_byte_flip_is_detected_or_harmless(tmp_path: Path, compression: str) -> None:
    """1000 seeded single-byte flips (module docstring): each is detected, or leaves the result
    identical."""
    mcap = _small_bag(tmp_path / 'bag', compression=compression)
    clean = mcap.read_bytes()
    reference, warnings = _snapshot(mcap)
    assert not warnings
    assert len(reference[0]['/platform/pose'][0]) == 120
    rng = np.random.default_rng(20261217 if compression == 'none' else 7)
    target = tmp_path / 'flipped.mcap'
    outcomes = {'error': 0, 'warning': 0, 'harmless': 0}
    silent: list[int] = []
    for offset, value in zip(rng.integers(0, len(clean), FLIPS), rng.integers(1, 256, FLIPS)):
        data = bytearray(clean)
        data[offset] ^= int(value)
        target.write_bytes(data)
        try:
            result, warnings = _snapshot(target)
        except BagError:
            outcomes['error'] += 1
            continue
        if warnings:
            outcomes['warning'] += 1
        elif result == reference:
            outcomes['harmless'] += 1
            silent.append(int(offset))
        else:
            pytest.fail(
                f'flip of byte {offset} (xor {value:#04x}) changed the result with no warning'
            )
    # every byte of our writer's bags is under a CRC, so nothing is "harmless" (module docstring)
    assert silent == [], f'flips at {silent} went unreported'
    assert outcomes['error'] + outcomes['warning'] == FLIPS


def test_damaged_chunk_is_skipped_and_its_messages_counted(tmp_path: Path) -> None:
    """A flip inside one chunk's records: that chunk alone is skipped, reported with the exact
    count lost (from its message index), and the other chunks' messages are all read."""
    from mcap.reader import make_reader

    mcap = _small_bag(tmp_path / 'bag', compression='none')
    data = bytearray(mcap.read_bytes())
    with mcap.open('rb') as f:
        summary = make_reader(f).get_summary()
    chunk = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[3]
    data[chunk.chunk_start_offset + chunk.chunk_length - 5] ^= (
        0x40  # a payload byte of its last message
    )
    damaged = tmp_path / 'damaged.mcap'
    damaged.write_bytes(data)
    whole = read_raw_bag(mcap)
    got = read_raw_bag(damaged)
    lost = sum(got.lost_messages.values())
    assert lost > 0
    assert got.message_count == whole.message_count - lost
    assert any('CRC mismatch' in w and f'{lost} message(s) lost' in w for w in got.warnings), (
        got.warnings
    )
    for topic, t in got.topics.items():
        assert set(t.log_time_ns.tolist()) <= set(whole.topics[topic].log_time_ns.tolist())
