"""``micro-platform run``: the whole simulated node graph as separate rclpy processes, recorded to
a bag.

Starts plant_simulator (lockstep by default), kinematics, fine_controller, experiment and recorder
with :mod:`micro_platform_bringup.graph` on a private ROS domain (a free ROS_DOMAIN_ID unless
``$ROS_DOMAIN_ID`` is set) with localhost discovery, shows the simulated time as it advances, stops
every node cleanly (SIGINT, then SIGTERM/SIGKILL after a timeout) and leaves the bag directory
``--out``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

from micro_platform_control.errors import InvalidInputError

#: Real time with the inner loop: the schedule starts this much later (s), so that every command
#: reaches the loop before it is due (the experiment publishes the schedule at once, each command
#: stamped when in force).
REALTIME_SHIFT_S = 1.0

COMMAND = 'run'
HELP = (
    'run the simulated node graph (simulator, kinematics, controller, experiment, recorder) '
    'into a bag'
)
DESCRIPTION = """\
Run the whole node graph as separate processes and record a rosbag2 bag directory (metadata.yaml + .mcap).

In lockstep mode (default) the simulator owns the clock: the run is exactly reproducible and as fast as the
processes allow. In realtime mode it runs on the wall clock at --rate-hz, like the hardware, and the fine loop
runs in the simulator's inner loop (its own process beside the plant: scales -> pose -> law -> volts without
DDS; the fine_controller node lives in the simulator's process and hands its laws over); --graph-loop runs the
old graph of separate processes in real time instead (3 to 6 samples of DDS delay: most laws limit-cycle).
In real time use a law designed for the loop's one sample of computation delay: hinf_d1, h2_d1, pid_d1, fast.
--hardware emulator --clock lockstep is hardware in the loop: the device emulator steps its plant once per
command (one device sample per command), so the run compares sample by sample with the lockstep simulator;
with --experiment moves the emulator runs the coarse drives too and the bridge carries coarse/state and
coarse/position_cmd over the link.

examples:
  micro-platform run --controller hinf --out bags/hinf
  micro-platform run --controller pid --rate-hz 10000 --experiment simultaneous --out bags/pid_sim
  micro-platform run --controller hinf_d1 --clock realtime --out bags/hinf_rt
  micro-platform run --controller pid --design tau_c_s=0.002 --design derivative_filter_n=8 --out bags/pid_slow
  micro-platform run --controller hinf_d1 --hardware emulator --out bags/hinf_hw
  micro-platform run --controller fast --hardware udp://127.0.0.1:47000 --out bags/fast_lab
  micro-platform run --hardware emulator --clock lockstep --out bags/hinf_hil
  micro-platform run --hardware emulator --experiment moves --clock lockstep --out bags/moves_hil
  micro-platform run --controller h2_d1 --experiment-file my_steps.yaml --clock realtime --out bags/h2_rt
  micro-platform run --experiment sine_dwell --out bags/dwell && micro-platform sysid bags/dwell
  micro-platform autotune bags/dwell --controller fast --loop-rate-hz 1000 --out fast.yaml
  micro-platform run --controller fast_tuned --gains-file fast.yaml --out bags/fast_tuned
