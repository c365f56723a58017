"""Bag writer and recorder node: rosbag2 MCAP checked by two independent readers (rosbags and
mcap).

Messages are serialized with rclpy (Fast CDR) and read back with rosbags' own CDR decoder and with
mcap-ros2-support's decoder, so writer and readers share no code. The kill tests cut a writer (and
the recorder node) with SIGKILL and check that everything flushed before the cut is read.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from micro_platform_interfaces.msg import VoltageCommand

from micro_platform_control.bag.reader import read_raw_bag
from micro_platform_control.bag.writer import BagWriter, qos_profile_dict
from micro_platform_control.errors import BagError

POSE_T = 'geometry_msgs/msg/PoseStamped'
VOLT_T = 'micro_platform_interfaces/msg/VoltageCommand'


def _pose(i: int) -> PoseStamped:
    m = PoseStamped()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(i * 1_000_000, 1_000_000_000)
    m.header.frame_id = 'platform_base'
    m.pose.position.x = i * 1e-9
    m.pose.orientation.w = 1.0
    return m


def _write_bag(path: Path, n: int = 500) -> None:
    with BagWriter(path, chunk_size=4096) as w:
        w.add_topic('/platform/pose', POSE_T, offered_qos_profiles=[qos_profile_dict(depth=10)])
        w.add_topic(
            '/platform/fine/voltage_cmd', VOLT_T, offered_qos_profiles=[qos_profile_dict(depth=10)]
        )
        w.add_metadata(
            'micro_platform_run',
            {
                'controller': 'hinf',
                'loop_rate_hz': 1000.0,
                'params': {'a': 1},
                'software_version': '0.1.0',
            },
        )
        for i in range(n):
            w.write('/platform/pose', serialize_message(_pose(i)), log_time_ns=i * 1_000_000)
            v = VoltageCommand()
            v.header.stamp = _pose(i).header.stamp
            v.volts = [5.0 + i * 1e-3, 5.0, 4.0]
            w.write(
                '/platform/fine/voltage_cmd', serialize_message(v), log_time_ns=i * 1_000_000 + 1
            )


def test_rosbags_reads_what_the_writer_wrote(tmp_path: Path) -> None:
    """rosbags opens the directory (metadata.yaml) and decodes every message with its own CDR
    code."""
    bag = tmp_path / 'b'
    _write_bag(bag)
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {'/platform/pose': 500, '/platform/fine/voltage_cmd': 500}
        pose_conn = next(c for c in reader.connections if c.topic == '/platform/pose')
        xs = [
            reader.deserialize(raw, c.msgtype).pose.position.x
            for c, _, raw in reader.messages([pose_conn])
        ]
        times = [t for _, t, _ in reader.messages([pose_conn])]
    assert xs == [i * 1e-9 for i in range(500)]
    assert times == [i * 1_000_000 for i in range(500)]
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert (
        meta['version'] == 9
        and meta['storage_identifier'] == 'mcap'
        and meta['message_count'] == 1000
    )
    assert meta['relative_file_paths'] == ['b_0.mcap']
    hashes = {
        t['topic_metadata']['name']: t['topic_metadata']['type_description_hash']
        for t in meta['topics_with_message_count']
    }
    store = get_typestore(Stores.ROS2_JAZZY)
    assert hashes['/platform/pose'] == store.hash_rihs01(POSE_T)


def test_mcap_reader_validates_crcs_and_the_ros2_profile(tmp_path: Path) -> None:
    """The mcap reader (CRCs on) sees profile ros2, ros2msg schemas with dependencies, cdr channels
    with QoS."""
    bag = tmp_path / 'b'
    _write_bag(bag)
    with open(bag / 'b_0.mcap', 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == 1000
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas[POSE_T].encoding == 'ros2msg'
        text = schemas[POSE_T].data.decode()
        assert '=' * 80 in text and 'MSG: std_msgs/Header' in text.replace(
            '/msg/', '/'
        )  # dependencies included
        for ch in summary.channels.values():
            assert ch.message_encoding == 'cdr'
            qos = yaml.safe_load(ch.metadata['offered_qos_profiles'])
            assert qos[0]['reliability'] == 'reliable' and qos[0]['depth'] == 10
            assert ch.metadata['topic_type_hash'].startswith('RIHS01_')
        records = {m.name: m.metadata for m in reader.iter_metadata()}
        assert set(records) == {'micro_platform_run', 'rosbag2'}
        run = records['micro_platform_run']
        assert (
            run['controller'] == 'hinf'
            and run['loop_rate_hz'] == '1000.0'
            and run['params'] == '{"a": 1}'
        )
        info = yaml.safe_load(records['rosbag2']['serialized_metadata'])
        assert info['message_count'] == 1000
        assert (
            'MSG: std_msgs/Header' in schemas[VOLT_T].data.decode()
        )  # our type, with its dependencies
        decoded = reader.iter_decoded_messages(topics=['/platform/fine/voltage_cmd'])
        volts = [list(msg.volts) for _, _, _, msg in decoded]
    assert volts[10] == [5.0 + 10 * 1e-3, 5.0, 4.0] and len(volts) == 500


def test_writer_refuses_bad_use(tmp_path: Path) -> None:
    """Existing non-empty directory, unknown type, unregistered topic, relative name: BagError with
    a reason."""
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    with pytest.raises(BagError, match='already exists'):
        BagWriter(tmp_path / 'full')
    w = BagWriter(tmp_path / 'ok')
    with pytest.raises(BagError, match='unknown message type'):
        w.add_topic('/a', 'nope_msgs/msg/Nothing')
    with pytest.raises(BagError, match='not registered'):
        w.write('/b', b'\x00', log_time_ns=0)
    with pytest.raises(BagError, match='fully qualified'):
        w.add_topic('pose', POSE_T)
    w.close()
    with pytest.raises(BagError, match='closed'):
        w.write('/b', b'', log_time_ns=0)


def _stream_records(path: Path) -> list:
    """Every record mcap's stream reader decodes (CRCs checked) up to the end or a cut."""
    out = []
    with open(path, 'rb') as f:
        try:
            for record in StreamReader(
                f, skip_magic=False, emit_chunks=False, validate_crcs=True
            ).records:
                out.append(record)
        except Exception as exc:  # noqa: BLE001 - only the cut at the end may fail
            if type(exc).__name__ not in (
                'EndOfFile',
                'RecordLengthLimitExceeded',
                'InvalidMagic',
            ):
                raise
    return out


