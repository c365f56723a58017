"""Run the node graph on the hardware bridge + device emulator (UDP loopback) and record a bag.

``python -m micro_platform_hw.hw_run --controller hinf --out bags/hw_hinf`` starts, as separate processes:
``device_emulator`` (wall-clock plant at 1 kHz), ``hardware_bridge`` (autostart, UDP to the emulator),
kinematics, fine_controller and the recorder (all on the wall clock: no ``/clock``), waits until the loop
has pulled the platform from the safe park (0 V) to the nominal pose and holds it (|x|, |y| < ``settle_tol_m``
for ``settle_samples`` consecutive pose samples, bounded by ``--settle-timeout-s``), then starts the
experiment node (the paper's step schedule), waits for it to finish, and stops everything (the recorder
last). ``micro-platform analyze OUT`` then measures the steps exactly as for a simulator bag.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Mapping

from micro_platform_control.errors import InvalidInputError, MicroPlatformError
from micro_platform_hw.emulator_process import start_emulator

__all__ = ['hw_specs', 'run_hw_graph', 'main']


def hw_specs(*, address: str, controller: str, out: Path, experiment: str = 'steps', experiment_file: str = '',
             rate_hz: float = 1000.0, bridge_params: Mapping[str, Any] | None = None) -> list:
    """NodeSpecs of the hardware graph: bridge + the simulator graph's nodes without plant_simulator."""
    from micro_platform_sim.graph import NodeSpec, config_file, sim_graph

    bridge = NodeSpec('hardware_bridge', 'micro_platform_hw.hardware_bridge',
                      {'device_address': address, 'autostart': True, 'sample_rate_hz': float(rate_hz),
                       **dict(bridge_params or {})},
                      [config_file('micro_platform_hw', 'hardware_bridge.yaml')])
    rest = sim_graph(controller=controller, out=out, clock_mode='realtime', experiment=experiment,
                     experiment_file=experiment_file, rate_hz=rate_hz,
                     include=('kinematics', 'fine_controller', 'experiment', 'recorder'))
    return [bridge, *rest]