"""  # noqa: E501


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``run``."""
    from micro_platform_control.cli._design import add_design_arguments
    from micro_platform_control.control.laws import LAW_REGISTRY

    names = sorted(LAW_REGISTRY)
    parser.add_argument(
        '--controller',
        choices=names + [f'{n}_tuned' for n in names],
        default='hinf',
        metavar='LAW',
        help='control law: pid, h2, hinf (the paper), fast, robust (10 kHz), h2_mimo, '
        'hinf_mimo, or <law>_tuned from --gains-file (default hinf)',
    )
    parser.add_argument(
        '--gains-file',
        default='',
        metavar='YAML',
        help='gains file of micro-platform autotune; its laws are offered as <law>_tuned',
    )
    add_design_arguments(
        parser,
        note='By default the two-DOF laws are designed for the clock mode\'s computation delay '
        '(ff_delay_samples: lockstep 0, realtime 1).',
    )
    parser.add_argument(
        '--experiment',
        choices=('steps', 'simultaneous', 'sine_dwell', 'moves'),
        default='steps',
        help="the paper's single-axis steps (default), all axes at once, or the sine-dwell "
        'identification run (voltages from the experiment node, no controller)',
    )
    parser.add_argument(
        '--experiment-file', default='', help='YAML step schedule (overrides --experiment)'
    )
    parser.add_argument(
        '--out', required=True, type=Path, help='bag directory to create (must not exist)'
    )
    parser.add_argument(
        '--clock',
        choices=('lockstep', 'realtime'),
        default=None,
        help='simulator clock (default lockstep; with --hardware: realtime)',
    )
    parser.add_argument(
        '--hardware',
        default='',
        metavar='DEVICE',
        help='run on the hardware bridge instead of the simulator: "emulator" (the device '
        'emulator, '
        'started for the run) or udp://HOST:PORT of a running device; real time with the '
        "bridge's inner loop (the run prints the device address it uses)",
    )
    parser.add_argument(
        '--link-key-file',
        default='',
        metavar='KEY',
        help='--hardware udp://...: the link key file shared with the device (mode 0600); the '
        'emulator gets a fresh one',
    )
    parser.add_argument('--rate-hz', type=float, default=1000.0, help='loop rate (Hz, (0, 20000])')
    parser.add_argument(
        '--graph-loop',
        action='store_true',
        help='realtime: run kinematics and fine_controller as separate processes (the loop '
        'crosses '
        'DDS twice) instead of the inner loop',
    )
    parser.add_argument(
        '--fifo-priority',
        type=int,
        default=50,
        metavar='P',
        help='realtime inner loop: SCHED_FIFO priority 1..99 of the loop process where the OS '
        'permits (else normal scheduling, with a message in the log); 0 = do not ask (default 50)',
    )
    parser.add_argument(
        '--seed',
        type=int,
        default=0,
        help='noise seed of the simulator and, with --experiment moves, the seed of the move '
        'schedule (0..2^32-1)',
    )
    parser.add_argument(
        '--moves',
        type=int,
        default=None,
        metavar='N',
        help='--experiment moves: number of seeded random moves the coordinator runs (default 10)',
    )
    parser.add_argument(
        '--timeout-s',
        type=float,
        default=None,
        help='give up after this much wall time (s, > 0; default: 600 s, or 60 wall seconds per '
        'simulated second of the schedule if that is longer: a 50-move schedule, 67 s simulated, '
        'took 10 to 45 minutes on a shared 2-core machine)',
    )
    parser.add_argument('--no-progress', action='store_true', help='do not show progress')


def _progress(enabled: bool, total_s: float):  # noqa: ANN202 (tqdm or a no-op)
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(
        total=round(total_s, 3),
        unit='sim s',
        desc='run',
        file=sys.stderr,
        leave=True,
        mininterval=0.5,
        bar_format='{desc}: {percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} sim s [{elapsed}]',
    )


def _advance(bar, sim_time_s: float, total_s: float) -> None:  # noqa: ANN001 (a tqdm bar)
    """Move the bar to ``sim_time_s`` (never past the total, never backwards)."""
    target = min(round(float(sim_time_s), 3), round(total_s, 3))
    if target > bar.n:
        bar.n = target
        bar.refresh()