_KILLED_WRITER = textwrap.dedent('''
    import sys, time
    from rclpy.serialization import serialize_message
    from geometry_msgs.msg import PoseStamped
    from micro_platform_control.bag.writer import BagWriter
    w = BagWriter(sys.argv[1], chunk_size=2048)
    w.add_topic('/platform/pose', 'geometry_msgs/msg/PoseStamped')
    for i in range(int(sys.argv[2])):
        m = PoseStamped(); m.pose.position.x = float(i)
        w.write('/platform/pose', serialize_message(m), log_time_ns=i)
    w.flush()
    print('flushed', flush=True)
    for i in range(int(sys.argv[2]), 10**9):   # keeps writing (an open chunk) until killed
        m = PoseStamped(); m.pose.position.x = float(i)
        w.write('/platform/pose', serialize_message(m), log_time_ns=i)
''')


def test_killed_writer_leaves_a_readable_bag(tmp_path: Path) -> None:
    """SIGKILL mid-write: mcap's stream reader and the project's bag reader read everything
    flushed, in order.

    (rosbags refuses an MCAP without its footer, "File end magic is invalid", so it is not used
    here.)
    """
    bag = tmp_path / 'cut'
    proc = subprocess.Popen(
        [sys.executable, '-c', _KILLED_WRITER, str(bag), '300'],
        stdout=subprocess.PIPE,
        text=True,
        env=os.environ,
    )
    assert proc.stdout.readline().strip() == 'flushed'
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    raw = read_raw_bag(bag)
    assert raw.truncated
    topic = raw.topics['/platform/pose']
    store = get_typestore(Stores.ROS2_JAZZY)
    xs = [
        store.deserialize_cdr(topic.payload(i), POSE_T).pose.position.x for i in range(topic.count)
    ]
    assert len(xs) >= 300 and xs == [float(i) for i in range(len(xs))]
    decoded = [
        r.log_time for r in _stream_records(bag / 'cut_0.mcap') if type(r).__name__ == 'Message'
    ]
    assert decoded[:300] == list(range(300)) and len(decoded) >= 300


