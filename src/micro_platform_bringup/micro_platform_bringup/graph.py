"""The project's own launcher: starts the node graph as separate processes, without ``ros2
launch``.

Used by ``micro-platform run`` and by the multi-process tests. Each node is ``sys.executable -m
<module>
--ros-args -r __ns:=/platform -r __node:=<name> --params-file <config yaml> --params-file <overrides yaml>``,
in its own session (so a terminal's Ctrl-C reaches only the launcher, which then stops the nodes in
order). Lifecycle nodes (``NodeSpec.lifecycle``: fine_controller, plant_simulator) start
unconfigured; once every process is started the launcher configures, then activates them through
their ``change_state`` services (:mod:`micro_platform_bringup.lifecycle`), awaiting each service
and response; a failed transition stops the graph and raises :class:`GraphError` with the node's
reason. The environment of every child: ``ROS_DOMAIN_ID`` (a free id unless one is given),
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless set, ``PYTHONPATH`` as given, and the rest
inherited.

Stopping (:meth:`Graph.stop`): SIGINT to every node (the recorder last, so it records to the end),
then SIGTERM after ``timeout_s`` and SIGKILL after another ``timeout_s``; every process is waited
for, so none is left behind. Only the launcher's own children are signalled, by pid. A launcher that
dies without stopping them (killed, crashed) leaves none running either: each node asked the kernel
for SIGINT when its parent dies (``nodes.runner``, ``MICRO_PLATFORM_LAUNCHER_PID``).

The standard simulator graph (:func:`sim_graph`) uses the parameter files in this package's
``config/`` that the launch files for a real Jazzy install use too (``sim.launch.py``), plus
per-run overrides.
"""  # noqa: E501

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Literal, Mapping, Sequence

import yaml

from micro_platform_control.control.defaults import REALTIME_FF_SLEW_V_PER_S
from micro_platform_control.control.design_options import design_parameters
from micro_platform_control.errors import MicroPlatformError
from micro_platform_control.nodes.conversions import NAMESPACE
from micro_platform_control.launcher_lifetime import LAUNCHER_PID_ENV
from micro_platform_control.params.tables import RUN_PREFIX, inner_loop_controller_parameters

__all__ = [
    'NAMESPACE',
    'NodeSpec',
    'Graph',
    'GraphError',
    'free_domain_id',
    'config_file',
    'sim_graph',
    'design_for_clock',
]


class GraphError(MicroPlatformError, RuntimeError):
    """A node of the graph failed to start, died, or the graph did not finish in time."""


@dataclass
class NodeSpec:
    """One node process.

    Attributes
    ----------
    name : str
        Node name (= executable name).
    module : str
        Python module with ``main()`` run as ``python -m module``.
    params : dict
        Parameter overrides (written to a params file, so strings, lists and JSON text stay what
        they are).
    param_files : list of path
        Parameter YAML files applied before ``params`` (e.g. ``config/*.yaml``).
    use_sim_time : bool
        Run on ``/clock``.
    lifecycle : bool
        A lifecycle node: :meth:`Graph.start` configures and activates it through its lifecycle
        services.
    """

    name: str
    module: str
    params: dict[str, Any] = field(default_factory=dict)
    param_files: list[Path] = field(default_factory=list)
    use_sim_time: bool = False
    lifecycle: bool = False


def _port_free(port: int) -> bool:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(('0.0.0.0', port))
        return True
    except OSError as exc:
        return exc.errno != errno.EADDRINUSE
    finally:
        sock.close()


@contextlib.contextmanager
def _nothing() -> Iterator[None]:
    yield


def free_domain_id(
    candidates: Sequence[int] = tuple(range(200, 233)), *, lock_dir: Path | None = None
) -> tuple[int, Any]:
    """A ROS_DOMAIN_ID no DDS participant on this host uses, and a lock that reserves it.

    A domain is taken if the first participant's unicast discovery port (RTPS: 7400 + 250 d + 10)
    is bound. The returned lock (an open file with an exclusive ``flock``) keeps parallel launchers
    on this host from picking the same id; keep it open for the run (it is released when closed or
    the process ends).

    Raises
    ------
    GraphError
        If every candidate is taken.
    """
    lock_root = lock_dir if lock_dir is not None else Path(tempfile.gettempdir())
    for d in candidates:
        if not 0 <= d <= 232:
            continue
        lock = open(lock_root / f'micro_platform_domain_{d}.lock', 'w')  # noqa: SIM115 (returned to caller)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        if _port_free(7400 + 250 * d + 10) and _port_free(7400 + 250 * d + 11):
            return d, lock
        lock.close()
    raise GraphError(
        f'no free ROS_DOMAIN_ID among {list(candidates)[0]}..{list(candidates)[-1]}; '
        f'set ROS_DOMAIN_ID yourself'
    )


