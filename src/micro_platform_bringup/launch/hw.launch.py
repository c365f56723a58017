"""The graph on the hardware: hardware_bridge in the simulator's place (ROS 2 Jazzy install).

    ros2 launch micro_platform_bringup hw.launch.py device:=udp://192.168.1.50:47000 ros2 launch
    micro_platform_bringup hw.launch.py device:=serial:///dev/ttyACM0?baudrate=2000000 \\
        controller:=h2 experiment:=steps out:=bags/hw_h2
    ros2 launch micro_platform_bringup hw.launch.py --show-args ros2 launch micro_platform_bringup
    hw.launch.py link_key_file:=~/.config/micro_platform/link.key \\
        keystore:=~/.config/micro_platform/keystore          # DDS security on (docs/security.md)

By default (``inner_loop:=true``) the fine loop runs in the bridge's inner loop
(docs/architecture.md, "Real time"): scales -> pose -> law -> DAC in one process beside the I/O,
the fine_controller node built inside the bridge's process (its ``controller`` parameter switches
the law), pose and voltages published as telemetry. With ``inner_loop:=false``, the graph of
separate nodes below (DDS in the loop):

Nodes (namespace /platform, node name = executable name): hardware_bridge
(config/hardware_bridge.yaml, ``device_address`` from ``device:=``), kinematics, fine_controller
(config/fine_controller.yaml, the file ``micro-platform run`` and sim.launch.py use), and
optionally experiment (``experiment:=steps|simultaneous``; default none: send steps by hand on
/platform/pose_cmd) and recorder (``out:=DIR``). Everything runs on the wall clock. fine_controller
is a lifecycle node, configured and activated by the launch (a failed configure ends the launch
with exit 1); the bridge follows ``autostart:=``. The launch ends when the experiment has finished,
and shuts everything down (the bridge ramps to its safe voltage) when any node exits. Without
``ros2``: ``micro-platform run --hardware udp://HOST:PORT``.

The laws' design options (the fine_controller's ``design.*``) are one launch argument each
(``design.tau_c_s:=0.002``); ``params_file:=FILE`` lays a ROS parameter file over the installed
ones (any node's section; the fine_controller's reaches the one in the bridge's process too).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

NAMESPACE = '/platform'

#: Launch arguments: name -> (default, description shown by ``--show-args``).
ARGUMENTS = {
    'device': (
        'udp://127.0.0.1:47000',
        'device address: udp://HOST:PORT or serial:///dev/ttyACM0?baudrate=2000000 '
        '(link driver), or a DAQ name such as Dev1 with driver:=nidaqmx',
    ),
    'driver': ('link', 'device driver: link (the project protocol over UDP or serial) or nidaqmx'),
    'controller': (
        'hinf_d1',
        'control law of fine_controller: hinf_d1, h2_d1, pid_d1, fast, robust (designed for '
        'one sample of delay: real time), pid, h2, hinf (the paper, zero delay), h2_mimo, '
        'hinf_mimo',
    ),
    'experiment': ('none', 'none (send pose_cmd by hand), steps or simultaneous'),
    'inner_loop': (
        'true',
        'true: the fine loop runs in the bridge\'s inner loop beside the I/O (real time, no DDS '
        'in the loop; fine_controller built in the bridge process); false: separate kinematics '
        'and fine_controller nodes over DDS (3-6 samples of delay at 1 kHz, no real-time law)',
    ),
    'fifo_priority': (
        '50',
        'inner loop: SCHED_FIFO priority of the loop process (0: normal scheduling)',
    ),
    'out': ('', 'bag directory the recorder creates (must not exist); empty: no recorder'),
    'autostart': (
        'true',
        'configure and activate the bridge at start (false: use ros2 lifecycle set)',
    ),
    'link_key_file': (
        '',
        'pre-shared key file of the device link (mode 0600; the device holds the same key); '
        'make one with: python3 -m micro_platform_hw.link_crypto new-key PATH',
    ),
    'keystore': (
        '',
        'SROS2 keystore (python3 -m micro_platform_hw.dds_security create-keystore DIR): '
        'DDS security on, one enclave per node; empty: security off and discovery kept on this '
        'machine',
    ),
}


def _arguments():
    """ARGUMENTS, then ``params_file`` and one ``design.KEY`` per design option (generated from the
    fine controller's parameter table)."""
    from micro_platform_bringup.launch_arguments import OVERRIDE_ARGUMENTS

    return {**ARGUMENTS, **OVERRIDE_ARGUMENTS}


def _config(name):
    return os.path.join(get_package_share_directory('micro_platform_bringup'), 'config', name)


def _nodes(context, *args, **kwargs):
    from micro_platform_bringup.graph import design_for_clock
    from micro_platform_bringup.launch_actions import BringUp, RunEnd
    from micro_platform_bringup.launch_arguments import launch_overrides
    from micro_platform_control.control.design_options import design_parameters

    value = {name: LaunchConfiguration(name).perform(context) for name in _arguments()}
    design, overlay = launch_overrides(value)
    controller = {
        'controller': value['controller'],
        **design_parameters(design_for_clock(design, clock_mode='realtime')),
        **overlay.get('fine_controller', {}),
    }
    inner_loop = value['inner_loop'].lower() == 'true'
    loop_params = {}
    if inner_loop:
        from micro_platform_bringup.realtime_graph import INNER_LOOP_BRIDGE_PARAMS
        from micro_platform_control.params.tables import inner_loop_controller_parameters

        loop_params = {
            **INNER_LOOP_BRIDGE_PARAMS,
            'inner_loop_fifo_priority': int(value['fifo_priority']),
            **inner_loop_controller_parameters(controller),
        }
    nodes = {
        'hardware_bridge': Node(
            package='micro_platform_hw',
            executable='hardware_bridge',
            name='hardware_bridge',
            namespace=NAMESPACE,
            ros_arguments=_enclave('hardware_bridge', value),
            parameters=[
                _config('hardware_bridge.yaml'),
                {
                    'device_address': value['device'],
                    'driver': value['driver'],
                    'link_key_file': os.path.expanduser(value['link_key_file']),
                    **loop_params,
                    'autostart': value['autostart'].lower() == 'true',
                    **overlay.get('hardware_bridge', {}),
                },
            ],
            output='screen',
        ),
        'kinematics': Node(
            package='micro_platform_control',
            executable='kinematics',
            name='kinematics',
            namespace=NAMESPACE,
            ros_arguments=_enclave('kinematics', value),
            parameters=[_config('kinematics.yaml'), overlay.get('kinematics', {})],
            output='screen',
        ),
        'fine_controller': LifecycleNode(
            package='micro_platform_control',
            executable='fine_controller',
            name='fine_controller',
            namespace=NAMESPACE,
            ros_arguments=_enclave('fine_controller', value),
            parameters=[_config('fine_controller.yaml'), controller],
            output='screen',
        ),
    }
    if (
        inner_loop
    ):  # the loop computes the pose; the fine_controller node lives in the bridge's process
        del nodes['kinematics'], nodes['fine_controller']
    readers = ['fine_controller']
    if value['out']:
        nodes['recorder'] = Node(
            package='micro_platform_control',
            executable='recorder',
            name='recorder',
            namespace=NAMESPACE,
            ros_arguments=_enclave('recorder', value),
            parameters=[
                _config('recorder.yaml'),
                {'out': value['out'], **overlay.get('recorder', {})},
            ],
            output='screen',
        )
        readers.append('recorder')
    if value['experiment'] != 'none':
        nodes['experiment'] = Node(
            package='micro_platform_sim',
            executable='experiment',
            name='experiment',
            namespace=NAMESPACE,
            ros_arguments=_enclave('experiment', value),
            parameters=[
                _config('experiment.yaml'),
                {
                    'experiment': value['experiment'],
                    'wait_for_nodes': readers,
                    **overlay.get('experiment', {}),
                },
            ],
            output='screen',
        )
    run_end = RunEnd(
        ['experiment'] if 'experiment' in nodes else []
    )  # without one, it runs until stopped
    actions = _security(value['keystore'], nodes) + list(nodes.values())
    actions += [run_end.on_exit_of(node, name) for name, node in nodes.items()]
    if not inner_loop:
        actions += BringUp().manage(
            nodes['fine_controller'], 'fine_controller'
        )  # lifecycle: configure, activate
    else:  # the inner loop's telemetry over UDP (REALTIME_GRAPH_ENV says why)
        from micro_platform_bringup.realtime_graph import REALTIME_GRAPH_ENV

        actions = [SetEnvironmentVariable(k, v) for k, v in REALTIME_GRAPH_ENV.items()] + actions
    return actions


def _enclave(name, value):
    """``--enclave /platform/<name>`` when DDS security is on."""
    if not value['keystore']:
        return []
    from micro_platform_hw.dds_security import enclave_args

    return enclave_args(name, namespace=NAMESPACE)


def _security(keystore, nodes):
    """DDS security: the ROS_SECURITY_* variables and each node's enclave; without a keystore,
    discovery on localhost only, so that no node of another machine joins a graph that drives the
    hardware."""
    if not keystore:
        return [SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')]
    from micro_platform_hw.dds_security import security_env

    return [
        SetEnvironmentVariable(k, v) for k, v in security_env(os.path.expanduser(keystore)).items()
    ]


def generate_launch_description():
    """The launch arguments and the graph (module docstring)."""
    return LaunchDescription(
        [
            DeclareLaunchArgument(name, default_value=default, description=text)
            for name, (default, text) in _arguments().items()
        ]
        + [OpaqueFunction(function=_nodes)]
    )
