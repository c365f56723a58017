"""The same graph on the hardware: hardware_bridge instead of plant_simulator (real ROS 2 Jazzy install).

    ros2 launch micro_platform_hw hw.launch.py
    ros2 launch micro_platform_hw hw.launch.py controller:=h2 experiment:=steps out:=bags/hw_h2

Nodes (namespace /platform, node name = executable name): hardware_bridge (config/hardware_bridge.yaml of
micro_platform_hw), kinematics, fine_controller (config/fine_controller.yaml of micro_platform_control, the
file micro-platform run and sim_steps.launch.py use), and optionally experiment (experiment:=steps|simultaneous;
default none: send steps by hand on /platform/pose_cmd) and recorder (out:=DIR). Everything runs on the wall
clock (no use_sim_time).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

NAMESPACE = '/platform'

ARGUMENTS = {
    'controller': ('hinf', 'control law: pid | h2 | hinf'),
    'experiment': ('none', 'none | steps | simultaneous'),
    'out': ('', 'bag directory for the recorder (empty: do not record)'),
    'autostart': ('true', 'configure and activate the bridge at start'),
}


def _config(package, name):
    return os.path.join(get_package_share_directory(package), 'config', name)


def _nodes(context, *args, **kwargs):
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    nodes = [
        Node(package='micro_platform_hw', executable='hardware_bridge', name='hardware_bridge', namespace=NAMESPACE,
             parameters=[_config('micro_platform_hw', 'hardware_bridge.yaml'),
                         {'autostart': value['autostart'].lower() == 'true'}], output='screen'),
        Node(package='micro_platform_control', executable='kinematics', name='kinematics', namespace=NAMESPACE,
             parameters=[_config('micro_platform_control', 'kinematics.yaml')], output='screen'),
        Node(package='micro_platform_control', executable='fine_controller', name='fine_controller',
             namespace=NAMESPACE, parameters=[_config('micro_platform_control', 'fine_controller.yaml'),
                                              {'controller': value['controller']}], output='screen'),
    ]
    if value['experiment'] != 'none':
        nodes.append(Node(package='micro_platform_sim', executable='experiment', name='experiment',
                          namespace=NAMESPACE, parameters=[_config('micro_platform_sim', 'experiment.yaml'),
                                                           {'experiment': value['experiment']}], output='screen'))
    if value['out']:
        nodes.append(Node(package='micro_platform_control', executable='recorder', name='recorder',
                          namespace=NAMESPACE, parameters=[_config('micro_platform_control', 'recorder.yaml'),
                                                           {'out': value['out']}], output='screen'))
    return nodes


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
