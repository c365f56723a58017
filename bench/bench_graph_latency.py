"""Benchmark: the node graph's loop latency (real time, 1 kHz) and lockstep throughput, against
baselines.

Latency: the graph plant_simulator (realtime) -> kinematics -> fine_controller -> plant_simulator
at 1 kHz; the simulator times each sample from its ``scales`` publish to the arrival of the command
that answers it (steady clock, same process) and counts ``missed_answers`` (samples the plant
advanced before the previous sample's answer had arrived). Baseline, measured in the same run right
after: a bare rclpy relay chain with the same 3 hops, message types and QoS (source publishes
JointState at 1 kHz -> relay 1 republishes as PoseStamped -> relay 2 republishes as
Float64MultiArray -> source), no computation.

Throughput: the lockstep graph (five processes, recorder included) over a long step schedule, in
simulated seconds per wall second (wall time of the simulator's run, from "graph connected" to the
last sample), against the simulation core alone (``closed_loop.simulate``, same law, schedule and
plant) in the same run.

usage: .venv/bin/python bench/bench_graph_latency.py [--seconds 60] [--lockstep-seconds 5]
[--controller hinf]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for sub in (
    'micro_platform_control',
    'micro_platform_sim',
    'micro_platform_hw',
    'micro_platform_bringup',
):
    sys.path.insert(0, str(ROOT / 'src' / sub))
sys.path.insert(0, str(ROOT / 'tests'))
os.environ['PYTHONPATH'] = os.pathsep.join(
    [
        str(ROOT / 'src' / s)
        for s in (
            'micro_platform_control',
            'micro_platform_sim',
            'micro_platform_hw',
            'micro_platform_bringup',
        )
    ]
    + [os.environ.get('PYTHONPATH', '')]
)


# -- baseline relay chain (roles run as separate processes) ---------------------------------------
def _relay_role(role: str, seconds: float, out: str) -> None:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.clock import Clock, ClockType
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from micro_platform_control.nodes.conversions import CONTROL_QOS

    rclpy.init()
    node = rclpy.create_node(f'relay_{role}', namespace='/bench')
    if role == 'relay1':
        pub = node.create_publisher(PoseStamped, 'b', CONTROL_QOS)

        def on_a(msg: JointState) -> None:
            p = PoseStamped()
            p.header.stamp = msg.header.stamp
            p.pose.position.x, p.pose.position.y = msg.position[0], msg.position[1]
            pub.publish(p)

        node.create_subscription(JointState, 'a', on_a, CONTROL_QOS)
    elif role == 'relay2':
        pub = node.create_publisher(Float64MultiArray, 'c', CONTROL_QOS)

        def on_b(msg: PoseStamped) -> None:
            v = Float64MultiArray()
            stamp_ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            # latency at this publish (2 hops), like the controller's: sample stamp -> command
            # publish
            v.data = [
                msg.pose.position.x,
                float(stamp_ns),
                (node.get_clock().now().nanoseconds - stamp_ns) * 1e-9,
            ]
            pub.publish(v)

        node.create_subscription(PoseStamped, 'b', on_b, CONTROL_QOS)
    else:  # source: 1 kHz timer, measures the round trip of each sample by count
        pub = node.create_publisher(JointState, 'a', CONTROL_QOS)
        sent: list[float] = []
        lat_content: list[float] = []
        lat_publish: list[float] = []
        state = {'answers': 0, 'missed': 0, 'started': None}

        def on_c(msg: Float64MultiArray) -> None:
            state['answers'] += 1
            lat_content.append(
                (node.get_clock().now().nanoseconds - msg.data[1]) * 1e-9
            )  # arrival (3 hops)
            lat_publish.append(msg.data[2])

        def tick() -> None:
            if state['started'] is None:
                if pub.get_subscription_count() < 1 or node.count_publishers('c') < 1:
                    return
                state['started'] = time.monotonic()
            k = len(sent)
            if k >= 1 and state['answers'] == state.get('answers_at_tick', -1):
                state['missed'] += 1  # no new answer since the previous tick
            state['answers_at_tick'] = state['answers']
            m = JointState()
            m.header.stamp = node.get_clock().now().to_msg()
            m.name = ['scale_1', 'scale_2', 'scale_3']
            m.position = [0.0, 0.0, 0.0]
            sent.append(time.monotonic())
            pub.publish(m)

        node.create_subscription(Float64MultiArray, 'c', on_c, CONTROL_QOS)
        node.create_timer(1e-3, tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        while rclpy.ok() and (
            state['started'] is None or time.monotonic() - state['started'] < seconds
        ):
            rclpy.spin_once(node, timeout_sec=0.1)
        Path(out).write_text(
            json.dumps(
                {
                    'latency_arrival_s': lat_content,
                    'latency_publish_s': lat_publish,
                    'samples': len(sent),
                    'missed': state['missed'],
                }
            )
        )
        node.destroy_node()
        rclpy.try_shutdown()
        return
    try:
        rclpy.spin(node)
    except BaseException:  # noqa: BLE001 - SIGINT/SIGTERM end the relay
        pass
    finally:
        rclpy.try_shutdown()


def run_relay_baseline(seconds: float, domain: int) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    out = tempfile.mktemp(suffix='.json')
    relays = [
        subprocess.Popen(
            [sys.executable, __file__, '--role', r, '--seconds', str(seconds)], env=env
        )
        for r in ('relay1', 'relay2')
    ]
    try:
        subprocess.run(
            [
                sys.executable,
                __file__,
                '--role',
                'source',
                '--seconds',
                str(seconds),
                '--out',
                out,
            ],
            env=env,
            check=True,
            timeout=seconds + 120,
        )
    finally:
        for p in relays:
            p.terminate()
            p.wait(timeout=10)
    data = json.loads(Path(out).read_text())
    os.unlink(out)
    return data


# -- the graph ------------------------------------------------------------------------------------


def _status(box, node: str) -> dict:  # noqa: ANN001
    for m in reversed(box.messages):
        for st in m.status:
            if st.name == f'/platform/{node}':
                return {kv.key: kv.value for kv in st.values}
    return {}


def run_graph_latency(seconds: float, controller: str, domain: int) -> dict:
    """Controller statistics over two windows of seconds/2 each (its diagnostics period), simulator
    misses."""
    from diagnostic_msgs.msg import DiagnosticArray

    from graph_helpers import Probe, start_graph
    from micro_platform_control.nodes.conversions import DIAGNOSTICS_QOS
    from micro_platform_bringup.graph import sim_graph

    half = seconds / 2.0
    specs = sim_graph(
        controller=controller,
        clock_mode='realtime',
        include=('plant_simulator', 'kinematics', 'fine_controller'),
        extra_params={
            'plant_simulator': {'duration_s': 0.0},
            'fine_controller': {'diagnostics_period_s': half},
        },
    )
    windows = []
    with tempfile.TemporaryDirectory() as logs:
        graph = start_graph(specs, domain_id=domain, log_dir=Path(logs))
        try:
            with Probe(domain, name='bench_probe') as probe:
                box = probe.collect(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
                probe.wait_for(
                    lambda: (
                        int(_status(box, 'plant_simulator').get('commands_received', '0')) > 1000
                    ),
                    timeout_s=120.0,
                    what='the loop running',
                )
                probe.wait_for(
                    lambda: _status(box, 'fine_controller').get('latency_p50_s', 'nan') != 'nan',
                    timeout_s=half + 30,
                    what='a first controller window',
                )
                sim0 = _status(box, 'plant_simulator')
                for _ in range(2):
                    seen = len(box)
                    probe.wait_for(
                        lambda: any(
                            st.name == '/platform/fine_controller'
                            for m in box.messages[seen:]
                            for st in m.status
                        ),
                        timeout_s=half + 30,
                        what='the next controller window',
                    )
                    windows.append(_status(box, 'fine_controller'))
                sim1 = _status(box, 'plant_simulator')
        finally:
            graph.stop()
    return {
        'windows': [
            {
                k: float(w[k])
                for k in (
                    'latency_p50_s',
                    'latency_p99_s',
                    'latency_max_s',
                    'loop_period_p50_s',
                    'loop_period_p99_s',
                    'loop_period_max_s',
                )
            }
            for w in windows
        ],
        'samples': int(sim1['samples']) - int(sim0['samples']),
        'missed': int(sim1['missed_answers']) - int(sim0['missed_answers']),
        'late_ticks': int(sim1['missed_ticks']) - int(sim0['missed_ticks']),
    }


def run_lockstep_throughput(sim_seconds: float, controller: str, domain: int) -> dict:
    from rosbags.highlevel import AnyReader

    from graph_helpers import start_graph
    from micro_platform_control.control.closed_loop import simulate
    from micro_platform_control.control.laws import design_laws
    from micro_platform_control.control.runtime import RuntimeController
    from micro_platform_control.experiments import paper_steps
    from micro_platform_control.simulation import NonIdealities, PlantSimulator
    from micro_platform_bringup.graph import sim_graph

    hold = (sim_seconds - 0.01) / 3.0
    with tempfile.TemporaryDirectory() as tmp:
        sched_file = Path(tmp) / 'long.yaml'
        sched = paper_steps(hold_s=hold)
        rows = [{'t_s': c.t_s, 'pose': list(c.pose)} for c in sched.commands]
        import yaml

        sched_file.write_text(
            yaml.safe_dump({'name': 'long', 'duration_s': sched.duration_s, 'commands': rows})
        )
        specs = sim_graph(
            controller=controller, out=Path(tmp) / 'bag', experiment_file=str(sched_file)
        )
        graph = start_graph(specs, domain_id=domain, log_dir=Path(tmp) / 'logs')
        try:
            graph.wait_for_exit('plant_simulator', timeout_s=600.0)
        finally:
            graph.stop()
        with AnyReader([Path(tmp) / 'bag']) as reader:
            conn = [c for c in reader.connections if c.topic == '/diagnostics']
            status = {}
            for c, _, raw in reader.messages(conn):
                for st in reader.deserialize(raw, c.msgtype).status:
                    if st.name == '/platform/plant_simulator':
                        status = {kv.key: kv.value for kv in st.values}
    wall = float(status['wall_run_s'])
    dt = 1e-3
    ctl = RuntimeController(design_laws(loop_rate_hz=1000.0), active=controller)
    plant = PlantSimulator(dt_s=dt, nonideal=NonIdealities(saturate=True))
    t0 = time.perf_counter()
    simulate(sched, controller=ctl, simulator=plant, dt_s=dt)
    core = time.perf_counter() - t0
    return {
        'sim_s': sched.duration_s,
        'graph_wall_s': wall,
        'core_wall_s': core,
        'graph_rate': sched.duration_s / wall,
        'core_rate': sched.duration_s / core,
        'timeouts': int(status['command_timeouts']),
    }


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        '--seconds', type=float, default=60.0, help='latency measurement window (s)'
    )
    parser.add_argument(
        '--lockstep-seconds', type=float, default=5.0, help='simulated seconds of the lockstep run'
    )
    parser.add_argument('--controller', default='hinf')
    parser.add_argument('--role', default='', help=argparse.SUPPRESS)
    parser.add_argument('--out', default='', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role:
        _relay_role(args.role, args.seconds, args.out)
        return 0
    from graph_helpers import test_domain_id

    domain, lock = test_domain_id(range(150, 170))
    print(f'load average before: {os.getloadavg()}, cpus: {os.cpu_count()}')
    try:
        g = run_graph_latency(args.seconds, args.controller, domain)
        b = run_relay_baseline(args.seconds, domain)
        pub = np.asarray(b['latency_publish_s'][1000:])  # the first second is discovery
        arr = np.asarray(b['latency_arrival_s'][1000:])
        ms = 1e3
        print(
            f'loop latency, realtime 1 kHz, {args.seconds:g} s, controller {args.controller} '
            f'(sample publish -> command publish, 2 hops + computation):'
        )
        for i, w in enumerate(g['windows']):
            print(
                f'  graph window {i + 1}: p50 {w["latency_p50_s"] * ms:.3f} ms  '
                f'p99 {w["latency_p99_s"] * ms:.3f} ms  '
                f'max {w["latency_max_s"] * ms:.3f} ms; pose period p50 '
                f'{w["loop_period_p50_s"] * ms:.3f} '
                f'p99 {w["loop_period_p99_s"] * ms:.3f} max {w["loop_period_max_s"] * ms:.3f} ms'
            )
        print(
            f'  graph missed samples (no new command at the next tick): {g["missed"]} of '
            f'{g["samples"]} '
            f'({100 * g["missed"] / max(g["samples"], 1):.2f} %), late simulator ticks '
            f'{g["late_ticks"]}'
        )
        print(
            f'  relay: p50 {np.percentile(pub, 50) * ms:.3f} ms  p99 '
            f'{np.percentile(pub, 99) * ms:.3f} ms  '
            f'max {pub.max() * ms:.3f} ms; at arrival (3 hops) p50 '
            f'{np.percentile(arr, 50) * ms:.3f} '
            f'p99 {np.percentile(arr, 99) * ms:.3f} max {arr.max() * ms:.3f} ms'
        )
        share = 100 * b['missed'] / max(b['samples'], 1)
        print(f'  relay missed samples: {b["missed"]} of {b["samples"]} ({share:.2f} %)')
        w = g['windows'][-1]
        print(
            '  ratio graph/relay (window 2): p50 '
            f'{w["latency_p50_s"] / np.percentile(pub, 50):.2f}  '
            f'p99 {w["latency_p99_s"] / np.percentile(pub, 99):.2f}'
        )
        t = run_lockstep_throughput(args.lockstep_seconds, args.controller, domain)
        print(
            f'lockstep throughput ({t["sim_s"]:g} simulated s, 5 processes, recorder on): '
            f'graph {t["graph_rate"]:.3f} sim s / wall s ({t["graph_wall_s"]:.2f} s wall, '
            f'{t["timeouts"]} timeouts); '
            f'core alone {t["core_rate"]:.1f} sim s / wall s; core / graph = '
            f'{t["core_rate"] / t["graph_rate"]:.0f}x'
        )
    finally:
        lock.close()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