def config_file(name: str, *, package: str = 'micro_platform_bringup') -> Path:
    """``config/<name>`` of ``package``: from the source tree when running from it, else the
    install prefix."""
    candidates = []
    for prefix in [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p] + [
        sys.prefix
    ]:
        candidates.append(Path(prefix) / 'share' / package / 'config' / name)
    here = Path(__file__).resolve()
    candidates.append(
        here.parents[2] / package / 'config' / name
    )  # src/<package>/config in the source tree
    source = here.parents[2] / package / 'config' / name
    if source.is_file():  # prefer the source tree when running from it (tests, development)
        return source
    for c in candidates:
        if c.is_file():
            return c
    raise GraphError(
        f'parameter file config/{name} of {package} not found (looked in '
        f'{", ".join(str(c) for c in candidates)})'
    )


class Graph:
    """A set of node processes on one ROS domain (module docstring).

    Parameters
    ----------
    specs : sequence of NodeSpec
        Started in this order; stopped in reverse order except that ``recorder`` goes last.
    domain_id : int, optional, keyword-only
        ROS_DOMAIN_ID; default: ``$ROS_DOMAIN_ID`` if set, else :func:`free_domain_id`.
    domain_candidates : sequence of int, keyword-only
        Where to look for a free id.
    log_dir : path, optional, keyword-only
        Per-node stdout/stderr logs and params files (default: a temporary directory).
    env : mapping, optional, keyword-only
        Extra environment for the children.
    """

    def __init__(
        self,
        specs: Sequence[NodeSpec],
        *,
        domain_id: int | None = None,
        domain_candidates: Sequence[int] = tuple(range(200, 233)),
        log_dir: Path | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.specs = list(specs)
        self._lock = None
        if domain_id is None and os.environ.get('ROS_DOMAIN_ID'):
            domain_id = int(os.environ['ROS_DOMAIN_ID'])
        if domain_id is None:
            domain_id, self._lock = free_domain_id(domain_candidates)
        self.domain_id = int(domain_id)
        self._tmp = None
        if log_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix='micro_platform_graph_')
            log_dir = Path(self._tmp.name)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ)
        self.env['ROS_DOMAIN_ID'] = str(self.domain_id)
        self.env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.env.pop('ROS_LOCALHOST_ONLY', None)
        self.env['PYTHONUNBUFFERED'] = '1'
        self.env[LAUNCHER_PID_ENV] = str(os.getpid())  # the nodes stop if the launcher dies
        if env:
            self.env.update(env)
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, Any] = {}

    # -- life cycle -------------------------------------------------------------------------------
    def command(self, spec: NodeSpec) -> list[str]:
        """The command line of one node (params files written to the log directory)."""
        params = dict(spec.params)
        if spec.use_sim_time:
            params['use_sim_time'] = True
        overrides = self.log_dir / f'{spec.name}.params.yaml'
        overrides.write_text(
            yaml.safe_dump({f'{NAMESPACE}/{spec.name}': {'ros__parameters': params}}),
            encoding='utf-8',
        )
        cmd = [
            sys.executable,
            '-m',
            spec.module,
            '--ros-args',
            '-r',
            f'__ns:={NAMESPACE}',
            '-r',
            f'__node:={spec.name}',
        ]
        for f in spec.param_files:
            cmd += ['--params-file', str(f)]
        cmd += ['--params-file', str(overrides)]
        return cmd

    def start(self) -> None:
        """Start every node (in order), then bring the lifecycle nodes up (:meth:`bring_up`).

        Raises
        ------
        GraphError
            A lifecycle node did not configure or activate (the message has its reason); the graph
            is stopped.
        """
        for spec in self.specs:
            self.start_node(spec)
        managed = [spec.name for spec in self.specs if spec.lifecycle]
        if managed:
            try:
                self.bring_up(managed)
            except BaseException:
                self.stop()
                raise

    def bring_up(self, names: Sequence[str], *, timeout_s: float = 300.0) -> None:
        """Configure, then activate the lifecycle nodes ``names`` through their services (each step
        awaits the service and its response; a node process that exits ends the wait at once).

        Raises
        ------
        GraphError
            A transition failed (with the node's ``configure failed: ...`` line) or did not
            complete in time.
        """
        from micro_platform_bringup.lifecycle import LifecycleClient, LifecycleError

        by_fqn = {f'{NAMESPACE}/{name}': name for name in names}

        def alive(fqn: str) -> str:
            code = self.procs[by_fqn[fqn]].poll()
            return '' if code is None else f'the process exited with code {code}'

        try:
            with LifecycleClient(self.domain_id, env=self.env) as client:
                client.bring_up(list(by_fqn), timeout_s=timeout_s, alive=alive)
        except LifecycleError as exc:
            name = next((n for fqn, n in by_fqn.items() if str(exc).startswith(fqn)), '')
            reasons = (
                [
                    line.split(' failed: ', 1)[1].strip()
                    for line in self.log_text(name).splitlines()
                    if 'configure failed: ' in line or 'activate failed: ' in line
                ]
                if name
                else []
            )
            raise GraphError(
                f'{exc}'
                + (f': {reasons[-1]}' if reasons else '')
                + (f'\n{self.log_text(name)[-1500:]}' if name and not reasons else '')
            ) from None

    def start_node(self, spec: NodeSpec) -> subprocess.Popen:
        """Start one node; its output goes to ``<log_dir>/<name>.log``."""
        if spec.name in self.procs and self.procs[spec.name].poll() is None:
            raise GraphError(f'node {spec.name} is already running')
        log = open(self.log_dir / f'{spec.name}.log', 'ab')  # noqa: SIM115 (closed in stop())
        self._logs[spec.name] = log
        proc = subprocess.Popen(
            self.command(spec),
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        self.procs[spec.name] = proc
        return proc

    def log_text(self, name: str) -> str:
        """What a node printed so far."""
        path = self.log_dir / f'{name}.log'
        return path.read_text(encoding='utf-8', errors='replace') if path.exists() else ''

    def poll(self) -> dict[str, int | None]:
        """Return code per node (None while running)."""
        return {name: p.poll() for name, p in self.procs.items()}

    def wait_for_exit(self, name: str, *, timeout_s: float, fail_on_death: bool = True) -> int:
        """Wait until node ``name`` exits; returns its code.

        Raises
        ------
        GraphError
            On timeout, or (``fail_on_death``) when another node exits with an error first.
        """
        deadline = time.monotonic() + timeout_s
        proc = self.procs[name]
        while True:
            try:
                return proc.wait(timeout=0.1)
            except subprocess.TimeoutExpired:
                pass
            if fail_on_death:
                for other, code in self.poll().items():
                    if other != name and code not in (None, 0):
                        raise GraphError(
                            f'node {other} exited with code {code} before {name} finished:\n'
                            f'{self.log_text(other)[-2000:]}'
                        )
            if time.monotonic() > deadline:
                raise GraphError(f'node {name} did not finish within {timeout_s:g} s')

    def stop_node(self, name: str, *, timeout_s: float = 5.0, interrupted: bool = False) -> int:
        """SIGINT, then SIGTERM, then SIGKILL (each after ``timeout_s``); returns the exit code.

        ``interrupted``: SIGINT was already sent (by :meth:`stop`), so wait before escalating.
        """
        proc = self.procs[name]
        for sig in (None if interrupted else signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if proc.poll() is not None:
                break
            if sig is not None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(sig)
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                continue
        code = proc.wait()
        log = self._logs.pop(name, None)
        if log is not None:
            log.close()
        return code

    def stop(self, *, timeout_s: float = 5.0) -> dict[str, int]:
        """Stop every node (all but the recorder at once, then the recorder); returns the exit
        codes."""
        names = [n for n in reversed(list(self.procs)) if n != 'recorder']
        for name in names:  # signal all first, so they shut down in parallel
            proc = self.procs[name]
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGINT)
        codes = {
            name: self.stop_node(name, timeout_s=timeout_s, interrupted=True) for name in names
        }
        if 'recorder' in self.procs:
            codes['recorder'] = self.stop_node('recorder', timeout_s=timeout_s)
        if self._lock is not None:
            self._lock.close()
            self._lock = None
        return codes

    def __enter__(self) -> Graph:
        self.start()
        return self

    def __exit__(self, *exc: object) -> Literal[False]:
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
        return False


def design_for_clock(design: Mapping[str, Any] | None, *, clock_mode: str) -> dict[str, Any]:
    """The fine controller's design options (``{field: value}``, the fields of
    :class:`~micro_platform_control.control.design_options.DesignOptions`): the user's, plus the
    clock mode's computation delay.

    In lockstep the controller's answer to sample k is applied at k (no delay); in real time at k +
    1 or later, so ``ff_delay_samples`` defaults to 0 or 1; in real time ``ff_slew_v_per_s``
    defaults to :data:`~micro_platform_control.control.defaults.REALTIME_FF_SLEW_V_PER_S` (the
    fast law's steps inside the hardware bridge's slew limit). ``micro-platform run`` and the
    launch files all use this, so they design the same laws.

    Raises
    ------
    InvalidInputError
        An unknown field or a value of the wrong type (the message names it).
    """
    realtime = {} if clock_mode == 'lockstep' else {'ff_slew_v_per_s': REALTIME_FF_SLEW_V_PER_S}
    options = {
        'ff_delay_samples': 0 if clock_mode == 'lockstep' else 1,
        **realtime,  # the fast law's steps inside the bridge's slew limit
        **dict(design or {}),
    }
    design_parameters(options)  # refuses an unknown field or a bad type here, not in a node log
    return options


def sim_graph(
    *,
    controller: str = 'hinf',
    out: Path | str | None = None,
    clock_mode: str = 'lockstep',
    experiment: str = 'steps',
    experiment_file: str = '',
    duration_s: float | None = None,
    rate_hz: float = 1000.0,
    seed: int = 0,
    design: Mapping[str, Any] | None = None,
    extra_params: Mapping[str, Mapping[str, Any]] | None = None,
    include: Sequence[str] = (
        'plant_simulator',
        'kinematics',
        'fine_controller',
        'experiment',
        'recorder',
    ),
    inner_loop: bool = False,
    fifo_priority: int = 0,
) -> list[NodeSpec]:
    """The simulator graph of ``micro-platform run`` (and ``sim.launch.py``) as NodeSpecs.

    Start-up is ordered by events (docs/architecture.md): the experiment publishes its schedule
    once the controller's and the recorder's ``pose_cmd`` readers are matched; in lockstep the
    controller opens its voltage publisher once it holds the whole schedule
    (``start_after_commands``), and the simulator sends sample 0 once its ``scales`` writer is
    matched by kinematics and the recorder and its ``fine/voltage_cmd`` reader by the controller
    (or the sine-dwell experiment). It runs for the schedule's duration (``duration_s`` overrides)
    and exits. ``design`` (``{field: value}`` of the laws' design options, e.g. ``{'tau_c_s':
    0.002}``) goes to the controller as its ``design.*`` parameters, with the clock mode's
    computation delay added (:func:`design_for_clock`).

    ``inner_loop`` (real time only): the fine loop runs in the simulator's inner loop (SPEC section
    8): the fine_controller is built inside the plant_simulator process (its parameters in
    ``fine_controller.*``) and no kinematics node runs (the loop computes the pose and
    publishes it as telemetry); ``fifo_priority`` > 0 asks SCHED_FIFO for the loop process.
    """
    from micro_platform_control.experiments import schedule_for

    schedule = schedule_for(experiment, experiment_file)
    duration = float(duration_s) if duration_s is not None else schedule.duration_s
    lockstep = clock_mode == 'lockstep'
    dwell = experiment == 'sine_dwell' and not experiment_file
    if dwell:  # the experiment drives the voltages; the controller must not run
        include = tuple(n for n in include if n != 'fine_controller')
    moves = experiment == 'moves' and not experiment_file
    # dual stage: the coordinator runs the move schedule (docs/dual_stage.md); no step experiment
    if moves:
        include = tuple(n for n in include if n != 'experiment') + ('coordinator',)
    rec = 1 if 'recorder' in include else 0
    has = {n: (n in include) for n in ('kinematics', 'fine_controller', 'experiment')}
    extra = {k: dict(v) for k, v in (extra_params or {}).items()}
    options = design_for_clock(design, clock_mode=clock_mode)
    sim_params: dict[str, Any] = {
        'clock_mode': clock_mode,
        'rate_hz': float(rate_hz),
        'duration_s': duration,
        'seed': int(seed),
        'wait_subscribers': [f'scales:{int(has["kinematics"]) + rec}'],
        'wait_publishers': [f'fine/voltage_cmd:{int(has["fine_controller"] or dwell)}'],
    }
    if moves:
        sim_params.update(
            {
                'coarse_axes': True,
                'coarse_nonideal': True,
                'wait_subscribers': sim_params['wait_subscribers']
                + [f'coarse/state:{1 + int(has["fine_controller"]) + rec}'],
                'wait_publishers': sim_params['wait_publishers'] + ['coarse/position_cmd:1'],
            }
        )
    readers = [n for n in ('fine_controller', 'recorder') if n in include]
    # lockstep with the simulator: the controller answers only once it holds the whole schedule
    # (start gate)
    gated = lockstep and has['experiment'] and 'plant_simulator' in include and not dwell
    gate = len(schedule.commands) if gated else 0
    controller_params = {
        'controller': controller,
        'rate_hz': float(rate_hz),
        'start_after_commands': gate,
        'start_voltage_readers': (int('plant_simulator' in include) + rec) if gate else 0,
        **design_parameters(options),
        **extra.get('fine_controller', {}),
    }
    if inner_loop:
        if lockstep:
            raise GraphError(
                'inner_loop needs clock_mode realtime (lockstep runs the graph of separate '
                'processes)'
            )
        sim_params.update(
            {
                'inner_loop': True,
                **inner_loop_controller_parameters(controller_params),
                'inner_loop_fifo_priority': int(fifo_priority),
            }
        )
        include = tuple(n for n in include if n not in ('kinematics', 'fine_controller'))
    specs = [
        NodeSpec(
            'plant_simulator',
            'micro_platform_sim.plant_simulator',
            {**sim_params, **extra.get('plant_simulator', {})},
            [config_file('plant_simulator.yaml')],
            use_sim_time=False,
            lifecycle=True,
        ),
        NodeSpec(
            'kinematics',
            'micro_platform_control.nodes.kinematics',
            {
                # moves: the coordinator reads pose too (settling, the pose/encoder check)
                'start_pose_readers': (int(has['fine_controller'] or dwell) + rec + int(moves))
                if lockstep
                else 0,
                **extra.get('kinematics', {}),
            },
            [],
            use_sim_time=lockstep,
        ),
        NodeSpec(
            'fine_controller',
            'micro_platform_control.nodes.fine_controller',
            controller_params,
            [config_file('fine_controller.yaml')],
            use_sim_time=lockstep,
            lifecycle=True,
        ),
        NodeSpec(
            'experiment',
            'micro_platform_sim.experiment',
            {
                'experiment': experiment,
                'experiment_file': experiment_file,
                'wait_for_nodes': readers or [''],
                **extra.get('experiment', {}),
            },
            [config_file('experiment.yaml')],
            use_sim_time=lockstep,
        ),
    ]
    if moves:
        from micro_platform_control.dual_stage_sim import GRAPH_MOVES

        specs.append(
            NodeSpec(
                'coordinator',
                'micro_platform_control.nodes.coordinator',
                {
                    'rate_hz': float(rate_hz),
                    'schedule_moves': GRAPH_MOVES,
                    'schedule_seed': int(seed),
                    **extra.get('coordinator', {}),
                },
                [],
                use_sim_time=lockstep,
            )
        )
        extra.setdefault('recorder', {}).setdefault(
            'topics',
            [
                'pose_cmd',
                'pose',
                'scales',
                'fine/voltage_cmd',
                '/diagnostics',
                'move_cmd',
                'coarse/state',
                'coarse/position_cmd',
            ],
        )
    if rec:
        if out is None:
            raise GraphError('the recorder needs an output directory (out=)')
        run_meta = {
            'controller': controller,
            'loop_rate_hz': float(rate_hz),
            'clock_mode': clock_mode,
            'experiment': experiment_file or experiment,
            'seed': int(seed),
            'params': json.dumps({k: v for k, v in extra.items()}, sort_keys=True),
            'gains': json.dumps(options, sort_keys=True),
        }
        specs.append(
            NodeSpec(
                'recorder',
                'micro_platform_control.nodes.recorder',
                {
                    'out': str(out),
                    **{f'{RUN_PREFIX}{k}': v for k, v in run_meta.items()},
                    **extra.get('recorder', {}),
                },
                [],
                use_sim_time=lockstep,
            )
        )
    return [s for s in specs if s.name in include]
