"""Packaging for micro_platform_bringup (ament_python; also installs with plain pip)."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'micro_platform_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'tests']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.launch.py')),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='micro platform control maintainers',
    maintainer_email='maintainers@micro-platform.example.org',
    description='Bring-up of the micro positioning platform: the graph launcher used without '
    'ros2, launch files '
    'for the simulator and the hardware, parameter files, and the hardware run.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'hw_run = micro_platform_bringup.hw_run:main',
        ],
    },
)
