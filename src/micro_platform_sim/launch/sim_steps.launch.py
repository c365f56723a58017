"""Simulator graph for a real ROS 2 Jazzy install (the pip-only equivalent is ``micro-platform run``).

    ros2 launch micro_platform_sim sim_steps.launch.py controller:=hinf
    ros2 launch micro_platform_sim sim_steps.launch.py controller:=pid clock_mode:=realtime out:=bags/pid_rt

The nodes and their parameters come from ``micro_platform_sim.graph.sim_graph`` (the same function
``micro-platform run`` uses), so both start the same graph with the same ``config/*.yaml`` files.
Arguments: controller (pid | h2 | hinf), clock_mode (lockstep | realtime), experiment (steps | simultaneous),
experiment_file (YAML schedule), rate_hz, out (bag directory; empty: no recorder).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE_OF = {
    'plant_simulator': 'micro_platform_sim',
    'experiment': 'micro_platform_sim',
    'kinematics': 'micro_platform_control',
    'fine_controller': 'micro_platform_control',
    'recorder': 'micro_platform_control',
}

ARGUMENTS = {
    'controller': ('hinf', 'control law: pid | h2 | hinf'),
    'clock_mode': ('lockstep', 'simulator clock: lockstep (publishes /clock) | realtime'),
    'experiment': ('steps', 'steps | simultaneous'),
    'experiment_file': ('', 'YAML step schedule (overrides experiment)'),
    'rate_hz': ('1000.0', 'loop rate (Hz)'),
    'out': ('', 'bag directory for the recorder (empty: do not record)'),
}


def _nodes(context, *args, **kwargs):
    from micro_platform_sim.graph import NAMESPACE, sim_graph

    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    include = ['plant_simulator', 'kinematics', 'fine_controller', 'experiment']
    if value['out']:
        include.append('recorder')
    specs = sim_graph(controller=value['controller'], out=value['out'] or None, clock_mode=value['clock_mode'],
                      experiment=value['experiment'], experiment_file=value['experiment_file'],
                      rate_hz=float(value['rate_hz']), include=tuple(include))
    nodes = []
    for spec in specs:
        params = dict(spec.params)
        if spec.use_sim_time:
            params['use_sim_time'] = True
        nodes.append(Node(package=PACKAGE_OF[spec.name], executable=spec.name, name=spec.name,
                          namespace=NAMESPACE, parameters=[str(f) for f in spec.param_files] + [params],
                          output='screen'))
    return nodes


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
