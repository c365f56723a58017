"""The simulator graph on a ROS 2 Jazzy install (without ``ros2``: ``micro-platform run``, the same
graph).

    ros2 launch micro_platform_bringup sim.launch.py controller:=hinf out:=bags/hinf
    ros2 launch micro_platform_bringup sim.launch.py controller:=hinf_d1 clock_mode:=realtime \\
        out:=bags/hinf_rt
    ros2 launch micro_platform_bringup sim.launch.py controller:=pid design.tau_c_s:=0.002 \\
        out:=bags/pid_slow
    ros2 launch micro_platform_bringup sim.launch.py params_file:=my_params.yaml out:=bags/mine
    ros2 launch micro_platform_bringup sim.launch.py --show-args

The nodes and their parameters come from ``micro_platform_bringup.graph.sim_graph``, the function
``micro-platform run`` uses, so both start the same graph with the same ``config/*.yaml`` files and
the same laws. The launch ends by itself: when the experiment and the simulator have finished the
schedule (exit 0), or when any other node exits or one of them fails (a refused control law, a
crash: every node is stopped, exit 1). ``out:=`` empty runs without a recorder. fine_controller and
plant_simulator are lifecycle nodes: the launch configures each once its process has started and
activates both once both report ``inactive`` (``ros2 lifecycle get /platform/fine_controller``
shows ``active``); a failed configure (e.g. a law unstable at ``rate_hz``) ends the launch with
exit 1. With ``clock_mode:=realtime`` the fine loop runs in the simulator's inner loop (one process
beside the plant, ``fifo_priority:=``), as ``micro-platform run --clock realtime`` runs it: no
kinematics or fine_controller process; the laws for real time are the delay-designed ones
(``hinf_d1``).

The laws' design options are the fine_controller's ``design.*`` parameters: one launch argument
each (``design.tau_c_s:=0.002``; typed and range-checked by the parameter table), or a
``params_file:=`` with a ``/platform/fine_controller`` section; ``params_file`` may set any node's
parameters (micro_platform_bringup.launch_arguments).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

#: Package of each node's executable (node name = executable name).
PACKAGE_OF = {
    'plant_simulator': 'micro_platform_sim',
    'experiment': 'micro_platform_sim',
    'kinematics': 'micro_platform_control',
    'fine_controller': 'micro_platform_control',
    'recorder': 'micro_platform_control',
}

#: Launch arguments: name -> (default, description shown by ``--show-args``).
ARGUMENTS = {
    'controller': (
        'hinf',
        'control law of fine_controller: pid, h2, hinf (the paper), fast, robust, h2_mimo, '
        'hinf_mimo',
    ),
    'clock_mode': (
        'lockstep',
        'simulator clock: lockstep (the simulator owns time and publishes /clock; '
        'reproducible) or realtime (wall clock at rate_hz, like the hardware: the fine loop '
        'runs in the simulator\'s inner loop, fine_controller in its process)',
    ),
    'fifo_priority': (
        '50',
        'realtime: SCHED_FIFO priority of the inner loop process (0: normal scheduling; '
        'refused without CAP_SYS_NICE or an rtprio limit, and the log says so)',
    ),
    'experiment': (
        'steps',
        "step schedule: steps (the paper's single-axis steps) or simultaneous (all axes)",
    ),
    'experiment_file': (
        '',
        'YAML step schedule (overrides experiment); format in docs/interfaces.md',
    ),
    'rate_hz': ('1000.0', 'loop rate of simulator and controller (Hz)'),
    'seed': ('0', 'noise seed of the simulator'),
    'out': ('', 'bag directory the recorder creates (must not exist); empty: no recorder'),
}


def _arguments():
    """ARGUMENTS, then ``params_file`` and one ``design.KEY`` per design option (generated from the
    fine controller's parameter table)."""
    from micro_platform_bringup.launch_arguments import OVERRIDE_ARGUMENTS

    return {**ARGUMENTS, **OVERRIDE_ARGUMENTS}


def _nodes(context, *args, **kwargs):
    from micro_platform_bringup.graph import NAMESPACE, sim_graph
    from micro_platform_bringup.launch_actions import BringUp, RunEnd
    from micro_platform_bringup.launch_arguments import launch_overrides

    value = {name: LaunchConfiguration(name).perform(context) for name in _arguments()}
    design, overlay = launch_overrides(value)
    include = ['plant_simulator', 'kinematics', 'fine_controller', 'experiment']
    if value['out']:
        include.append('recorder')
    realtime = value['clock_mode'] == 'realtime'
    specs = sim_graph(
        controller=value['controller'],
        out=value['out'] or None,
        clock_mode=value['clock_mode'],
        experiment=value['experiment'],
        experiment_file=value['experiment_file'],
        rate_hz=float(value['rate_hz']),
        seed=int(value['seed']),
        design=design,
        extra_params=overlay,
        include=tuple(include),
        inner_loop=realtime,
        fifo_priority=int(value['fifo_priority']) if realtime else 0,
    )
    # the simulator ends by itself after the schedule's duration (once its last reports are
    # through), the experiment when its clock passes the end: the run is over when both have exited
    run_end = RunEnd(n for n in ('plant_simulator', 'experiment') if n in include)
    bring_up = (
        BringUp()
    )  # configure every lifecycle node, then activate them all (as micro-platform run)
    actions = []
    if realtime:  # the telemetry of the inner loop over UDP (REALTIME_GRAPH_ENV says why)
        from micro_platform_bringup.realtime_graph import REALTIME_GRAPH_ENV

        actions.extend(SetEnvironmentVariable(k, v) for k, v in REALTIME_GRAPH_ENV.items())
    for spec in specs:
        params = dict(spec.params)
        if spec.use_sim_time:
            params['use_sim_time'] = True
        kind = LifecycleNode if spec.lifecycle else Node
        node = kind(
            package=PACKAGE_OF[spec.name],
            executable=spec.name,
            name=spec.name,
            namespace=NAMESPACE,
            parameters=[str(f) for f in spec.param_files] + [params],
            output='screen',
        )
        actions.append(node)
        actions.append(run_end.on_exit_of(node, spec.name))
        if spec.lifecycle:
            actions.extend(bring_up.manage(node, spec.name))
    return actions


def generate_launch_description():
    """The launch arguments and the graph (module docstring)."""
    return LaunchDescription(
        [
            DeclareLaunchArgument(name, default_value=default, description=text)
            for name, (default, text) in _arguments().items()
        ]
        + [OpaqueFunction(function=_nodes)]
    )
