"""Packaging for micro_platform_control (ament_python; also installs with plain pip)."""


from setuptools import find_packages, setup

package_name = 'micro_platform_control'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'tests']),
    package_data={package_name: ['data/*', 'data/**/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='micro platform control maintainers',
    maintainer_email='maintainers@micro-platform.example.org',
    description='ROS-free model, kinematics, synthesis, discrete control, simulation, metrics and bag analysis for the dual-stage 3-DOF micro parallel positioning platform, plus the fine_controller, kinematics and recorder nodes and the micro-platform command line.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'micro-platform = micro_platform_control.cli:main',
            'fine_controller = micro_platform_control.nodes.fine_controller:main',
            'kinematics = micro_platform_control.nodes.kinematics:main',
            'recorder = micro_platform_control.nodes.recorder:main',
        ],
    },
)