class _Monitor:
    """A small rclpy node of the launcher that reads the simulator's /diagnostics (simulated
    time)."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('run_monitor', namespace='/platform', context=self.context)
        self.sim_time_s = 0.0
        self.timeouts = 0
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_diag(self, msg) -> None:  # noqa: ANN001
        for st in msg.status:
            if st.name.endswith('/plant_simulator'):
                values = {kv.key: kv.value for kv in st.values}
                self.sim_time_s = float(values.get('sim_time_s', self.sim_time_s))
                self.timeouts = int(values.get('command_timeouts', self.timeouts))

    def spin(self, timeout_s: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def run(args: argparse.Namespace) -> int:
    """Run the graph; 0 when the simulator finished and the bag was written."""
    import os

    from micro_platform_bringup.graph import Graph, GraphError, sim_graph
    from micro_platform_control.cli._design import design_options
    from micro_platform_control.experiments import schedule_for

    args.design_options = design_options(args)
    if args.clock is None:
        args.clock = 'realtime' if args.hardware else 'lockstep'
    if args.hardware:
        return _run_hardware(args)
    out: Path = args.out
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InvalidInputError(
            f'--out {out} already exists and is not empty; choose a new directory'
        )
    if not (args.rate_hz > 0 and args.rate_hz <= 20000):
        raise InvalidInputError(f'--rate-hz must be in (0, 20000], got {args.rate_hz}')
    if not 0 <= args.seed <= 2**32 - 1:
        raise InvalidInputError(f'--seed must be in 0..{2**32 - 1}, got {args.seed}')
    moves = _moves_count(args)
    args.timeout_s = _wall_timeout_s(args)
    if not 0 <= args.fifo_priority <= 99:
        raise InvalidInputError(f'--fifo-priority must be in 0..99, got {args.fifo_priority}')
    inner_loop = (
        args.clock == 'realtime' and not args.graph_loop and args.experiment != 'sine_dwell'
    )
    experiment_file = args.experiment_file
    log_dir = out.resolve().parent / f'.{out.name}.logs'
    if inner_loop:
        # the commands are stamped when in force; shifted by REALTIME_SHIFT_S so that they reach
        # the loop before they are due on a loaded machine (the same file is kept in the logs)
        from micro_platform_bringup.hw_run import shifted_schedule_file

        log_dir.mkdir(parents=True, exist_ok=True)
        experiment_file = str(
            shifted_schedule_file(
                log_dir / 'schedule.yaml',
                experiment=args.experiment,
                experiment_file=args.experiment_file,
                shift_s=REALTIME_SHIFT_S,
            )
        )
    schedule = schedule_for(args.experiment, experiment_file)
    moves_params: dict[str, dict[str, object]] = {}
    if moves is not None:  # the coordinator's schedule and the simulator's duration follow N
        from micro_platform_control.dual_stage_sim import move_schedule

        schedule = replace(schedule, duration_s=move_schedule(moves, seed=args.seed).duration_s)
        moves_params = {'coordinator': {'schedule_moves': moves}}
    specs = sim_graph(
        controller=args.controller,
        out=out.resolve(),
        clock_mode=args.clock,
        inner_loop=inner_loop,
        fifo_priority=args.fifo_priority,
        experiment=args.experiment,
        experiment_file=experiment_file,
        rate_hz=args.rate_hz,
        seed=args.seed,
        design=args.design_options,
        extra_params={
            'plant_simulator': {'duration_s': schedule.duration_s + (1.0 if inner_loop else 0.0)},
            'fine_controller': {'gains_file': _gains_path(args.gains_file)},
            **moves_params,
        },
    )
    graph = Graph(specs, log_dir=log_dir)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    mode = args.clock + (' inner loop' if inner_loop else '')
    print(
        f'run: {args.controller}, {schedule.name} ({schedule.duration_s:g} s simulated, {mode}), '
        f'ROS_DOMAIN_ID={graph.domain_id}, logs in {graph.log_dir}',
        file=sys.stderr,
    )
    monitor = None
    bar = None
    code = 1
    graph.start()
    try:
        try:
            monitor = _Monitor(graph.domain_id)
        except Exception as exc:  # progress is optional; the run is not
            print(f'run: no progress display ({exc})', file=sys.stderr)
        bar = _progress(not args.no_progress and monitor is not None, schedule.duration_s)
        deadline = time.monotonic() + args.timeout_s
        sim = graph.procs['plant_simulator']
        while sim.poll() is None:
            for name, rc in graph.poll().items():
                if rc not in (None, 0):
                    raise GraphError(
                        f'node {name} exited with code {rc}:\n{graph.log_text(name)[-1500:]}'
                    )
            if time.monotonic() > deadline:
                raise GraphError(f'the run did not finish within --timeout-s {args.timeout_s:g} s')
            if monitor is not None:
                monitor.spin(0.1)
                if bar is not None:
                    _advance(bar, monitor.sim_time_s, schedule.duration_s)
            else:
                time.sleep(0.1)
        if sim.returncode != 0:
            raise GraphError(
                f'plant_simulator exited with code {sim.returncode}:\n'
                f'{graph.log_text("plant_simulator")[-1500:]}'
            )
        if bar is not None:
            _advance(bar, schedule.duration_s, schedule.duration_s)
        # let the recorder take what is still in flight (the last samples) before it is stopped
        experiment = graph.procs.get('experiment')
        if experiment is not None:
            try:
                experiment.wait(timeout=5.0)
            except Exception:  # noqa: BLE001 - it is stopped below either way
                pass
        time.sleep(0.5)
        code = 0
    except KeyboardInterrupt:
        print('run: interrupted; stopping the graph', file=sys.stderr)
        code = 130
    except Exception as exc:
        if type(exc).__name__ != 'ExternalShutdownException':  # rclpy's form of Ctrl-C
            raise
        print('run: interrupted; stopping the graph', file=sys.stderr)
        code = 130
    finally:
        if bar is not None:
            bar.close()
        if monitor is not None:
            monitor.close()
        codes = graph.stop()
    bad = {n: c for n, c in codes.items() if c not in (0, None)}
    if bad:
        print(f'run: nodes ended with {bad} (logs in {graph.log_dir})', file=sys.stderr)
    counts = _bag_counts(out)
    print(f'run: bag {out} ({", ".join(f"{t}: {n}" for t, n in counts.items())})')
    return code if not bad.get('recorder') else 1


def _run_hardware(args: argparse.Namespace) -> int:
    """``--hardware``: the bridge graph in real time (inner loop), or hardware in the loop (--clock
    lockstep)."""
    from micro_platform_bringup.graph import Graph, GraphError
    from micro_platform_bringup.hw_run import shifted_schedule_file
    from micro_platform_bringup.realtime_graph import (
        REALTIME_GRAPH_ENV,
        inner_loop_hw_specs,
        start_device,
    )

    out: Path = args.out
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InvalidInputError(
            f'--out {out} already exists and is not empty; choose a new directory'
        )
    if args.hardware != 'emulator' and not args.hardware.startswith(('udp://', 'serial://')):
        raise InvalidInputError(
            f'--hardware must be "emulator" or udp://HOST:PORT, got {args.hardware!r}'
        )
    args.timeout_s = _wall_timeout_s(args)
    if args.clock == 'lockstep':
        return _run_hil(args)
    if args.experiment == 'sine_dwell':
        raise InvalidInputError(
            '--hardware runs step schedules (--experiment steps/simultaneous or --experiment-file)'
        )
    log_dir = out.resolve().parent / f'.{out.name}.logs'
    log_dir.mkdir(parents=True, exist_ok=True)
    schedule_file = shifted_schedule_file(
        log_dir / 'schedule.yaml',
        experiment=args.experiment,
        experiment_file=args.experiment_file,
        shift_s=REALTIME_SHIFT_S,
    )
    from micro_platform_control.experiments import schedule_for

    schedule = schedule_for('steps', str(schedule_file))
    address, stop_device, key_file = start_device(
        args.hardware,
        max_run_s=args.timeout_s + 60.0,
        fifo_priority=args.fifo_priority,
        key_file=args.link_key_file,
    )
    print(f'run: device {address}', flush=True)
    code = 1
    try:
        specs = inner_loop_hw_specs(
            address=address,
            controller=args.controller,
            out=out.resolve(),
            experiment_file=str(schedule_file),
            rate_hz=args.rate_hz,
            fifo_priority=args.fifo_priority,
            design=args.design_options,
            controller_params={'gains_file': _gains_path(args.gains_file)},
            bridge_params={'link_key_file': key_file},
        )
        graph = Graph(specs, log_dir=log_dir, env=REALTIME_GRAPH_ENV)
        print(
            f'run: {args.controller} on {address}, {schedule.duration_s:g} s real time (inner '
            'loop), '
            f'ROS_DOMAIN_ID={graph.domain_id}, logs in {graph.log_dir}',
            file=sys.stderr,
        )
        graph.start()
        try:
            deadline = time.monotonic() + args.timeout_s
            experiment = graph.procs['experiment']
            while experiment.poll() is None:
                for name, rc in graph.poll().items():
                    if rc not in (None, 0):
                        raise GraphError(
                            f'node {name} exited with code {rc}:\n{graph.log_text(name)[-1500:]}'
                        )
                if time.monotonic() > deadline:
                    raise GraphError(
                        f'the run did not finish within --timeout-s {args.timeout_s:g} s'
                    )
                time.sleep(0.1)
            time.sleep(0.5)  # the last samples reach the recorder
            code = 0
        except KeyboardInterrupt:
            print('run: interrupted; stopping the graph', file=sys.stderr)
            code = 130
        finally:
            codes = graph.stop()
    finally:
        stop_device()
    bad = {n: c for n, c in codes.items() if c not in (0, None)}
    if bad:
        print(f'run: nodes ended with {bad} (logs in {log_dir})', file=sys.stderr)
    counts = _bag_counts(out)
    print(f'run: bag {out} ({", ".join(f"{t}: {n}" for t, n in counts.items())})')
    return code if not bad.get('recorder') else 1


def _run_hil(args: argparse.Namespace) -> int:
    """``--hardware emulator --clock lockstep``: hardware in the loop (one device sample per
    command), the graph of :mod:`micro_platform_bringup.hw_run` (steps, or the dual-stage moves
    with the coarse axes)."""
    from micro_platform_bringup.hw_run import run_and_report

    if args.hardware != 'emulator':
        raise InvalidInputError(
            '--clock lockstep with --hardware needs the device emulator (--hardware emulator): '
            'a real board runs on its own clock (use --clock realtime)'
        )
    res = run_and_report(
        prog='run',
        controller=args.controller,
        out=args.out,
        mode='hil',
        experiment=args.experiment,
        experiment_file=args.experiment_file,
        rate_hz=args.rate_hz,
        timeout_s=args.timeout_s,
        seed=args.seed,
        design=args.design_options,
        moves=_moves_count(args),
    )
    if res is None:
        return 1
    counts = _bag_counts(args.out)
    print(f'run: bag {args.out} ({", ".join(f"{t}: {n}" for t, n in counts.items())})')
    return 0


#: Wall time a run may take at least (s), and per simulated second of its schedule.
MIN_TIMEOUT_S = 600.0
TIMEOUT_S_PER_SIMULATED_S = 60.0


def _wall_timeout_s(args: argparse.Namespace) -> float:
    """``--timeout-s`` checked, or its default: :data:`MIN_TIMEOUT_S`, or
    :data:`TIMEOUT_S_PER_SIMULATED_S` per simulated second of the schedule if that is longer.

    Raises
    ------
    InvalidInputError
        A value that is not a finite number > 0.
    """
    if args.timeout_s is not None:
        if not (math.isfinite(args.timeout_s) and args.timeout_s > 0):
            raise InvalidInputError(
                f'--timeout-s must be a finite number > 0, got {args.timeout_s}'
            )
        return float(args.timeout_s)
    moves = _moves_count(args)
    if moves is not None:
        from micro_platform_control.dual_stage_sim import move_schedule

        simulated_s = move_schedule(moves, seed=args.seed).duration_s
    else:
        from micro_platform_control.experiments import schedule_for

        simulated_s = schedule_for(args.experiment, args.experiment_file).duration_s
    return max(MIN_TIMEOUT_S, TIMEOUT_S_PER_SIMULATED_S * simulated_s)


def _moves_count(args: argparse.Namespace) -> int | None:
    """``--moves`` checked: None (the default schedule) or a count >= 1 with ``--experiment
    moves``."""
    if args.moves is None:
        return None
    if args.experiment != 'moves' or args.experiment_file:
        raise InvalidInputError('--moves needs --experiment moves (and no --experiment-file)')
    if args.moves < 1:
        raise InvalidInputError(f'--moves must be at least 1, got {args.moves}')
    return int(args.moves)


def _gains_path(text: str) -> str:
    """Absolute path of the gains file ('' for none); a missing file is an error here, not in a
    node log."""
    if not text:
        return ''
    path = Path(text).expanduser().resolve()
    if not path.is_file():
        raise InvalidInputError(
            f'--gains-file {text}: no such file (write one with micro-platform autotune)'
        )
    return str(path)


def _bag_counts(out: Path) -> dict[str, int]:
    import yaml

    try:
        info = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        return {
            t['topic_metadata']['name']: int(t['message_count'])
            for t in info['topics_with_message_count']
        }
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return {}
