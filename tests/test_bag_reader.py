"""Bag reader and vectorised CDR decoders, checked against rosbags' deserialiser and mcap's own
reader."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

import analysis_bagfactory as fac
from micro_platform_control.bag.decode import decode_float64_multiarray, decode_pose_stamped
from micro_platform_control.bag.reader import read_raw_bag
from micro_platform_control.errors import BagError


def _random_pose_series(n: int, seed: int = 1) -> list[tuple[int, object]]:
    """Poses with random values and frame_id lengths 0..12 (so the float block moves)."""
    rng = np.random.default_rng(seed)
    msgs = []
    for k in range(n):
        name = 'f' * int(rng.integers(0, 13))
        q = rng.normal(size=4)
        stamp = int(rng.integers(0, 2**31 - 1)) * 10**9 + int(rng.integers(0, 10**9))
        msgs.append(
            (10**9 + k * 1000, fac.pose_msg(stamp, *rng.normal(size=3), quat=q, frame_id=name))
        )
    return msgs


def test_pose_decoder_matches_rosbags_deserialiser(tmp_path: Path) -> None:
    """Every field of every PoseStamped equals rosbags' per-message deserialisation, bit for
    bit."""
    msgs = _random_pose_series(300)
    fac.write_rosbags(tmp_path / 'b', {'/p': (fac.POSE_T, msgs)})
    raw = read_raw_bag(tmp_path / 'b')
    dec = decode_pose_stamped(raw.topics['/p'])
    for k in range(raw.topics['/p'].count):
        ref = fac.TS.deserialize_cdr(raw.topics['/p'].payload(k), fac.POSE_T)
        assert dec.stamp_ns[k] == ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec
        p, o = ref.pose.position, ref.pose.orientation
        assert dec.position[k].tolist() == [p.x, p.y, p.z]
        assert dec.orientation[k].tolist() == [o.x, o.y, o.z, o.w]
    assert dec.log_time_ns.tolist() == [t for t, _ in msgs]


def test_voltage_command_decoder_matches_rosbags_deserialiser(tmp_path: Path) -> None:
    """Stamp and volts of every VoltageCommand (any frame_id length, so every float alignment)
    equal rosbags' per-message deserialisation, bit for bit."""
    from micro_platform_control.bag.decode import decode_voltage_command

    rng = np.random.default_rng(5)
    msgs = []
    for k in range(40):
        stamp_ns = int(rng.integers(0, 2**31 - 1)) * 10**9 + int(rng.integers(0, 10**9))
        m = fac.volts_msg(stamp_ns, rng.normal(5.0, 2.0, 3))
        m.header.frame_id = 'f' * (k % 9)
        msgs.append((10**9 + k, m))
    fac.write_rosbags(tmp_path / 'b', {'/v': (fac.VOLTS_T, msgs)})
    raw = read_raw_bag(tmp_path / 'b').topics['/v']
    dec = decode_voltage_command(raw)
    for k in range(raw.count):
        ref = fac.TS.deserialize_cdr(raw.payload(k), fac.VOLTS_T)
        assert dec.stamp_ns[k] == ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec
        assert dec.volts[k].tolist() == ref.volts.tolist()
    assert dec.log_time_ns.tolist() == [t for t, _ in msgs]


def test_multiarray_decoder_matches_rosbags_with_and_without_layout(tmp_path: Path) -> None:
    """Plain arrays (bulk path) and arrays with layout dimensions (per-message path) both decode;
    wrong widths drop."""
    msgs = [(k, fac.array_msg([k + 0.5, -k, 1e-3 * k])) for k in range(50)]
    msgs += [
        (100 + k, fac.array_msg([1.0, 2.0, 3.0 + k], dims=[('volts' * (k % 3), 3, 3)]))
        for k in range(5)
    ]
    msgs += [(200, fac.array_msg([1.0, 2.0]))]
    fac.write_rosbags(tmp_path / 'b', {'/v': (fac.ARRAY_T, msgs)})
    raw = read_raw_bag(tmp_path / 'b').topics['/v']
    dec = decode_float64_multiarray(raw, width=3)
    expected = [
        fac.TS.deserialize_cdr(raw.payload(k), fac.ARRAY_T).data.tolist() for k in range(raw.count)
    ]
    expected = [e for e in expected if len(e) == 3]
    assert dec.values.tolist() == expected
    assert dec.values.shape == (55, 3)


