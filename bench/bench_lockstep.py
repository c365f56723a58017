"""Benchmark: lockstep throughput of the node graph (recorder on) against a bare relay ring, in one
run.

Graph: what ``micro-platform run`` starts in lockstep (plant_simulator -> scales -> kinematics ->
pose -> fine_controller -> fine/voltage_cmd -> plant_simulator, ``/clock`` from the simulator,
experiment, recorder on its topics), separate processes, over a step schedule of ``--seconds``
simulated seconds at 1 kHz. Figure: simulated seconds per wall second, wall time of the simulator's
run from "graph connected" to the last sample (its ``wall_run_s`` diagnostic, read from the bag).

Baseline, same run: a bare relay ring of three processes with the same hops, message types and QoS
and no computation: the source publishes sample k (JointState, stamp k dt) on ``a``, relay 1
republishes it as PoseStamped on ``b``, relay 2 as VoltageCommand on ``c``, and the source
publishes sample k + 1 when the answer stamped k arrives. Run once with rclpy's
SingleThreadedExecutor (``rclpy.spin``) and once with the executor the graph's nodes use
(:func:`micro_platform_control.nodes.executor.make_executor`).

Also printed: the load average, and the CPU time of all child processes of each part
(``RUSAGE_CHILDREN``), beside wall time: the machine may be shared.

usage: .venv/bin/python bench/bench_lockstep.py [--seconds 5] [--controller hinf] [--repeat 1]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_SRC = [
    str(ROOT / 'src' / s)
    for s in (
        'micro_platform_control',
        'micro_platform_sim',
        'micro_platform_hw',
        'micro_platform_bringup',
    )
]
sys.path[:0] = _SRC + [str(ROOT / 'tests')]
os.environ['PYTHONPATH'] = os.pathsep.join(_SRC + [os.environ.get('PYTHONPATH', '')])

DT_NS = 1_000_000


# -- the relay ring (each role is a process) ------------------------------------------------------
def _ring_role(role: str, samples: int, executor_kind: str, out: str) -> None:
    import rclpy
    import rclpy.executors
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState

    from micro_platform_control.nodes.conversions import CONTROL_PUB_QOS, CONTROL_QOS
    from micro_platform_control.nodes.executor import make_executor
    from micro_platform_interfaces.msg import VoltageCommand

    rclpy.init()
    node = rclpy.create_node(f'ring_{role}', namespace='/bench')
    done = {'end': None}
    if role == 'relay1':
        pub = node.create_publisher(PoseStamped, 'b', CONTROL_PUB_QOS)

        def on_a(msg: JointState) -> None:
            p = PoseStamped()
            p.header.stamp = msg.header.stamp
            pub.publish(p)

        node.create_subscription(JointState, 'a', on_a, CONTROL_QOS)
    elif role == 'relay2':
        pub = node.create_publisher(VoltageCommand, 'c', CONTROL_PUB_QOS)

        def on_b(msg: PoseStamped) -> None:
            v = VoltageCommand()
            v.header.stamp = msg.header.stamp
            pub.publish(v)

        node.create_subscription(PoseStamped, 'b', on_b, CONTROL_QOS)
    else:
        pub = node.create_publisher(JointState, 'a', CONTROL_PUB_QOS)
        state = {'k': 0, 'start': None}

        def send(k: int) -> None:
            m = JointState()
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * DT_NS, 10**9)
            m.name = ['scale_1', 'scale_2', 'scale_3']
            m.position = [0.0, 0.0, 0.0]
            pub.publish(m)

        def on_c(msg: VoltageCommand) -> None:
            if msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec != state['k'] * DT_NS:
                return
            state['k'] += 1
            if state['k'] >= samples:
                done['end'] = time.monotonic()
                return
            send(state['k'])

        def start() -> None:
            if (
                state['start'] is None
                and pub.get_subscription_count() >= 1
                and node.count_publishers('c') >= 1
            ):
                state['start'] = time.monotonic()
                send(0)

        node.create_subscription(VoltageCommand, 'c', on_c, CONTROL_QOS)
        node.create_timer(0.05, start)
    executor = (
        make_executor() if executor_kind == 'graph' else rclpy.executors.SingleThreadedExecutor()
    )
    executor.add_node(node)
    try:
        while rclpy.ok() and done['end'] is None:
            executor.spin_once(timeout_sec=0.1)
            if (
                role == 'source'
                and state['start'] is not None
                and time.monotonic() - state['start'] > 600
            ):
                break
    except BaseException:  # noqa: BLE001 - SIGINT/SIGTERM end a relay
        pass
    if role == 'source':
        Path(out).write_text(
            json.dumps({'samples': state['k'], 'wall_s': done['end'] - state['start']})
        )
    rclpy.try_shutdown()


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_ring(samples: int, domain: int, executor_kind: str) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    out = tempfile.mktemp(suffix='.json')
    cpu0 = _children_cpu_s()
    role = [
        sys.executable,
        __file__,
        '--samples',
        str(samples),
        '--executor',
        executor_kind,
        '--role',
    ]
    relays = [subprocess.Popen(role + [r], env=env) for r in ('relay1', 'relay2')]
    try:
        subprocess.run(role + ['source', '--out', out], env=env, check=True, timeout=900)
    finally:
        for p in relays:
            p.terminate()
            p.wait(timeout=10)
    data = json.loads(Path(out).read_text())
    os.unlink(out)
    data['cpu_s'] = _children_cpu_s() - cpu0
    return data


# -- the graph ------------------------------------------------------------------------------------
def run_graph(sim_seconds: float, controller: str, domain: int, log_dir: str = '') -> dict:
    import yaml
    from rosbags.highlevel import AnyReader

    from graph_helpers import start_graph
    from micro_platform_control.experiments import paper_steps
    from micro_platform_bringup.graph import sim_graph

    hold = (sim_seconds - 0.01) / 3.0
    with tempfile.TemporaryDirectory() as tmp:
        sched = paper_steps(hold_s=hold)
        sched_file = Path(tmp) / 'long.yaml'
        rows = [{'t_s': c.t_s, 'pose': list(c.pose)} for c in sched.commands]
        sched_file.write_text(
            yaml.safe_dump({'name': 'long', 'duration_s': sched.duration_s, 'commands': rows})
        )
        specs = sim_graph(
            controller=controller, out=Path(tmp) / 'bag', experiment_file=str(sched_file)
        )
        cpu0 = _children_cpu_s()
        graph = start_graph(specs, domain_id=domain, log_dir=Path(log_dir or Path(tmp) / 'logs'))
        try:
            graph.wait_for_exit('plant_simulator', timeout_s=900.0)
        finally:
            graph.stop()
        cpu = _children_cpu_s() - cpu0
        status: dict[str, str] = {}
        with AnyReader([Path(tmp) / 'bag']) as reader:
            conn = [c for c in reader.connections if c.topic == '/diagnostics']
            for c, _, raw in reader.messages(conn):
                for st in reader.deserialize(raw, c.msgtype).status:
                    if st.name == '/platform/plant_simulator':
                        status = {kv.key: kv.value for kv in st.values}
            counts = {c.topic: c.msgcount for c in reader.connections}
    return {
        'sim_s': sched.duration_s,
        'wall_s': float(status['wall_run_s']),
        'samples': int(status['samples']),
        'timeouts': int(status['command_timeouts']),
        'cpu_s': cpu,
        'recorded': counts,
    }


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        '--seconds', type=float, default=5.0, help='simulated seconds at 1 kHz (default 5)'
    )
    parser.add_argument(
        '--controller', default='hinf', help='control law of the graph (default hinf)'
    )
    parser.add_argument(
        '--repeat', type=int, default=1, help='repetitions of each part (best is kept)'
    )
    parser.add_argument('--log-dir', default='', help="keep the graph's node logs here")
    parser.add_argument('--skip-ring', action='store_true', help='measure the graph only')
    parser.add_argument('--skip-graph', action='store_true', help='measure the relay rings only')
    parser.add_argument('--role', default='', help=argparse.SUPPRESS)
    parser.add_argument('--samples', type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument('--executor', default='graph', help=argparse.SUPPRESS)
    parser.add_argument('--out', default='', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role:
        _ring_role(args.role, args.samples, args.executor, args.out)
        return 0
    from graph_helpers import test_domain_id

    domain, lock = test_domain_id(range(150, 170))
    samples = int(round(args.seconds * 1e9 / DT_NS))
    print(f'load average before: {os.getloadavg()}, cpus: {os.cpu_count()}')
    try:
        results = {}
        parts = (
            []
            if args.skip_graph
            else [
                ('graph', lambda: run_graph(args.seconds, args.controller, domain, args.log_dir))
            ]
        )
        if not args.skip_ring:
            parts += [
                ('ring, SingleThreadedExecutor', lambda: run_ring(samples, domain, 'single')),
                ('ring, graph executor', lambda: run_ring(samples, domain, 'graph')),
            ]
        for name, fn in parts:
            best = None
            for _ in range(args.repeat):
                r = fn()
                if best is None or r['wall_s'] < best['wall_s']:
                    best = r
            results[name] = best
            rate = samples * DT_NS * 1e-9 / best['wall_s']
            extra = f', {best["timeouts"]} timeouts' if 'timeouts' in best else ''
            print(
                f'{name:32s} {rate:6.3f} sim s / wall s  ({best["wall_s"]:.2f} s wall for '
                f'{samples} samples, '
                f'{best["wall_s"] / samples * 1e6:.0f} us per sample; children CPU '
                f'{best["cpu_s"]:.2f} s '
                f'incl. start-up{extra})  load {os.getloadavg()[0]:.2f}'
            )
        if 'graph' in results and len(results) > 1:
            g = results['graph']['wall_s']
            for name, r in results.items():
                if name != 'graph':
                    print(f'graph / {name}: {g / r["wall_s"]:.2f}x the wall time per sample')
        if 'graph' in results:
            print('recorded:', results['graph']['recorded'])
    finally:
        lock.close()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
