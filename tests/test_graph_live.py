"""The running node graph: contract, hand-sent steps, law switch, bad input, faults.

One graph (plant_simulator, kinematics, fine_controller at 1 kHz) is shared by the tests of this
module, which run in file order; the last but one kills the controller. The simulator runs free in
lockstep (it owns /clock and waits for each command), so the loop's behaviour does not depend on
how busy this shared machine is; the realtime mode is exercised in test_graph_realtime.py and
measured in bench/. Everything goes through real processes and real messages; the test talks to the
graph with its own rclpy node (graph_helpers.Probe), including parameter changes through the
controller's real ``set_parameters`` service.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from micro_platform_interfaces.msg import VoltageCommand

from graph_helpers import Probe, start_graph, test_domain_id
from micro_platform_control.nodes.conversions import CONTROL_QOS, DIAGNOSTICS_QOS, pose_stamped
from micro_platform_bringup.graph import sim_graph

pytestmark = pytest.mark.graph

CONTRACT = {  # SPEC section 3: topic -> (type, publishing node)
    '/platform/scales': ('sensor_msgs/msg/JointState', 'plant_simulator'),
    '/platform/pose': ('geometry_msgs/msg/PoseStamped', 'kinematics'),
    '/platform/fine/voltage_cmd': (
        'micro_platform_interfaces/msg/VoltageCommand',
        'fine_controller',
    ),
    '/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray', None),
}


@pytest.fixture(scope='module')
def live(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """The realtime graph and a probe node collecting its topics."""
    domain, lock = test_domain_id()
    specs = sim_graph(
        controller='hinf',
        clock_mode='lockstep',
        include=('plant_simulator', 'kinematics', 'fine_controller'),
        extra_params={
            'plant_simulator': {'command_timeout_s': 0.02, 'duration_s': 0.0},
            'fine_controller': {'stale_timeout_s': 0.5, 'diagnostics_period_s': 0.2},
        },
    )
    graph = start_graph(specs, domain_id=domain, log_dir=tmp_path_factory.mktemp('live_logs'))
    probe = Probe(domain)
    box = {
        'pose': probe.collect(PoseStamped, 'pose', CONTROL_QOS),
        'volts': probe.collect(VoltageCommand, 'fine/voltage_cmd', CONTROL_QOS),
        'scales': probe.collect(JointState, 'scales', CONTROL_QOS),
        'diag': probe.collect(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS),
    }
    cmd_pub = probe.node.create_publisher(PoseStamped, 'pose_cmd', 10)
    try:
        try:
            probe.wait_for(
                lambda: len(box['volts']) > 50,
                timeout_s=60.0,
                what='the loop to run (voltage commands)',
            )
        except AssertionError as exc:
            logs = '\n'.join(f'--- {n}:\n{graph.log_text(n)[-800:]}' for n in graph.procs)
            raise AssertionError(f'{exc}\n{logs}') from None
        probe.wait_for(
            lambda: cmd_pub.get_subscription_count() >= 1,
            timeout_s=20.0,
            what='the controller matched to the probe pose_cmd publisher',
        )
        yield graph, probe, box, cmd_pub
    finally:
        probe.close()
        graph.stop()
        lock.close()


def _status(box: dict, node: str) -> dict[str, str]:
    for msg in reversed(box['diag'].messages):
        for st in msg.status:
            if st.name == f'/platform/{node}':
                return {kv.key: kv.value for kv in st.values} | {
                    '_level': st.level,
                    '_message': st.message,
                }
    return {}


def _x(msg: PoseStamped) -> float:
    return msg.pose.position.x


def test_topic_names_and_types_on_the_live_graph(live) -> None:  # noqa: ANN001
    """Names, types and publishers as SPEC section 3 says, read from the live graph (not the
    code)."""
    _, probe, _, _ = live
    probe.wait_for(
        lambda: all(t in probe.topic_types() for t in CONTRACT),
        timeout_s=20.0,
        what='contract topics',
    )

    types = probe.topic_types()
    for topic, (type_name, publisher) in CONTRACT.items():
        assert types[topic] == [type_name], topic
        if publisher is not None:
            assert probe.endpoint_nodes(topic) == [('/platform', publisher)], topic
    subs = {name for _, name in probe.endpoint_nodes('/platform/pose_cmd', kind='subscriptions')}
    assert 'fine_controller' in subs
    assert probe.endpoint_nodes('/clock') == [('/platform', 'plant_simulator')]
    assert types['/clock'] == ['rosgraph_msgs/msg/Clock']
    scales = live[2]['scales'].messages[-1]
    assert list(scales.name) == ['scale_1', 'scale_2', 'scale_3']


def test_hand_sent_step_moves_the_simulated_stage(live) -> None:  # noqa: ANN001
    """A PoseStamped sent by hand (stamp 0: applies at the next sample) drives x to the target."""
    _, probe, box, cmd_pub = live
    target = 1e-6
    start = len(box['pose'])
    cmd_pub.publish(pose_stamped((target, 0.0, 0.0), 0))

    def settled() -> bool:  # the last 100 samples inside the 2 % band (SPEC settling band)
        xs = [_x(m) for m in box['pose'].messages[start:]]
        return len(xs) > 100 and all(abs(x - target) < 0.02 * target for x in xs[-100:])

    probe.wait_for(settled, timeout_s=20.0, what='x settled within 2 % of the 1 um target')
    xs = np.array([_x(m) for m in box['pose'].messages[start:]])
    assert xs.max() > 0.98 * target  # it moved (from 0)


def test_law_switch_mid_run_is_bumpless(live) -> None:  # noqa: ANN001
    """Switch hinf -> h2 through the parameter service: the output does not jump.

    Bound: at rest on a 1 um target every command is within 5 mV of the previous one (the held
    voltages differ from the bias by ~40 mV for 1 um); a non-bumpless switch to a law started from
    zero state would jump by that ~40 mV or more. The bound 5 mV is 8x below it.
    """
    _, probe, box, _ = live
    before = len(box['volts'])
    results = probe.set_parameters('/platform/fine_controller', {'controller': 'h2'})
    assert results[0].successful, results[0].reason
    probe.wait_for(
        lambda: _status(box, 'fine_controller').get('active_law') == 'h2',
        timeout_s=10.0,
        what='diagnostics reporting the h2 law',
    )
    start = len(box['volts'])
    probe.wait_for(
        lambda: len(box['volts']) > start + 300,
        timeout_s=20.0,
        what='300 commands after the switch',
    )
    v = np.array(
        [m.volts for m in box['volts'].messages[max(0, before - 50) :]]
    )  # at rest before the switch
    steps = np.max(np.abs(np.diff(v, axis=0)), axis=1)
    worst = int(np.argmax(steps))
    assert steps.max() < 5e-3, (
        f'largest command step around the switch: {steps.max():.4g} V at sample '
        f'{worst - 50} after the switch request'
    )


def test_rejected_parameters_leave_the_loop_running(live) -> None:  # noqa: ANN001
    """Unknown law, out-of-range and read-only values are rejected with a reason; the loop keeps
    running."""
    _, probe, box, _ = live
    law = _status(box, 'fine_controller').get('active_law')
    bad = probe.set_parameters('/platform/fine_controller', {'controller': 'lqr'})
    assert (
        not bad[0].successful
        and 'controller must be one of' in bad[0].reason
        and 'lqr' in bad[0].reason
    )
    bad = probe.set_parameters('/platform/fine_controller', {'stale_timeout_s': 100.0})
    assert not bad[0].successful and 'stale_timeout_s' in bad[0].reason
    bad = probe.set_parameters('/platform/fine_controller', {'stale_timeout_s': math.nan})
    assert not bad[0].successful
    bad = probe.set_parameters('/platform/fine_controller', {'voltage_max': 8.0})
    assert not bad[0].successful and 'read-only' in bad[0].reason
    start = len(box['volts'])
    probe.wait_for(
        lambda: len(box['volts']) > start + 100,
        timeout_s=10.0,
        what='commands after the rejections',
    )
    assert _status(box, 'fine_controller').get('active_law') == law


def test_bad_pose_commands_are_rejected_and_change_nothing(live) -> None:  # noqa: ANN001
    """Non-finite fields and targets outside the fine stroke are rejected (counted); the stage
    stays put."""
    _, probe, box, cmd_pub = live
    rejected0 = int(_status(box, 'fine_controller').get('pose_cmd_rejected', '0'))
    x_now = _x(box['pose'].messages[-1])
    cmd_pub.publish(pose_stamped((math.nan, 0.0, 0.0), 0))
    cmd_pub.publish(pose_stamped((1e-3, 0.0, 0.0), 0))  # 1 mm: far outside the ~125 um fine stroke
    probe.wait_for(
        lambda: (
            int(_status(box, 'fine_controller').get('pose_cmd_rejected', '0')) >= rejected0 + 2
        ),
        timeout_s=10.0,
        what='two rejected pose commands in diagnostics',
    )
    graph = live[0]
    probe.wait_for(
        lambda: 'outside the fine stroke' in graph.log_text('fine_controller'),
        timeout_s=5.0,
        what='the stroke warning in the controller log',
    )
    assert 'pose_cmd.pose.position field x is not finite' in graph.log_text('fine_controller')
    start = len(box['pose'])
    probe.wait_for(lambda: len(box['pose']) > start + 100, timeout_s=20.0, what='100 more samples')
    xs = np.array([_x(m) for m in box['pose'].messages[start:]])
    assert np.all(np.abs(xs - x_now) < 0.05e-6)


def test_killed_controller_makes_the_lockstep_simulator_wait_and_report(live) -> None:  # noqa: ANN001
    """Kill -9 the controller: the lockstep simulator reports what it waits for, keeps the last
    command, and does not advance (a sample never advances without its answer; it would exit after
    lockstep_abort_s, 30 s, which tests/test_graph_lockstep_pause.py covers).
    """
    graph, probe, box, _ = live
    graph.procs['fine_controller'].kill()
    graph.procs['fine_controller'].wait(timeout=10)
    probe.wait_for(
        lambda: _status(box, 'plant_simulator').get('waiting_for') == 'fine/voltage_cmd',
        timeout_s=10.0,
        what='the simulator reporting that it waits for fine/voltage_cmd',
    )
    st = _status(box, 'plant_simulator')
    assert st['_level'] == b'\x01'  # WARN
    waiting_ns = int(st['samples']) * 1_000_000  # the sample that waits (1 kHz)

    def stamps(topic: str) -> list[int]:
        return [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in box[topic].messages]

    # the probe's copies may lag the graph: await the waiting sample and the last answer
    probe.wait_for(
        lambda: waiting_ns in stamps('scales') and waiting_ns - 1_000_000 in stamps('volts'),
        timeout_s=10.0,
        what='the waiting sample and the last answer at the probe',
    )
    last_cmd = box['volts'].messages[stamps('volts').index(waiting_ns - 1_000_000)].volts
    held = [float(v) for v in st['command_v'].strip('[]').split(',')]
    assert np.allclose(held, list(last_cmd), atol=1e-6)
    probe.spin(0.5)  # a window (25 x the 20 ms command_timeout_s) in which no sample may come
    assert max(stamps('scales')) == waiting_ns, 'the simulator advanced without an answer'


def test_kinematics_services_answer_like_the_core(live) -> None:  # noqa: ANN001
    """forward/inverse kinematics and the Jacobian through the node's services equal the core
    functions; an unreachable pose answers success=false with the reason."""
    srv = pytest.importorskip(
        'micro_platform_interfaces.srv', reason='interfaces not built (scripts/setup.sh)'
    )
    from micro_platform_control import kinematics as kin
    from micro_platform_control.nodes.conversions import pose_from_msg, pose_to_msg

    _, probe, _, _ = live
    geo = kin.Geometry()
    coarse = geo.nominal_coarse()
    pose = np.array([2e-6, -1e-6, 1e-4])
    req = srv.InverseKinematics.Request(pose=pose_to_msg(pose), use_nominal_coarse=True)
    res = probe.call(srv.InverseKinematics, '/platform/inverse_kinematics', req)
    assert res.success, res.message
    np.testing.assert_allclose(res.fine, kin.inverse_fine(pose, coarse, geo), rtol=0, atol=1e-15)
    fwd = probe.call(
        srv.ForwardKinematics,
        '/platform/forward_kinematics',
        srv.ForwardKinematics.Request(fine=list(res.fine), coarse=list(coarse)),
    )
    assert fwd.success and fwd.pose.header.frame_id == 'platform_base'
    np.testing.assert_allclose(
        pose_from_msg(fwd.pose.pose), pose, rtol=0, atol=1e-12
    )  # Newton tol 1e-13 m
    jac = probe.call(
        srv.Jacobian,
        '/platform/jacobian',
        srv.Jacobian.Request(pose=pose_to_msg(pose), fine=list(res.fine), use_nominal_coarse=True),
    )
    assert jac.success
    np.testing.assert_allclose(
        np.reshape(jac.fine_jacobian, (3, 3)),
        kin.fine_jacobian(pose, res.fine, coarse, geo),
        rtol=1e-12,
    )
    far = probe.call(
        srv.InverseKinematics,
        '/platform/inverse_kinematics',
        srv.InverseKinematics.Request(pose=pose_to_msg((0.0, 0.05, 0.0)), use_nominal_coarse=True),
    )
    assert not far.success and 'unreachable' in far.message