def test_raw_payloads_equal_mcap_make_reader(tmp_path: Path) -> None:
    """Our chunk walk yields exactly the messages (topic, log time, bytes) of mcap's make_reader,
    zstd chunks."""
    from mcap.reader import make_reader

    series = fac.step_run_series(duration_s=0.2)
    path = fac.write_mcap_ros2(tmp_path / 'r.mcap', series, chunk_size=4096)
    raw = read_raw_bag(path)
    with path.open('rb') as f:
        ref: dict[str, list[tuple[int, bytes]]] = {}
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            ref.setdefault(channel.topic, []).append((message.log_time, message.data))
    assert sorted(raw.topics) == sorted(ref)
    for topic, items in ref.items():
        got = raw.topics[topic]
        assert got.log_time_ns.tolist() == [t for t, _ in items]
        assert [got.payload(k) for k in range(got.count)] == [d for _, d in items]
    assert not raw.truncated


def _messages_in_complete_chunks(path: Path, cut: int) -> int:
    """Independent count (mcap's records): messages in chunks that end before byte ``cut``."""
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.data_stream import ReadDataStream
    from mcap.stream_reader import breakup_chunk

    with path.open('rb') as f:
        summary = make_reader(f).get_summary()
        total = 0
        for ci in summary.chunk_indexes:
            if ci.chunk_start_offset + ci.chunk_length <= cut:
                f.seek(ci.chunk_start_offset + 9)
                chunk = Chunk.read(ReadDataStream(f))
                total += sum(isinstance(r, Message) for r in breakup_chunk(chunk))
    return total


@pytest.mark.parametrize('fraction', [0.35, 0.7, 0.97])
def test_truncated_file_reads_everything_before_the_cut(tmp_path: Path, fraction: float) -> None:
    """A file cut by a killed writer: no exception, flagged, every message of every complete chunk
    is read, and the messages read are the file's first ones (a prefix per topic)."""
    series = fac.step_run_series(duration_s=0.3)
    full = fac.write_mcap_ros2(tmp_path / 'full.mcap', series, chunk_size=2048)
    data = full.read_bytes()
    cut = int(len(data) * fraction)
    cut_path = tmp_path / 'cut.mcap'
    cut_path.write_bytes(data[:cut])
    got = read_raw_bag(cut_path)
    whole = read_raw_bag(full)
    assert got.truncated and got.warnings
    assert got.message_count == _messages_in_complete_chunks(full, cut)
    for topic, t in got.topics.items():
        assert t.log_time_ns.tolist() == whole.topics[topic].log_time_ns[: t.count].tolist()


