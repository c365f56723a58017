"""Packaging for micro_platform_control (ament_python; also installs with plain pip).

``micro-platform`` on PATH: a pip install (wheel) generates it from the console-script entry point
into the environment's bin/. colcon's install puts console scripts into lib/<package>/ (setup.cfg,
where ``ros2 run`` looks), which is not on PATH, so for every build that is not a wheel the same
command is also installed as ``bin/micro-platform``; colcon's setup.bash puts
``install/micro_platform_control/bin`` on PATH.
"""

import sys

from setuptools import find_packages, setup

package_name = 'micro_platform_control'
# a wheel gets the entry point's own script in bin/; a second file there would collide with it
bin_files = [] if 'bdist_wheel' in sys.argv else [('bin', ['bin/micro-platform'])]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'tests']),
    package_data={package_name: ['data/*', 'data/**/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        *bin_files,
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='micro platform control maintainers',
    maintainer_email='maintainers@micro-platform.example.org',
    description='ROS-free model, kinematics, synthesis, discrete control, simulation, metrics and '
    'bag analysis for '
    'the dual-stage 3-DOF micro parallel positioning platform, plus the fine_controller, '
    'kinematics and '
    'recorder nodes and the micro-platform command line.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'micro-platform = micro_platform_control.cli:main',
            'fine_controller = micro_platform_control.nodes.fine_controller:main',
            'kinematics = micro_platform_control.nodes.kinematics:main',
            'recorder = micro_platform_control.nodes.recorder:main',
            'coordinator = micro_platform_control.nodes.coordinator:main',
        ],
    },
)