class _PoseWatch:
    """Launcher-side rclpy node: latest pose, bridge state."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped

        from micro_platform_control.nodes.conversions import CONTROL_QOS, DIAGNOSTICS_QOS

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('hw_run_watch', namespace='/platform', context=self.context)
        self.poses: list[tuple[float, float]] = []
        self.bridge_state = ''
        self.bridge_values: dict[str, str] = {}
        self.node.create_subscription(PoseStamped, 'pose', self._on_pose, CONTROL_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, DIAGNOSTICS_QOS)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_pose(self, msg) -> None:  # noqa: ANN001
        self.poses.append((msg.pose.position.x, msg.pose.position.y))
        del self.poses[:-2000]

    def _on_diag(self, msg) -> None:  # noqa: ANN001
        for st in msg.status:
            if st.name.endswith('/hardware_bridge'):
                self.bridge_values = {kv.key: kv.value for kv in st.values}
                self.bridge_state = self.bridge_values.get('state', '')

    def spin(self, timeout_s: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)

    def settled(self, tol_m: float, n: int) -> bool:
        tail = self.poses[-n:]
        return len(tail) == n and all(abs(x) < tol_m and abs(y) < tol_m for x, y in tail)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def run_hw_graph(*, controller: str, out: Path, experiment: str = 'steps', experiment_file: str = '',
                 rate_hz: float = 1000.0, emulator_args: tuple[str, ...] = (), settle_tol_m: float = 2e-8,
                 settle_samples: int = 200, settle_timeout_s: float = 30.0, timeout_s: float = 120.0,
                 bridge_params: Mapping[str, Any] | None = None, domain_id: int | None = None,
                 log=print) -> dict[str, Any]:  # noqa: ANN001
    """Run the hardware graph once (module docstring); returns emulator stats and the bridge's last diagnostics.

    Raises
    ------
    MicroPlatformError
        If a node dies, the loop does not settle, or the run does not finish in time.
    """
    from micro_platform_sim.graph import Graph, GraphError

    out = Path(out).resolve()
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InvalidInputError(f'--out {out} already exists and is not empty; choose a new directory')
    emu = start_emulator(*emulator_args, max_run_s=timeout_s + settle_timeout_s + 60)
    specs = hw_specs(address=emu.address, controller=controller, out=out, experiment=experiment,
                     experiment_file=experiment_file, rate_hz=rate_hz, bridge_params=bridge_params)
    first = [s for s in specs if s.name != 'experiment']
    exp = next(s for s in specs if s.name == 'experiment')
    graph = Graph(first, domain_id=domain_id, log_dir=out.parent / f'.{out.name}.logs')
    log(f'hw_run: {controller}, emulator at {emu.address}, ROS_DOMAIN_ID={graph.domain_id}, logs in {graph.log_dir}')
    watch = None
    result: dict[str, Any] = {}
    try:
        graph.start()
        watch = _PoseWatch(graph.domain_id)

        def check_alive() -> None:
            for name, rc in graph.poll().items():
                if rc is not None and not (name == 'experiment' and rc == 0):
                    raise GraphError(f'node {name} exited with code {rc}:\n{graph.log_text(name)[-1500:]}')

        deadline = time.monotonic() + settle_timeout_s
        while not (watch.bridge_state == 'RUNNING' and watch.settled(settle_tol_m, settle_samples)):
            check_alive()
            if time.monotonic() > deadline:
                raise GraphError(f'the loop did not settle at the nominal pose within {settle_timeout_s:g} s '
                                 f'(bridge {watch.bridge_state or "silent"}, last pose {watch.poses[-1:]}, '
                                 f'bridge output {watch.bridge_values.get("output_v")} V, '
                                 f'commands {watch.bridge_values.get("commands")})')
            watch.spin(0.01)
        log('hw_run: loop settled at the nominal pose; starting the experiment')
        graph.start_node(exp)
        deadline = time.monotonic() + timeout_s
        proc = graph.procs['experiment']
        while proc.poll() is None:
            check_alive()
            if time.monotonic() > deadline:
                raise GraphError(f'the experiment did not finish within {timeout_s:g} s')
            watch.spin(0.05)
        if proc.returncode != 0:
            raise GraphError(f'experiment exited with {proc.returncode}:\n{graph.log_text("experiment")[-1500:]}')
        end = time.monotonic() + 0.5                 # let the last samples reach the recorder
        while time.monotonic() < end:
            watch.spin(0.05)
        result['bridge'] = dict(watch.bridge_values)
        if watch.bridge_state != 'RUNNING':
            raise GraphError(f'the bridge left RUNNING during the run: {watch.bridge_values.get("fault_detail")}')
    finally:
        if watch is not None:
            watch.close()
        codes = graph.stop()
        result['exit_codes'] = codes
        result['emulator'] = emu.stop()
    bad = {n: c for n, c in result['exit_codes'].items() if c not in (0, None)}
    if bad:
        raise MicroPlatformError(f'nodes ended with {bad} (logs in {graph.log_dir})')
    return result


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    p = argparse.ArgumentParser(prog='python -m micro_platform_hw.hw_run', description=__doc__.split('\n\n')[0])
    p.add_argument('--controller', choices=('pid', 'h2', 'hinf'), default='hinf')
    p.add_argument('--experiment', default='steps')
    p.add_argument('--experiment-file', default='')
    p.add_argument('--out', type=Path, required=True)
    p.add_argument('--timeout-s', type=float, default=120.0)
    args = p.parse_args(argv)
    try:
        res = run_hw_graph(controller=args.controller, out=args.out, experiment=args.experiment,
                           experiment_file=args.experiment_file, timeout_s=args.timeout_s,
                           log=lambda m: print(m, file=sys.stderr))
    except MicroPlatformError as exc:
        print(f'hw_run: {exc}', file=sys.stderr)
        return 2
    b = res.get('bridge', {})
    print(f'hw_run: bag {args.out}; bridge cycles {b.get("cycles")}, rtt p50 {b.get("rtt_p50_s")} s, '
          f'p99 {b.get("rtt_p99_s")} s; emulator frames {res["emulator"].get("frames")}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