def test_truncated_uncompressed_chunk_keeps_its_complete_messages(tmp_path: Path) -> None:
    """An uncompressed chunk cut in the middle still yields the complete message records before the
    cut."""
    from mcap.writer import CompressionType

    series = fac.step_run_series(duration_s=0.3)
    full = fac.write_mcap_ros2(
        tmp_path / 'full.mcap', series, chunk_size=10**8, compression=CompressionType.NONE
    )
    data = full.read_bytes()
    whole = read_raw_bag(full)
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[: len(data) // 2])
    got = read_raw_bag(cut)
    assert got.truncated
    assert 0 < got.message_count < whole.message_count
    pose = got.topics['/platform/pose']
    assert (
        pose.log_time_ns.tolist()
        == whole.topics['/platform/pose'].log_time_ns[: pose.count].tolist()
    )


@pytest.mark.parametrize(
    'content, match',
    [
        (b'', 'empty'),
        (b'hello, this is not a bag at all\n', 'not an MCAP file'),
        (b'\x89MCAP0\r\n', 'no complete record'),
    ],
)
def test_bad_files_give_one_clear_error(tmp_path: Path, content: bytes, match: str) -> None:
    """Empty, foreign and header-only files raise BagError with a message saying what is wrong."""
    p = tmp_path / 'bad.mcap'
    p.write_bytes(content)
    with pytest.raises(BagError, match=match):
        read_raw_bag(p)


def test_directory_without_mcap_and_missing_path(tmp_path: Path) -> None:
    """A directory with no .mcap and a path that does not exist are BagErrors naming the path."""
    (tmp_path / 'd').mkdir()
    with pytest.raises(BagError, match='no .mcap'):
        read_raw_bag(tmp_path / 'd')
    with pytest.raises(BagError, match='no such file'):
        read_raw_bag(tmp_path / 'nope')


def test_wrong_type_on_pose_topic_is_named(tmp_path: Path) -> None:
    """A std_msgs/String on a PoseStamped topic name: the decoder names topic, found and expected
    type."""
    fac.write_rosbags(
        tmp_path / 'b', {'/platform/pose': ('std_msgs/msg/String', [(1, fac.string_msg('x'))])}
    )
    raw = read_raw_bag(tmp_path / 'b')
    with pytest.raises(
        BagError, match='/platform/pose has type std_msgs/msg/String, expected geometry_msgs'
    ):
        decode_pose_stamped(raw.topics['/platform/pose'])


def test_unchunked_file_is_read(tmp_path: Path) -> None:
    """Top-level (unchunked) Message records, as `--storage-preset-profile fastwrite` writes
    them."""
    from mcap.writer import Writer

    payload = fac.TS.serialize_cdr(fac.pose_msg(5, 1.0, 2.0, 0.1), fac.POSE_T)
    buf = io.BytesIO()
    w = Writer(buf, use_chunking=False)
    w.start(profile='ros2')
    sid = w.register_schema(
        'geometry_msgs/msg/PoseStamped',
        'ros2msg',
        fac.TS.generate_msgdef(fac.POSE_T, ros_version=2)[0].encode(),
    )
    cid = w.register_channel('/platform/pose', 'cdr', sid)
    for k in range(3):
        w.add_message(cid, log_time=k, data=bytes(payload), publish_time=k)
    w.finish()
    p = tmp_path / 'u.mcap'
    p.write_bytes(buf.getvalue())
    dec = decode_pose_stamped(read_raw_bag(p).topics['/platform/pose'])
    assert dec.position[:, :2].tolist() == [[1.0, 2.0]] * 3
    assert dec.log_time_ns.tolist() == [0, 1, 2]


def _voltage_command_store() -> object:
    """rosbags' Jazzy store plus micro_platform_interfaces/msg/VoltageCommand from its .msg
    file."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    text = (
        Path(__file__).resolve().parents[1]
        / 'src'
        / 'micro_platform_interfaces'
        / 'msg'
        / 'VoltageCommand.msg'
    ).read_text()
    store.register(get_types_from_msg(text, 'micro_platform_interfaces/msg/VoltageCommand'))
    return store


def test_voltage_command_decoder_matches_rosbags(tmp_path: Path) -> None:
    """VoltageCommand (header + float64[3]) decoded in bulk equals rosbags' deserialiser, with
    varying frame_ids."""
    from micro_platform_control.bag.decode import decode_voltage_command
    from micro_platform_control.bag.reader import RawTopic

    store = _voltage_command_store()
    t = store.types
    rng = np.random.default_rng(3)
    payloads = []
    for k in range(200):
        msg = t['micro_platform_interfaces/msg/VoltageCommand'](
            header=t['std_msgs/msg/Header'](
                stamp=t['builtin_interfaces/msg/Time'](sec=k, nanosec=k * 7),
                frame_id='f' * int(rng.integers(0, 11)),
            ),
            volts=rng.uniform(0, 10, 3),
        )
        payloads.append(
            bytes(store.serialize_cdr(msg, 'micro_platform_interfaces/msg/VoltageCommand'))
        )
    lengths = np.array([len(p) for p in payloads])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    raw = RawTopic(
        '/v',
        'micro_platform_interfaces/msg/VoltageCommand',
        'cdr',
        np.arange(200, dtype=np.int64),
        np.frombuffer(b''.join(payloads), np.uint8),
        starts,
        lengths,
    )
    dec = decode_voltage_command(raw)
    for k, p in enumerate(payloads):
        ref = store.deserialize_cdr(p, 'micro_platform_interfaces/msg/VoltageCommand')
        assert dec.stamp_ns[k] == ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec
        assert dec.volts[k].tolist() == ref.volts.tolist()
    assert dec.skipped == 0


def test_joint_state_decoder_matches_rosbags(tmp_path: Path) -> None:
    """JointState with 3 names/positions (and 3 or no velocities) equals rosbags; other widths are
    dropped."""
    from micro_platform_control.bag.decode import decode_joint_state

    js, hdr = fac._T['sensor_msgs/msg/JointState'], fac._T['std_msgs/msg/Header']
    tm = fac._T['builtin_interfaces/msg/Time']
    rng = np.random.default_rng(5)
    msgs = []
    for k in range(120):
        vel = rng.normal(size=3) if k % 2 else np.zeros(0)
        names = ['scale_1', 'scale_2', 'scale_3'] if k % 3 else ['coarse_a', 'b', 'coarse_ccc']
        msgs.append(
            (
                k,
                js(
                    header=hdr(stamp=tm(sec=k, nanosec=3 * k), frame_id='x' * (k % 5)),
                    name=names,
                    position=rng.normal(size=3),
                    velocity=vel,
                    effort=np.zeros(0),
                ),
            )
        )
    msgs.append(
        (
            500,
            js(
                header=hdr(stamp=tm(sec=1, nanosec=0), frame_id=''),
                name=['a', 'b'],
                position=np.zeros(2),
                velocity=np.zeros(0),
                effort=np.zeros(0),
            ),
        )
    )
    fac.write_rosbags(tmp_path / 'b', {'/s': ('sensor_msgs/msg/JointState', msgs)})
    raw = read_raw_bag(tmp_path / 'b').topics['/s']
    dec = decode_joint_state(raw, width=3)
    assert dec.dropped == 1 and dec.skipped == 0
    for k in range(120):
        ref = fac.TS.deserialize_cdr(raw.payload(k), 'sensor_msgs/msg/JointState')
        assert dec.stamp_ns[k] == ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec
        assert dec.position[k].tolist() == ref.position.tolist()
        if ref.velocity.size:
            assert dec.velocity[k].tolist() == ref.velocity.tolist()
        else:
            assert np.isnan(dec.velocity[k]).all()


def test_malformed_message_is_skipped_not_fatal(tmp_path: Path) -> None:
    """A PoseStamped payload that is too short or not CDR is skipped and counted; the others
    decode."""
    from micro_platform_control.bag.decode import decode_pose_stamped
    from micro_platform_control.bag.reader import RawTopic

    good = bytes(fac.TS.serialize_cdr(fac.pose_msg(5, 1.0, 2.0, 0.1), fac.POSE_T))
    payloads = [good, good[:30], b'\x07\x07' + good[2:], good, good[:3]]
    lengths = np.array([len(p) for p in payloads])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    raw = RawTopic(
        '/p',
        fac.POSE_T,
        'cdr',
        np.arange(5, dtype=np.int64),
        np.frombuffer(b''.join(payloads), np.uint8),
        starts,
        lengths,
    )
    dec = decode_pose_stamped(raw)
    assert dec.skipped == 3
    assert dec.log_time_ns.tolist() == [0, 3]
    assert dec.position[:, :2].tolist() == [[1.0, 2.0], [1.0, 2.0]]


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_compressed_chunks_read_like_mcap(tmp_path: Path, compression: str) -> None:
    """Our writer's zstd, lz4 and uncompressed bags read back exactly as mcap's own reader sees
    them."""
    from mcap.reader import make_reader

    from micro_platform_control.bag.writer import BagWriter

    series = fac.step_run_series(duration_s=0.2)
    with BagWriter(tmp_path / 'b', chunk_size=2048, compression=compression) as w:
        for topic, (msgtype, _) in series.items():
            w.add_topic(topic, msgtype)
        allmsgs = sorted(
            ((t, topic, m) for topic, (_, ms) in series.items() for t, m in ms), key=lambda x: x[0]
        )
        for t, topic, m in allmsgs:
            w.write(topic, bytes(fac.TS.serialize_cdr(m, series[topic][0])), log_time_ns=t)
    raw = read_raw_bag(tmp_path / 'b')
    assert not raw.warnings
    with next((tmp_path / 'b').glob('*.mcap')).open('rb') as f:
        ref: dict[str, list[tuple[int, bytes]]] = {}
        for _, channel, message in make_reader(f, validate_crcs=True).iter_messages(
            log_time_order=False
        ):
            ref.setdefault(channel.topic, []).append((message.log_time, message.data))
    for topic, items in ref.items():
        got = raw.topics[topic]
        assert got.log_time_ns.tolist() == [t for t, _ in items]
        assert [got.payload(k) for k in range(got.count)] == [d for _, d in items]


def test_split_bag_is_written_listed_and_read_whole(tmp_path: Path) -> None:
    """Split by duration and by size: several complete files, metadata.yaml lists them in order,
    rosbags reads the same messages as our reader, and our reader reads every message of every file
    in order."""
    import yaml
    from rosbags.highlevel import AnyReader

    from micro_platform_control.bag.writer import BagWriter

    payload = bytes(fac.TS.serialize_cdr(fac.pose_msg(5, 1.0, 2.0, 0.1), fac.POSE_T))
    for name, kwargs in (
        ('by_duration', {'max_bag_duration_s': 0.1}),
        ('by_size', {'max_bag_size_bytes': 20000}),
    ):
        bag = tmp_path / name
        with BagWriter(bag, chunk_size=2048, **kwargs) as w:
            w.add_topic('/platform/pose', fac.POSE_T)
            w.add_metadata('micro_platform_run', {'controller': 'pid'})
            for k in range(1000):
                w.write('/platform/pose', payload, log_time_ns=k * 1_000_000)
        files = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        listed = files['relative_file_paths']
        assert len(listed) > 2 and listed == [f'{name}_{i}.mcap' for i in range(len(listed))]
        assert sum(f['message_count'] for f in files['files']) == 1000 == files['message_count']
        if name == 'by_duration':
            assert len(listed) == 10
        raw = read_raw_bag(bag)
        assert not raw.warnings and len(raw.paths) == len(listed)
        assert raw.topics['/platform/pose'].log_time_ns.tolist() == [
            k * 1_000_000 for k in range(1000)
        ]
        assert raw.metadata['micro_platform_run']['controller'] == 'pid'
        with AnyReader([bag]) as reader:
            assert [t for _, t, _ in reader.messages()] == [k * 1_000_000 for k in range(1000)]