@pytest.mark.graph
def test_recorder_node_records_with_its_clock_and_survives_a_kill(tmp_path: Path) -> None:
    """A real recorder process records a probe's messages; after SIGINT the bag is complete
    (rosbags), after SIGKILL it still opens (the project's reader; rosbags refuses files without a
    footer) with everything up to the last flush."""
    from graph_helpers import Probe, test_domain_id
    from rclpy.duration import Duration

    from micro_platform_control.nodes.conversions import CONTROL_PUB_QOS
    from micro_platform_bringup.graph import Graph, NodeSpec

    domain, lock = test_domain_id()
    try:
        for how in ('sigint', 'sigkill'):
            out = tmp_path / f'rec_{how}'
            spec = NodeSpec(
                'recorder',
                'micro_platform_control.nodes.recorder',
                {
                    'out': str(out),
                    'topics': ['pose', 'fine/voltage_cmd'],
                    'flush_period_s': 0.05,
                    'run.controller': 'pid',
                    'run.loop_rate_hz': 1000.0,
                },
            )
            graph = Graph([spec], domain_id=domain, log_dir=tmp_path / f'logs_{how}')
            graph.start()
            with Probe(domain) as probe:
                pub = probe.node.create_publisher(
                    PoseStamped, 'pose', CONTROL_PUB_QOS
                )  # as kinematics does
                probe.wait_for(
                    lambda: pub.get_subscription_count() >= 1,
                    timeout_s=30.0,
                    what='recorder matched',
                )
                for i in range(200):
                    pub.publish(_pose(i))
                assert pub.wait_for_all_acked(Duration(seconds=10.0)), (
                    'recorder did not acknowledge'
                )
                probe.spin(
                    0.3
                )  # > 4 flush periods of the recorder, so everything is on disk before a kill
            if how == 'sigint':
                assert graph.stop_node('recorder') == 0
            else:
                graph.procs['recorder'].kill()
                graph.procs['recorder'].wait(timeout=10)
                graph.stop()
            if how == 'sigint':
                with AnyReader([out]) as reader:
                    msgs = [
                        (t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()
                    ]
            else:
                raw = read_raw_bag(out)
                topic = raw.topics['/platform/pose']
                store = get_typestore(Stores.ROS2_JAZZY)
                msgs = [
                    (int(topic.log_time_ns[i]), store.deserialize_cdr(topic.payload(i), POSE_T))
                    for i in range(topic.count)
                ]
            assert [m.pose.position.x for _, m in msgs] == [i * 1e-9 for i in range(200)], how
            log_times = [t for t, _ in msgs]
            assert (
                log_times == sorted(log_times) and log_times[0] > 1_600_000_000 * 10**9
            )  # wall clock here
            names = [
                (r.name, r.metadata.get('controller'))
                for r in _stream_records(out / f'{out.name}_0.mcap')
                if type(r).__name__ == 'Metadata'
            ]
            assert ('micro_platform_run', 'pid') in names
    finally:
        lock.close()


@pytest.mark.graph
def test_recorder_node_splits_by_size(tmp_path: Path) -> None:
    """The recorder process with max_bag_size_bytes: several complete files, all listed in
    metadata.yaml in order, and every message read back in order by our reader and by rosbags."""
    from graph_helpers import Probe, test_domain_id
    from rclpy.duration import Duration

    from micro_platform_control.nodes.conversions import CONTROL_PUB_QOS
    from micro_platform_bringup.graph import Graph, NodeSpec

    domain, lock = test_domain_id()
    try:
        out = tmp_path / 'split'
        spec = NodeSpec(
            'recorder',
            'micro_platform_control.nodes.recorder',
            {
                'out': str(out),
                'topics': ['pose'],
                'flush_period_s': 0.05,
                'max_bag_size_bytes': 40000,
            },
        )
        graph = Graph([spec], domain_id=domain, log_dir=tmp_path / 'logs')
        graph.start()
        with Probe(domain) as probe:
            pub = probe.node.create_publisher(PoseStamped, 'pose', CONTROL_PUB_QOS)
            probe.wait_for(
                lambda: pub.get_subscription_count() >= 1, timeout_s=30.0, what='recorder matched'
            )
            for i in range(2000):
                pub.publish(_pose(i))
                if i % 500 == 499:
                    assert pub.wait_for_all_acked(Duration(seconds=10.0)), (
                        'recorder did not acknowledge'
                    )
        assert graph.stop_node('recorder') == 0
        info = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        files = info['relative_file_paths']
        assert len(files) >= 3 and files == [f'split_{k}.mcap' for k in range(len(files))]
        assert info['message_count'] == 2000 == sum(f['message_count'] for f in info['files'])
        raw = read_raw_bag(out)
        assert not raw.warnings
        store = get_typestore(Stores.ROS2_JAZZY)
        topic = raw.topics['/platform/pose']
        xs = [
            store.deserialize_cdr(topic.payload(i), POSE_T).pose.position.x
            for i in range(topic.count)
        ]
        assert xs == [i * 1e-9 for i in range(2000)]
        with AnyReader([out]) as reader:
            assert sum(1 for _ in reader.messages()) == 2000
    finally:
        lock.close()


def test_recorder_records_what_is_still_queued_when_it_is_stopped(tmp_path: Path) -> None:
    """Acknowledged is not yet recorded: 600 messages sit in the recorder's reader cache (its
    executor never ran), the context is shut down as rclpy's SIGINT handler does, and closing the
    recorder still writes all 600, in order (without the drain the bag would hold none)."""
    import rclpy
    from graph_helpers import Probe, test_domain_id
    from rclpy.duration import Duration
    from rclpy.parameter import Parameter

    from micro_platform_control.nodes.conversions import CONTROL_PUB_QOS
    from micro_platform_control.nodes.recorder import Recorder

    domain, lock = test_domain_id()
    try:
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain)
        out = tmp_path / 'queued'
        recorder = Recorder(
            context=context,
            parameter_overrides=[
                Parameter('out', value=str(out)),
                Parameter('topics', value=['pose']),
            ],
        )
        try:
            with Probe(domain) as probe:
                pub = probe.node.create_publisher(PoseStamped, 'pose', CONTROL_PUB_QOS)
                probe.wait_for(
                    lambda: pub.get_subscription_count() >= 1,
                    timeout_s=30.0,
                    what='recorder matched',
                )
                for i in range(600):
                    pub.publish(_pose(i))
                assert pub.wait_for_all_acked(Duration(seconds=30.0)), (
                    'recorder did not acknowledge'
                )
            assert recorder.received == 0  # nothing was taken before the stop
            rclpy.try_shutdown(
                context=context
            )  # what the SIGINT handler does before the node is closed
            recorder.close()
            recorder.close()  # idempotent
        finally:
            recorder.destroy_node()
            rclpy.try_shutdown(context=context)
        raw = read_raw_bag(out)
        assert not raw.warnings
        topic = raw.topics.get('/platform/pose')
        assert (topic.count if topic else 0) == 600, 'messages queued at the stop were lost'
        store = get_typestore(Stores.ROS2_JAZZY)
        xs = [
            store.deserialize_cdr(topic.payload(i), POSE_T).pose.position.x
            for i in range(topic.count)
        ]
        assert xs == [i * 1e-9 for i in range(600)]
        assert recorder.received == recorder.drained == 600
    finally:
        lock.close()
