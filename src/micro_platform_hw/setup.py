"""Packaging for micro_platform_hw (ament_python; also installs with plain pip)."""

from setuptools import find_packages, setup

package_name = 'micro_platform_hw'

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
    description='Hardware bridge node (piezo DAC volts out, linear scale counts in), its drivers '
    'and a device '
    'emulator for the micro positioning platform.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'hardware_bridge = micro_platform_hw.hardware_bridge:main',
            'device_emulator = micro_platform_hw.device_emulator:main',
        ],
    },
)
