"""Run the node graph on the hardware bridge + device emulator (UDP loopback) and record a bag.

``python -m micro_platform_bringup.hw_run --mode hil --controller hinf --out bags/hw_hinf`` starts,
as separate processes, ``device_emulator``, ``hardware_bridge`` (autostart, UDP 127.0.0.1 to the
emulator), kinematics, fine_controller, experiment and the recorder. ``micro-platform analyze OUT``
then measures the steps exactly as for a simulator bag. Two modes:

- ``hil`` (hardware in the loop, deterministic): the emulator steps its plant once per set-point
  (``--stepping lockstep``); the bridge runs one exchange per voltage command (``trigger:
  command``) and publishes the device's sample time on ``/clock`` (``clock_source: device``), the
  other nodes run with ``use_sim_time``. Every sample takes the real path (UDP frames, CRC, DAC
  codes, encoder counts, ROS topics), but host scheduling cannot change the plant's timing, so the
  run is comparable sample by sample with the lockstep simulator. The outputs park at the bias
  (``safe_voltage`` 5 V) so that both runs start from the same state; the schedule is the paper's,
  shifted by ``--shift-s`` (default 1 s of plant time) so that every node is up before the first
  step. The same shifted schedule file is written next to the bag.
- ``realtime``: the emulator's plant runs on the wall clock at 1 kHz, the bridge samples on its 1
  kHz timer and stamps with the host clock, everything on the wall clock; the run starts the
  experiment once the loop has pulled the platform from the safe park (0 V) to the nominal pose
  (|x|, |y| < ``settle_tol_m`` for ``settle_samples`` pose samples). This is what a lab run looks
  like; on a loaded 2-core VM the multi-process Python loop at 1 kHz does not keep up (see
  docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Mapping

from micro_platform_control.errors import InvalidInputError, MicroPlatformError
from micro_platform_hw.emulator_process import start_emulator

__all__ = [
    'hw_specs',
    'run_hw_graph',
    'run_and_report',
    'shifted_schedule_file',
    'HIL_BRIDGE_PARAMS',
    'main',
]


#: Bridge parameters of the HIL mode (the rest from config/hardware_bridge.yaml). Thresholds are
#: wall time and allow for a loaded shared VM (several Python processes at up to 1 kHz on 2 cores).
HIL_BRIDGE_PARAMS: dict[str, Any] = {
    'trigger': 'command',
    'clock_source': 'device',
    'safe_voltage': [5.0, 5.0, 5.0],
    'watchdog_s': 0.5,
    'reply_timeout_s': 0.5,
    'stale_s': 0.5,
    'device_watchdog_ms': 1000,
    'keepalive_period_s': 0.2,
    'reply_wait_s': 0.1,
    # kinematics + recorder on scales; fine_controller + recorder + this
    # launcher's watch node on pose; the controller and kinematics publishing
    'start_wait_subscribers': 'scales:2,pose:3',
    'start_wait_publishers': 'fine/voltage_cmd:1,pose:1',
}
#: HIL with the dual stage (``--experiment moves``): the bridge carries the coarse axes too; the
#: first sample waits for coarse/state's readers (coordinator, fine_controller, recorder), pose's
#: (+ the coordinator) and the coordinator's coarse/position_cmd writer. In lockstep a late answer
#: pauses the loop (plant included), so the wall-time limits only have to catch a process that is
#: gone; with two more processes in the loop than the step HIL (coordinator, coarse frames), pauses
#: of 0.5 .. 0.6 s were seen on the loaded 2-core VM, and in a 50-move run at a load average of
#: about 27 one of 2.08 s (the fine controller without a pose for 2 s) tripped the 2 s watchdog,
#: hence 5 s (the coarse answer's limit; the device watchdog twice that).
HIL_MOVES_BRIDGE_PARAMS: dict[str, Any] = {
    'coarse_axes': True,
    'coarse_stale_s': 5.0,
    'watchdog_s': 5.0,
    'reply_timeout_s': 5.0,
    'stale_s': 5.0,
    'device_watchdog_ms': 10000,
    'start_wait_subscribers': 'scales:2,pose:4,coarse/state:3',
    'start_wait_publishers': 'fine/voltage_cmd:1,pose:1,coarse/position_cmd:1',
}
#: Emulator options of the HIL moves run: coarse drives with the non-idealities the simulator's
#: moves run uses, and the fine plant at rest at the bias (5 V) where the simulator starts (from
#: the power-up 0 V the law would saturate its first samples pulling the platform back, which the
#: simulator run does not have).
HIL_MOVES_EMULATOR_ARGS: tuple[str, ...] = ('--coarse', '--coarse-nonideal', '--settle-volts', '5')
REALTIME_BRIDGE_PARAMS: dict[str, Any] = {
    'watchdog_s': 0.25,
    'reply_timeout_s': 0.25,
    'stale_s': 0.25,
    'device_watchdog_ms': 250,
}


def shifted_schedule_file(
    path: Path, *, experiment: str = 'steps', experiment_file: str = '', shift_s: float = 1.0
) -> Path:
    """Write the schedule with every command ``shift_s`` later (format of
    experiment.load_schedule)."""
    import yaml

    from micro_platform_control.experiments import schedule_for

    sch = schedule_for(experiment, experiment_file)
    doc = {
        'name': f'{sch.name}+{shift_s:g}s',
        'duration_s': float(sch.duration_s + shift_s),
        'initial_pose': [float(v) for v in sch.initial_pose],
        'commands': [
            {'t_s': float(c.t_s + shift_s), 'pose': [float(v) for v in c.pose]}
            for c in sch.commands
        ],
    }
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding='utf-8')
    return path


def hw_specs(
    *,
    address: str,
    controller: str,
    out: Path,
    mode: str = 'hil',
    experiment: str = 'steps',
    experiment_file: str = '',
    rate_hz: float = 1000.0,
    bridge_params: Mapping[str, Any] | None = None,
    moves: int | None = None,
    seed: int = 0,
    design: Mapping[str, Any] | None = None,
) -> list:
    """NodeSpecs of the hardware graph: bridge + the simulator graph's nodes without
    plant_simulator.

    ``moves`` (experiment moves): number of scheduled moves of the coordinator (default: the
    graph's 10; 0: none, goals from ``move_to`` clients only); ``seed`` draws the move schedule;
    ``design``: the laws' design options (:func:`~micro_platform_bringup.graph.design_for_clock`).
    """
    from micro_platform_bringup.graph import NodeSpec, config_file, sim_graph

    base = HIL_BRIDGE_PARAMS if mode == 'hil' else REALTIME_BRIDGE_PARAMS
    if experiment == 'moves' and not experiment_file:
        base = {**base, **HIL_MOVES_BRIDGE_PARAMS}
    bridge = NodeSpec(
        'hardware_bridge',
        'micro_platform_hw.hardware_bridge',
        {
            'device_address': address,
            'autostart': True,
            'sample_rate_hz': float(rate_hz),
            **base,
            **dict(bridge_params or {}),
        },
        [config_file('hardware_bridge.yaml')],
    )
    rest = sim_graph(
        controller=controller,
        out=out,
        clock_mode='lockstep' if mode == 'hil' else 'realtime',
        experiment=experiment,
        experiment_file=experiment_file,
        rate_hz=rate_hz,
        seed=seed,
        design=design,
        include=('kinematics', 'fine_controller', 'experiment', 'recorder'),
        # hil: a stalled process pauses the whole loop (plant included), so a longer wall-time
        # stale limit only avoids needless "stale" holds
        extra_params={
            'fine_controller': {'stale_timeout_s': 5.0 if experiment == 'moves' else 0.5},
            **({'coordinator': {'schedule_moves': int(moves)}} if moves is not None else {}),
        }
        if mode == 'hil'
        else None,
    )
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
        self.last_pose_stamp_s = 0.0
        self.pose_stamp_at_schedule_s: float | None = None
        self.expected_commands = 0
        self.bridge_state = ''
        self.bridge_values: dict[str, str] = {}
        # (no pose_cmd subscription here: the experiment counts pose_cmd subscribers before it
        # publishes)
        self.node.create_subscription(PoseStamped, 'pose', self._on_pose, CONTROL_QOS)
        self.node.create_subscription(
            DiagnosticArray, '/diagnostics', self._on_diag, DIAGNOSTICS_QOS
        )
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_pose(self, msg) -> None:  # noqa: ANN001
        self.last_pose_stamp_s = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.poses.append((msg.pose.position.x, msg.pose.position.y))
        del self.poses[:-2000]

    def _on_diag(self, msg) -> None:  # noqa: ANN001
        for st in msg.status:
            if st.name.endswith('/hardware_bridge'):
                self.bridge_values = {kv.key: kv.value for kv in st.values}
                self.bridge_state = self.bridge_values.get('state', '')
            elif st.name.endswith('/fine_controller') and self.pose_stamp_at_schedule_s is None:
                values = {kv.key: kv.value for kv in st.values}
                if int(values.get('pose_cmd_accepted', '0')) >= self.expected_commands > 0:
                    # the controller has the whole schedule; graph clock now (last pose stamp seen)
                    self.pose_stamp_at_schedule_s = self.last_pose_stamp_s

    def spin(self, timeout_s: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)

    def settled(self, tol_m: float, n: int) -> bool:
        tail = self.poses[-n:]
        return len(tail) == n and all(abs(x) < tol_m and abs(y) < tol_m for x, y in tail)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def run_hw_graph(
    *,
    controller: str,
    out: Path,
    mode: str = 'hil',
    experiment: str = 'steps',
    experiment_file: str = '',
    shift_s: float = 1.0,
    lockstep_delay: int = 0,
    rate_hz: float = 1000.0,
    emulator_args: tuple[str, ...] = (),
    settle_tol_m: float = 2e-8,
    settle_samples: int = 200,
    settle_timeout_s: float = 30.0,
    timeout_s: float = 180.0,
    bridge_params: Mapping[str, Any] | None = None,
    domain_id: int | None = None,
    moves: int | None = None,
    seed: int = 0,
    design: Mapping[str, Any] | None = None,
    log=print,
) -> dict[str, Any]:  # noqa: ANN001
    """Run the hardware graph once (module docstring).

    Returns emulator stats, the bridge's last diagnostics and (hil) the schedule file used.

    Raises
    ------
    MicroPlatformError
        If a node dies, the loop does not settle, the schedule arrives after its first step, or the
        run does not finish in time.
    """
    from micro_platform_control.experiments import schedule_for
    from micro_platform_bringup.graph import Graph, GraphError

    if mode not in ('hil', 'realtime'):
        raise InvalidInputError(f"mode must be 'hil' or 'realtime', got {mode!r}")
    out = Path(out).resolve()
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InvalidInputError(
            f'--out {out} already exists and is not empty; choose a new directory'
        )
    log_dir = out.parent / f'.{out.name}.logs'
    log_dir.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {'mode': mode}
    moves_run = experiment == 'moves' and not experiment_file
    if moves_run and mode != 'hil':
        raise InvalidInputError(
            'the moves experiment runs on the hardware in hil mode (--clock lockstep) only'
        )
    if moves_run:
        emulator_args = (*HIL_MOVES_EMULATOR_ARGS, *emulator_args)
    elif mode == 'hil':
        experiment_file = str(
            shifted_schedule_file(
                log_dir / 'schedule.yaml',
                experiment=experiment,
                experiment_file=experiment_file,
                shift_s=shift_s,
            )
        )
        result['schedule_file'] = experiment_file
    schedule = schedule_for(experiment, experiment_file)
    moves_duration_s = schedule.duration_s
    if moves_run and moves is not None:
        from micro_platform_control.dual_stage_sim import move_schedule

        moves_duration_s = move_schedule(int(moves), seed=seed).duration_s
    elif moves_run:
        from micro_platform_control.dual_stage_sim import move_schedule

        moves_duration_s = move_schedule(seed=seed).duration_s
    stepping = 'lockstep' if mode == 'hil' else 'wall'
    emu = start_emulator(
        '--stepping',
        stepping,
        '--lockstep-delay',
        str(int(lockstep_delay)),
        *emulator_args,
        max_run_s=timeout_s + settle_timeout_s + 60,
    )
    result['address'] = emu.address
    specs = hw_specs(
        address=emu.address,
        controller=controller,
        out=out,
        mode=mode,
        experiment=experiment,
        experiment_file=experiment_file,
        rate_hz=rate_hz,
        moves=moves,
        seed=seed,
        design=design,
        bridge_params={'link_key_file': emu.key_file, **dict(bridge_params or {})},
    )
    exp = next((s for s in specs if s.name == 'experiment'), None)
    first = specs if mode == 'hil' else [s for s in specs if s.name != 'experiment']
    graph = Graph(first, domain_id=domain_id, log_dir=log_dir)
    log(
        f'hw_run: {mode}, {controller}, emulator at {emu.address}, '
        f'ROS_DOMAIN_ID={graph.domain_id}, '
        f'logs in {graph.log_dir}'
    )
    watch = None
    try:
        graph.start()
        watch = _PoseWatch(graph.domain_id)
        watch.expected_commands = len(schedule.commands)
        if moves_run:  # the coordinator runs the schedule; the run lasts its graph-clock duration
            _wait_graph_clock(
                watch, moves_duration_s, timeout_s=timeout_s, check_alive=lambda: _check(graph)
            )
            log(f'hw_run: moves schedule done at graph time {watch.last_pose_stamp_s:.3f} s')

        def check_alive() -> None:
            for name, rc in graph.poll().items():
                if rc is not None and not (name == 'experiment' and rc == 0):
                    raise GraphError(
                        f'node {name} exited with code {rc}:\n{graph.log_text(name)[-1500:]}'
                    )

        if mode == 'realtime':
            deadline = time.monotonic() + settle_timeout_s
            while not (
                watch.bridge_state == 'RUNNING' and watch.settled(settle_tol_m, settle_samples)
            ):
                check_alive()
                if time.monotonic() > deadline:
                    raise GraphError(
                        f'the loop did not settle at the nominal pose within {settle_timeout_s:g} '
                        's '
                        f'(bridge {watch.bridge_state or "silent"}, last pose {watch.poses[-1:]}, '
                        f'bridge output {watch.bridge_values.get("output_v")} V, '
                        f'commands {watch.bridge_values.get("commands")})'
                    )
                watch.spin(0.01)
            log('hw_run: loop settled at the nominal pose; starting the experiment')
            if exp is not None:
                graph.start_node(exp)
        deadline = time.monotonic() + timeout_s
        proc = graph.procs['experiment'] if not moves_run else None
        while proc is not None and proc.poll() is None:
            check_alive()
            if time.monotonic() > deadline:
                raise GraphError(
                    f'the experiment did not finish within {timeout_s:g} s '
                    f'(graph clock at {watch.last_pose_stamp_s:.3f} s)'
                )
            watch.spin(0.05)
        if proc is not None and proc.returncode != 0:
            raise GraphError(
                'experiment exited with '
                f'{proc.returncode}:\n{graph.log_text("experiment")[-1500:]}'
            )
        end = time.monotonic() + 0.5  # let the last samples reach the recorder
        while time.monotonic() < end:
            watch.spin(0.05)
        result['bridge'] = dict(watch.bridge_values)
        result['pose_stamp_at_schedule_s'] = watch.pose_stamp_at_schedule_s
        if watch.bridge_state != 'RUNNING':
            raise GraphError(
                'the bridge left RUNNING during the run: '
                f'{watch.bridge_values.get("fault_detail")}'
            )
        if mode == 'hil' and not moves_run:
            t_first = schedule.commands[0].t_s
            got = watch.pose_stamp_at_schedule_s
            if got is None or got >= t_first:
                raise GraphError(
                    f'the controller had the schedule at plant time {got} s, not before its first '
                    f'step at {t_first} s; use a larger --shift-s'
                )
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


def _check(graph: Any) -> None:
    """Raise GraphError if a node died (the experiment node may end with 0)."""
    from micro_platform_bringup.graph import GraphError

    for name, rc in graph.poll().items():
        if rc is not None and not (name == 'experiment' and rc == 0):
            raise GraphError(f'node {name} exited with code {rc}:\n{graph.log_text(name)[-1500:]}')


def _wait_graph_clock(
    watch: _PoseWatch, until_s: float, *, timeout_s: float, check_alive: Any
) -> None:
    """Spin until the pose stamps (graph clock) reach ``until_s``; GraphError after ``timeout_s``
    of wall time, or as soon as the bridge reports a state other than RUNNING after it ran (a
    fault: the outputs are at the safe voltage, the rest of the schedule would measure nothing)."""
    from micro_platform_bringup.graph import GraphError

    deadline = time.monotonic() + timeout_s
    ran = False
    while watch.last_pose_stamp_s < until_s:
        check_alive()
        ran = ran or watch.bridge_state == 'RUNNING'
        if ran and watch.bridge_state not in ('RUNNING', ''):
            raise GraphError(
                f'the bridge left RUNNING at graph time {watch.last_pose_stamp_s:.3f} s '
                f'({watch.bridge_state}): {watch.bridge_values.get("fault_detail")}'
            )
        if time.monotonic() > deadline:
            raise GraphError(
                f'the moves schedule did not finish within {timeout_s:g} s (graph clock at '
                f'{watch.last_pose_stamp_s:.3f} of {until_s:.3f} s, '
                f'bridge {watch.bridge_state or "silent"})'
            )
        watch.spin(0.05)


def run_and_report(*, prog: str, **options: Any) -> dict[str, Any] | None:
    """:func:`run_hw_graph` (``options``) for a command line: its log on stderr, then one summary
    line on stdout (device, bridge cycles, missed replies, round trips, emulator frames), each line
    starting with ``prog:``. None when the run failed (the reason printed on stderr)."""
    try:
        res = run_hw_graph(**options, log=lambda m: print(m, file=sys.stderr))
    except MicroPlatformError as exc:
        print(f'{prog}: {exc}', file=sys.stderr)
        return None
    b = res.get('bridge', {})
    print(
        f'{prog}: device {res.get("address", "emulator")}; bridge cycles {b.get("cycles")}, '
        f'missed replies {b.get("missed_replies")}, rtt p50 {b.get("rtt_p50_s")} s, p99 '
        f'{b.get("rtt_p99_s")} s; emulator frames {res["emulator"].get("frames")}'
    )
    return res


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    p = argparse.ArgumentParser(
        prog='python -m micro_platform_bringup.hw_run', description=__doc__.split('\n\n')[0]
    )
    p.add_argument('--mode', choices=('hil', 'realtime'), default='hil')
    p.add_argument(
        '--shift-s', type=float, default=1.0, help='hil: schedule shift (plant time, s)'
    )
    p.add_argument(
        '--lockstep-delay',
        type=int,
        choices=(0, 1),
        default=0,
        help='hil: 1 = every command acts one sample later (a timer-sampled real-time loop)',
    )
    p.add_argument('--controller', choices=('pid', 'h2', 'hinf'), default='hinf')
    p.add_argument('--experiment', default='steps')
    p.add_argument('--experiment-file', default='')
    p.add_argument('--out', type=Path, required=True)
    p.add_argument('--timeout-s', type=float, default=120.0)
    args = p.parse_args(argv)
    res = run_and_report(
        prog='hw_run',
        controller=args.controller,
        out=args.out,
        mode=args.mode,
        experiment=args.experiment,
        experiment_file=args.experiment_file,
        shift_s=args.shift_s,
        timeout_s=args.timeout_s,
        lockstep_delay=args.lockstep_delay,
    )
    return 0 if res is not None else 2


if __name__ == '__main__':
    sys.exit(main())
