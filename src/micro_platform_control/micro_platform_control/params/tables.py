"""The parameter table of every node, in one place (ROS-free).

One :class:`~micro_platform_control.params.schema.NodeSchema` per node of the project (control, sim
and hw packages alike: the tables depend only on the core, so the CLI, the docs generator and the
tests see every node without importing rclpy or the other packages). Each node declares exactly its
table (``micro_platform_control.nodes.parameters.declare_parameters``) and validates every set with
:func:`~micro_platform_control.params.schema.validate`; ``micro-platform params --write`` generates
``config/<node>.yaml`` of micro_platform_bringup and the parameter section of docs/interfaces.md
from them.

Rules that need more than the table stay with their node and run after the table's checks: the fine
controller's law must be one it has built and stable at ``rate_hz``; the hardware bridge's
cross-checks (watchdog against the sample period, limits inside the DAC range, ...) are
``micro_platform_hw.config.validate_params``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from micro_platform_control.analysis.sine_dwell import SineDwellPlan
from micro_platform_control.control.defaults import REALTIME_FF_SLEW_V_PER_S
from micro_platform_control.control.design_options import PARAMETER_PREFIX, DesignOptions
from micro_platform_control.experiments import EXPERIMENTS
from micro_platform_control.params.schema import NodeSchema, ParameterSpec

__all__ = [
    'FINE_CONTROLLER',
    'PLANT_SIMULATOR',
    'KINEMATICS',
    'RECORDER',
    'EXPERIMENT',
    'COORDINATOR',
    'HARDWARE_BRIDGE',
    'BRIDGE_DEVICE_PARAMETERS',
    'INNER_LOOP_PARAMETERS',
    'INNER_LOOP_CONTROLLER_PARAMETERS',
    'INNER_LOOP_CONTROLLER_PREFIX',
    'inner_loop_controller_parameters',
    'DEFAULT_TOPICS',
    'TABLES',
    'table',
    'SINE_DWELL_PREFIX',
    'RUN_PREFIX',
]

P = ParameterSpec
#: Largest loop rate any node accepts (Hz).
MAX_RATE_HZ = 20000.0
_INT_MAX = 2**62

# -- fine_controller ------------------------------------------------------------------------------
_D = DesignOptions()
_DESIGN = (
    P(
        f'{PARAMETER_PREFIX}tau_c_s',
        'float',
        _D.tau_c_s,
        'SIMC closed-loop time constant of the PID',
        's',
        range=(1e-5, 1.0),
    ),
    P(
        f'{PARAMETER_PREFIX}derivative_filter_n',
        'float',
        _D.derivative_filter_n,
        'PID derivative filter ratio N = tau_D / tau_F',
        range=(1.0, 1000.0),
    ),
    P(
        f'{PARAMETER_PREFIX}integral_rule',
        'str',
        _D.integral_rule,
        'PID integral time: tau1 (the paper) or simc',
        choices=('tau1', 'simc'),
    ),
    P(
        f'{PARAMETER_PREFIX}tracking_time_s',
        'float',
        _D.tracking_time_s,
        'anti-windup back-calculation time constant of every law',
        's',
        range=(1e-6, 10.0),
    ),
    P(
        f'{PARAMETER_PREFIX}hinf_gamma_factor',
        'float',
        _D.hinf_gamma_factor,
        'H-infinity law: gamma = factor x optimal gamma',
        range=(1.0, 10.0),
    ),
    P(
        f'{PARAMETER_PREFIX}ff_delay_samples',
        'int',
        _D.ff_delay_samples,
        'computation delay the feedforward laws are designed for (0 lockstep, 1 real time)',
        'samples',
        range=(0, 10),
    ),
    P(
        f'{PARAMETER_PREFIX}ff_substeps',
        'int',
        _D.ff_substeps,
        'feedforward inverse-model integration sub-steps per sample',
        range=(1, 64),
    ),
    P(
        f'{PARAMETER_PREFIX}ff_voltage_budget',
        'float',
        _D.ff_voltage_budget,
        'largest feedforward voltage about the bias',
        'V',
        range=(0.0, 10.0),
    ),
    P(
        f'{PARAMETER_PREFIX}ff_slew_v_per_s',
        'float',
        _D.ff_slew_v_per_s,
        "largest rate of the fast law's step feedforward per leg, 0: unlimited (real time: 900, "
        "inside the bridge's slew limit)",
        'V/s',
        range=(0.0, 1e6),
    ),
    P(
        f'{PARAMETER_PREFIX}robust_rise_time_s',
        'float',
        _D.robust_rise_time_s,
        'robust law at 10 kHz: duration of the minimum-jerk reference',
        's',
        range=(1e-4, 1.0),
    ),
    P(
        f'{PARAMETER_PREFIX}robust_pidf',
        'float[]',
        _D.robust_pidf,
        'robust law at 10 kHz: parallel PIDF gains kp (V/unit), ki (V/(unit s)), kd (V s/unit), '
        'tf (s)',
        length=4,
        range=(0.0, 1e9),
    ),
)


def _voltage_limits(values: Mapping[str, Any]) -> str:
    vmin, vmax, vbias = values['voltage_min'], values['voltage_max'], values['voltage_bias']
    if not (vmin < vmax and vmin <= vbias <= vmax):
        return (
            'need voltage_min < voltage_max with voltage_bias between them, got '
            f'voltage_min={vmin}, '
            f'voltage_bias={vbias}, voltage_max={vmax}'
        )
    return ''


FINE_CONTROLLER = NodeSchema(
    'fine_controller',
    'the fine-stage control law, one voltage command per pose sample',
    (
        P(
            'controller',
            'str',
            'hinf',
            'active law: pid, h2, hinf (the paper), fast, robust (10 kHz and 1 kHz), h2_mimo, '
            'hinf_mimo, or <law>_tuned from gains_file; switched bumplessly; a law unstable at '
            'rate_hz is refused',
            read_only=False,
            dynamic=True,
        ),
        P(
            'rate_hz',
            'float',
            1000.0,
            'loop rate the laws are discretised for',
            'Hz',
            range=(1.0, MAX_RATE_HZ),
        ),
        P('voltage_min', 'float', 0.0, 'lowest amplifier command', 'V', range=(0.0, 10.0)),
        P('voltage_max', 'float', 10.0, 'highest amplifier command', 'V', range=(0.0, 10.0)),
        P(
            'voltage_bias',
            'float',
            5.0,
            'operating-point voltage of every leg',
            'V',
            range=(0.0, 10.0),
        ),
        P(
            'stale_timeout_s',
            'float',
            0.05,
            'no pose sample for this long (steady time): hold the output and report',
            's',
            range=(0.001, 10.0),
            read_only=False,
            dynamic=True,
        ),
        P('diagnostics_period_s', 'float', 1.0, 'period of /diagnostics', 's', range=(0.05, 60.0)),
        P(
            'start_after_commands',
            'int',
            0,
            'start gate: answer pose samples only once this many pose_cmd arrived '
            '(the launcher sets the schedule length in lockstep); 0 = at once',
            range=(0, 100000),
        ),
        P(
            'start_voltage_readers',
            'int',
            0,
            'start gate: the first answer waits until this many readers matched '
            'the voltage publisher',
            range=(0, 100),
        ),
        P(
            'gains_file',
            'str',
            '',
            'gains file of micro-platform autotune; its laws are added as <law>_tuned',
        ),
    )
    + _DESIGN,
    check=_voltage_limits,
)

# -- inner loop (hosted by the plant_simulator or the hardware_bridge) ----------------------------
#: Prefix of the in-process fine_controller's parameters on a node that hosts the inner loop.
INNER_LOOP_CONTROLLER_PREFIX = 'fine_controller.'

#: The design options whose default differs in the inner loop, which always runs in real time: the
#: fast law's step feedforward inside the hardware bridge's slew limit (as ``micro-platform run``
#: and the launch files design it for real time), also when the node is started on its own.
INNER_LOOP_CONTROLLER_DEFAULTS: dict[str, Any] = {
    f'{PARAMETER_PREFIX}ff_slew_v_per_s': REALTIME_FF_SLEW_V_PER_S,
}

#: The fine_controller's table under :data:`INNER_LOOP_CONTROLLER_PREFIX` (taken at configure), for
#: the node that builds it in its own process (inner loop), with the real-time defaults of
#: :data:`INNER_LOOP_CONTROLLER_DEFAULTS`.
INNER_LOOP_CONTROLLER_PARAMETERS: tuple[ParameterSpec, ...] = tuple(
    dataclasses.replace(
        spec,
        name=INNER_LOOP_CONTROLLER_PREFIX + spec.name,
        default=INNER_LOOP_CONTROLLER_DEFAULTS.get(spec.name, spec.default),
        description=f'inner loop: the in-process fine_controller\'s {spec.name} '
        f'({spec.description})',
        read_only=True,
        dynamic=False,
    )
    for spec in FINE_CONTROLLER.parameters
)

INNER_LOOP_PARAMETERS: tuple[ParameterSpec, ...] = (
    P(
        'inner_loop',
        'bool',
        False,
        'run the fine loop inside this node\'s sample loop (real time): the '
        'fine_controller is built in this process and hands its laws to the loop',
    ),
    P(
        'inner_loop_fifo_priority',
        'int',
        0,
        'SCHED_FIFO priority of the loop process (0 = normal scheduling)',
        range=(0, 99),
    ),
    P(
        'inner_loop_cpus',
        'int[]',
        (-1,),
        'CPU affinity of the loop process ([-1] = any CPU)',
        range=(-1, 4095),
    ),
    P('inner_loop_lock_memory', 'bool', False, 'mlockall in the loop process'),
    P(
        'inner_loop_max_consecutive_misses',
        'int',
        10,
        'deadline misses in a row that latch the OVERRUN fault',
        range=(1, 1000000),
    ),
    P(
        'inner_loop_max_miss_rate',
        'float',
        0.05,
        'fraction of missed deadlines over the last 1000 samples that latches OVERRUN',
        range=(0.0, 1.0),
    ),
)
INNER_LOOP_PARAMETERS += INNER_LOOP_CONTROLLER_PARAMETERS


def inner_loop_controller_parameters(values: Mapping[str, Any]) -> dict[str, Any]:
    """The fine_controller's parameters ``values`` as the host node's ``fine_controller.*``
    parameters (inner loop)."""
    return {INNER_LOOP_CONTROLLER_PREFIX + name: value for name, value in values.items()}


# -- plant_simulator ------------------------------------------------------------------------------
PLANT_SIMULATOR = NodeSchema(
    'plant_simulator',
    'the simulated fine stage (and coarse axes), with the hardware bridge\'s topics',
    (
        P(
            'clock_mode',
            'str',
            'realtime',
            'realtime (wall clock, like hardware) or lockstep (publishes /clock, one '
            'sample per answer)',
            choices=('realtime', 'lockstep'),
        ),
        P('rate_hz', 'float', 1000.0, 'sample rate', 'Hz', range=(1.0, MAX_RATE_HZ)),
        P(
            'duration_s',
            'float',
            0.0,
            'simulated time after which the node exits; 0 = never',
            's',
            range=(0.0, 1e6),
        ),
        P('voltage_bias', 'float', 5.0, 'operating-point voltage', 'V', range=(0.0, 10.0)),
        P('saturate', 'bool', True, 'clamp inputs to 0..10 V like the amplifier'),
        P('input_delay_samples', 'int', 0, 'transport delay', 'samples', range=(0, 1000)),
        P('hysteresis', 'bool', False, 'Bouc-Wen piezo hysteresis on'),
        P(
            'noise_std',
            'float[]',
            (0.0, 0.0, 0.0),
            'output noise standard deviation of x, y, alpha',
            'm, m, rad',
            length=3,
            range=(0.0, 1.0),
        ),
        P(
            'quantisation',
            'float[]',
            (0.0, 0.0, 0.0),
            'output quantisation step of x, y, alpha (0 = none)',
            'm, m, rad',
            length=3,
            range=(0.0, 1.0),
        ),
        P('seed', 'int', 0, 'noise seed', range=(0, _INT_MAX)),
        P(
            'command_timeout_s',
            'float',
            0.5,
            'steady time without a command before the input is held (lockstep: per sample)',
            's',
            range=(1e-4, 60.0),
        ),
        P(
            'start_timeout_s',
            'float',
            60.0,
            'lockstep: longest wait for the graph',
            's',
            range=(0.1, 3600.0),
        ),
        P(
            'wait_subscribers',
            'str[]',
            ('scales:1',),
            'lockstep: "topic:count" subscribers to wait for',
        ),
        P(
            'wait_publishers',
            'str[]',
            ('fine/voltage_cmd:1',),
            'lockstep: "topic:count" publishers to wait for',
        ),
        P(
            'coarse_axes',
            'bool',
            False,
            'simulate the coarse axes (coarse/state, coarse/position_cmd)',
        ),
        P('coarse_nonideal', 'bool', False, 'coarse backlash and friction on'),
        P(
            'coarse_stall_leg',
            'int',
            0,
            'fault injection: coarse axis 1..3 that stalls (0 = none)',
            range=(0, 3),
        ),
        P(
            'coarse_stall_after_s',
            'float',
            0.0,
            'simulated time of the stall',
            's',
            range=(0.0, 1e6),
        ),
        P(
            'start_resend_s',
            'float',
            0.5,
            'lockstep: re-send sample 0 after this long without its answer',
            's',
            range=(0.01, 60.0),
        ),
    )
    + INNER_LOOP_PARAMETERS,
)

# -- kinematics -----------------------------------------------------------------------------------
KINEMATICS = NodeSchema(
    'kinematics',
    'scales -> pose, and the forward/inverse/Jacobian services',
    (
        P(
            'start_pose_readers',
            'int',
            0,
            'before the first pose, wait until this many readers (controller, '
            'recorder) matched the pose publisher',
            range=(0, 100),
        ),
    ),
)

# -- recorder -------------------------------------------------------------------------------------
#: Topics the recorder writes by default (relative to the namespace, or absolute).
DEFAULT_TOPICS: tuple[str, ...] = (
    'pose_cmd',
    'pose',
    'scales',
    'fine/voltage_cmd',
    '/diagnostics',
    'realtime/timing',
)
#: Prefix of the run description the recorder stores in the bag's ``micro_platform_run`` metadata
#: record.
RUN_PREFIX = 'run.'

RECORDER = NodeSchema(
    'recorder',
    'writes the run to a rosbag2 MCAP bag',
    (
        P('out', 'str', '', 'bag directory to create (required)'),
        P(
            'topics',
            'str[]',
            DEFAULT_TOPICS,
            'topics to record (relative to the namespace or absolute)',
        ),
        P(
            'flush_period_s',
            'float',
            0.5,
            'steady-time period of flushing the chunk in progress',
            's',
            range=(0.01, 60.0),
        ),
        P(
            'max_bag_size_bytes',
            'int',
            0,
            'split into a new .mcap file at this size (0 = no limit)',
            'bytes',
            range=(0, _INT_MAX),
        ),
        P(
            'max_bag_duration_s',
            'float',
            0.0,
            'split into a new .mcap file after this recorded duration (0 = no limit)',
            's',
            range=(0.0, 1e9),
        ),
        P(
            f'{RUN_PREFIX}controller',
            'str',
            '',
            'run metadata: the control law (empty: not recorded)',
        ),
        P(
            f'{RUN_PREFIX}loop_rate_hz',
            'float',
            0.0,
            'run metadata: the loop rate (0: not recorded)',
            'Hz',
            range=(0.0, MAX_RATE_HZ),
        ),
        P(
            f'{RUN_PREFIX}clock_mode',
            'str',
            '',
            'run metadata: lockstep or realtime (empty: not recorded)',
            choices=('', 'lockstep', 'realtime'),
        ),
        P(
            f'{RUN_PREFIX}experiment',
            'str',
            '',
            'run metadata: the experiment or schedule file (empty: not recorded)',
        ),
        P(
            f'{RUN_PREFIX}seed',
            'int',
            -1,
            'run metadata: the noise seed (-1: not recorded)',
            range=(-1, _INT_MAX),
        ),
        P(
            f'{RUN_PREFIX}params',
            'str',
            '',
            'run metadata: the parameter overrides of the run, as the launcher '
            'wrote them (stored verbatim)',
        ),
        P(
            f'{RUN_PREFIX}gains',
            'str',
            '',
            'run metadata: the controller\'s design options (stored verbatim)',
        ),
    ),
)

# -- experiment -----------------------------------------------------------------------------------
#: Prefix of the sine-dwell plan among the experiment's parameters (fields of SineDwellPlan).
SINE_DWELL_PREFIX = 'sine_dwell.'
_S = SineDwellPlan()
EXPERIMENT = NodeSchema(
    'experiment',
    'publishes the step schedule on pose_cmd (or the sine-dwell voltages)',
    (
        P('experiment', 'str', 'steps', 'built-in experiment', choices=EXPERIMENTS),
        P(
            'experiment_file',
            'str',
            '',
            'YAML step schedule (overrides experiment; format in docs/interfaces.md)',
        ),
        P(
            'wait_for_nodes',
            'str[]',
            ('fine_controller',),
            'nodes whose pose_cmd readers must be matched before '
            'the schedule goes out (other listeners do not count)',
        ),
        P(
            f'{SINE_DWELL_PREFIX}frequencies_hz',
            'float[]',
            _S.frequencies_hz,
            'sine_dwell: excitation frequencies',
            'Hz',
            range=(1e-3, 1e4),
        ),
        P(
            f'{SINE_DWELL_PREFIX}amplitude_v',
            'float',
            _S.amplitude_v,
            'sine_dwell: amplitude',
            'V',
            range=(1e-6, 5.0),
        ),
        P(
            f'{SINE_DWELL_PREFIX}bias_v',
            'float',
            _S.bias_v,
            'sine_dwell: operating-point voltage',
            'V',
            range=(0.0, 10.0),
        ),
        P(
            f'{SINE_DWELL_PREFIX}dwell_cycles',
            'int',
            _S.dwell_cycles,
            'sine_dwell: measured cycles per frequency',
            range=(2, 100000),
        ),
        P(
            f'{SINE_DWELL_PREFIX}settle_cycles',
            'int',
            _S.settle_cycles,
            'sine_dwell: cycles before them',
            range=(0, 100000),
        ),
        P(
            f'{SINE_DWELL_PREFIX}rest_s',
            'float',
            _S.rest_s,
            'sine_dwell: rest at bias after each segment',
            's',
            range=(1e-6, 3600.0),
        ),
        P(
            f'{SINE_DWELL_PREFIX}lead_s',
            'float',
            _S.lead_s,
            'sine_dwell: time at bias before the first segment',
            's',
            range=(0.0, 3600.0),
        ),
        P(
            f'{SINE_DWELL_PREFIX}channels',
            'int[]',
            _S.channels,
            'sine_dwell: channels excited in order (0 = V1)',
            choices=(0, 1, 2),
        ),
        P(
            f'{SINE_DWELL_PREFIX}voltage_min',
            'float',
            _S.voltage_min,
            'sine_dwell: amplifier range, low',
            'V',
            range=(0.0, 10.0),
        ),
        P(
            f'{SINE_DWELL_PREFIX}voltage_max',
            'float',
            _S.voltage_max,
            'sine_dwell: amplifier range, high',
            'V',
            range=(0.0, 10.0),
        ),
    ),
)

# -- coordinator ----------------------------------------------------------------------------------
COORDINATOR = NodeSchema(
    'coordinator',
    'dual-stage moves: the move_to action and the coarse set-points',
    (
        P(
            'rate_hz',
            'float',
            1000.0,
            'loop rate of the fine stage the references are made for',
            'Hz',
            range=(1.0, MAX_RATE_HZ),
        ),
        P(
            'coarse_parameters',
            'str',
            '',
            'YAML file of the coarse-axis model and trajectory limits (empty: the '
            'built-in data/coarse_stage.yaml)',
        ),
        P(
            'settle_timeout_s',
            'float',
            2.0,
            'a move that has not settled this long after the coarse stage arrived '
            'ends as not settled',
            's',
            range=(0.01, 3600.0),
        ),
        P(
            'schedule_moves',
            'int',
            0,
            'run this many seeded random moves by itself, then exit (0 = serve move_to only)',
            range=(0, 100000),
        ),
        P('schedule_seed', 'int', 0, 'seed of the move schedule', range=(0, _INT_MAX)),
    ),
)

# -- hardware_bridge ------------------------------------------------------------------------------
#: The device and safety parameters (``micro_platform_hw.config.validate_params`` builds its
#: BridgeConfig).
BRIDGE_DEVICE_PARAMETERS: tuple[ParameterSpec, ...] = (
    P('driver', 'str', 'link', 'device driver', choices=('link', 'nidaqmx'), read_only=False),
    P(
        'device_address',
        'str',
        'udp://127.0.0.1:47000',
        'link: udp://HOST:PORT or serial:///dev/ttyACM0?baudrate=2000000; '
        'nidaqmx: Dev1 or Dev1?ao=ao0:2&ctr=ctr0,ctr1,ctr2',
        read_only=False,
    ),
    P(
        'link_key_file',
        'str',
        '',
        'link: pre-shared key file (mode 0600), the same on the device; make one with '
        'python -m micro_platform_hw.link_crypto new-key PATH',
        read_only=False,
    ),
    P(
        'sample_rate_hz',
        'float',
        1000.0,
        'scales published and set-points sent at this rate',
        'Hz',
        range=(1.0, MAX_RATE_HZ),
        read_only=False,
    ),
    P(
        'voltage_min',
        'float[]',
        (0.0, 0.0, 0.0),
        'per-channel soft lower limit inside dac_range_v',
        'V',
        length=3,
        range=(0.0, 10.0),
        read_only=False,
    ),
    P(
        'voltage_max',
        'float[]',
        (10.0, 10.0, 10.0),
        'per-channel soft upper limit inside dac_range_v (budget '
        'any DC offset of the amplifier here)',
        'V',
        length=3,
        range=(0.0, 10.0),
        read_only=False,
    ),
    P(
        'safe_voltage',
        'float[]',
        (0.0, 0.0, 0.0),
        'parked output when disabled or faulted (0 V: piezo unstressed)',
        'V',
        length=3,
        range=(0.0, 10.0),
        read_only=False,
    ),
    P(
        'slew_rate_v_per_s',
        'float',
        1000.0,
        'largest output rate of change, ramps to safe included',
        'V/s',
        range=(1e-3, 1e7),
        read_only=False,
    ),
    P(
        'watchdog_s',
        'float',
        0.1,
        'no fine/voltage_cmd for this long: ramp to safe and latch',
        's',
        range=(1e-4, 60.0),
        read_only=False,
    ),
    P(
        'max_consecutive_rejects',
        'int',
        10,
        'non-finite or malformed commands in a row that latch a fault',
        range=(1, 1000000),
        read_only=False,
    ),
    P(
        'device_watchdog_ms',
        'int',
        100,
        'the board\'s own watchdog (sent at configure)',
        'ms',
        range=(1, 65535),
        read_only=False,
    ),
    P(
        'reply_timeout_s',
        'float',
        0.1,
        'link watchdog: no valid reply for this long latches a fault',
        's',
        range=(1e-4, 60.0),
        read_only=False,
    ),
    P(
        'stale_s',
        'float',
        0.1,
        'link watchdog: scale latch time not advancing for this long latches a fault',
        's',
        range=(1e-4, 60.0),
        read_only=False,
    ),
    P(
        'max_scale_speed_m_s',
        'float',
        0.2,
        'encoder plausibility: faster jumps latch a fault (0 disables)',
        'm/s',
        range=(0.0, 1e3),
        read_only=False,
    ),
    P(
        'reply_wait_s',
        'float',
        0.0007,
        'per-cycle wait for the reply (late replies are used next cycle)',
        's',
        range=(0.0, 0.1),
        read_only=False,
    ),
    P(
        'scale_resolution_m',
        'float',
        5e-9,
        'metres per count (ST 3088: 20 um period x 4096 interpolation)',
        'm',
        range=(1e-12, 1e-3),
        read_only=False,
    ),
    P(
        'scale_sign',
        'int[]',
        (1, 1, 1),
        'mounting direction of each scale',
        length=3,
        choices=(-1, 1),
        read_only=False,
    ),
    P(
        'dac_range_v',
        'float[]',
        (0.0, 10.0),
        'volts at DAC code 0 and 65535',
        'V',
        length=2,
        range=(-10.0, 10.0),
        read_only=False,
    ),
    P(
        'configure_timeout_s',
        'float',
        2.0,
        'how long configure waits for the device to answer',
        's',
        range=(0.01, 60.0),
        read_only=False,
    ),
    P(
        'diagnostics_rate_hz',
        'float',
        10.0,
        'rate of /diagnostics',
        'Hz',
        range=(0.1, 100.0),
        read_only=False,
    ),
    P(
        'trigger',
        'str',
        'timer',
        'timer (sample at sample_rate_hz: hardware) or command (one exchange per '
        'command: hardware in the loop with a lockstep emulator)',
        choices=('timer', 'command'),
        read_only=False,
    ),
    P(
        'clock_source',
        'str',
        'host',
        'host (stamp = host time of the sample) or device (device latch time, also on /clock)',
        choices=('host', 'device'),
        read_only=False,
    ),
    P(
        'keepalive_period_s',
        'float',
        0.02,
        'command trigger: KEEPALIVE frame when no command for this long',
        's',
        range=(1e-4, 10.0),
        read_only=False,
    ),
    P(
        'start_wait_subscribers',
        'str',
        '',
        'command trigger: first sample once these match, e.g. "scales:2,pose:2"',
        read_only=False,
    ),
    P(
        'start_wait_publishers',
        'str',
        '',
        'command trigger: ... and these, e.g. "fine/voltage_cmd:1,pose:1"',
        read_only=False,
    ),
    P(
        'coarse_axes',
        'bool',
        False,
        'coarse/state and coarse/position_cmd over the link (a device with coarse drives)',
        read_only=False,
    ),
    P(
        'coarse_stale_s',
        'float',
        0.5,
        'a coarse command older than this: axes held at the encoders, velocity 0',
        's',
        range=(1e-3, 60.0),
        read_only=False,
    ),
    P(
        'coarse_parameters',
        'str',
        '',
        'coarse_stage.yaml for travel and drive limits (empty: the packaged one)',
        read_only=False,
    ),
)

HARDWARE_BRIDGE = NodeSchema(
    'hardware_bridge',
    'the device link (lifecycle node); a value set while configured '
    'takes effect at the next configure',
    BRIDGE_DEVICE_PARAMETERS
    + (P('autostart', 'bool', False, 'configure and activate at start (like --autostart)'),)
    + INNER_LOOP_PARAMETERS,
)

#: Every node's table, by node name.
TABLES: dict[str, NodeSchema] = {
    t.node: t
    for t in (
        FINE_CONTROLLER,
        PLANT_SIMULATOR,
        KINEMATICS,
        RECORDER,
        EXPERIMENT,
        COORDINATOR,
        HARDWARE_BRIDGE,
    )
}


def table(node: str) -> NodeSchema:
    """The table of ``node`` (KeyError naming the known nodes)."""
    try:
        return TABLES[node]
    except KeyError:
        raise KeyError(
            f'no parameter table for node {node!r}; known: {", ".join(TABLES)}'
        ) from None
