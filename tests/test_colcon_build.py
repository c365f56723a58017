"""``colcon build`` of ros_ws/ with the venv's colcon: every package is a proper ament package.

Builds into a temporary build/install base (the working tree is not touched). Checks ``colcon
list``'s build types ((ros.ament_python); the interface package (ros.ament_cmake)), that every
console script lands where ``ros2 run`` looks (install/<pkg>/lib/<pkg>/<exe>), that launch/ and
config/ are installed to share/, and that the generated service types import from the install
space.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
PYTHON_PACKAGES = (
    'micro_platform_control',
    'micro_platform_sim',
    'micro_platform_hw',
    'micro_platform_bringup',
)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env['PATH'] = f'{VENV / "bin"}{os.pathsep}{env.get("PATH", "")}'
    # the ROS wheels live in the venv prefix (scripts/setup.d/10_interfaces.sh explains the include
    # fix)
    env['AMENT_PREFIX_PATH'] = str(VENV)
    env['CMAKE_PREFIX_PATH'] = str(VENV)
    return env


def _colcon() -> list[str]:
    exe = VENV / 'bin' / 'colcon'
    if not exe.exists():
        pytest.skip('colcon is not installed in this environment (requirements.txt installs it)')
    return [str(exe)]


def _console_scripts(package: str) -> list[str]:
    text = (ROOT / 'src' / package / 'setup.py').read_text()
    return re.findall(r"'([A-Za-z_][\w-]*) = [\w.]+:main'", text)


def test_colcon_list_shows_ament_packages() -> None:
    """colcon recognises every package with its ROS build type (a bad manifest shows as plain
    (python))."""
    out = subprocess.run(
        _colcon() + ['list', '--base-paths', 'ros_ws/src'],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    kinds = dict(re.findall(r'^(\S+)\s+\S+\s+\((\S+)\)$', out, flags=re.M))
    for pkg in PYTHON_PACKAGES:
        assert kinds.get(pkg) == 'ros.ament_python', out
    assert kinds.get('micro_platform_interfaces') == 'ros.ament_cmake', out


@pytest.mark.slow
def test_colcon_build_installs_executables_share_and_interfaces(tmp_path: Path) -> None:
    """Build the workspace; executables, launch/config files and the service types are
    installed."""
    build, install, log = tmp_path / 'build', tmp_path / 'install', tmp_path / 'log'
    cmd = _colcon() + [
        '--log-base',
        str(log),
        'build',
        '--base-paths',
        'ros_ws/src',
        '--build-base',
        str(build),
        '--install-base',
        str(install),
        '--cmake-args',
        '-DBUILD_TESTING=OFF',
        f'-DPython3_EXECUTABLE={VENV / "bin" / "python"}',
    ]
    proc = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for pkg in PYTHON_PACKAGES:
        for exe in _console_scripts(pkg):
            assert (install / pkg / 'lib' / pkg / exe).is_file(), (
                f'{pkg}/{exe} not where ros2 run looks'
            )
        assert (
            install / pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg
        ).is_file()
    share = install / 'micro_platform_bringup' / 'share' / 'micro_platform_bringup'
    for launch in ('sim.launch.py', 'hw.launch.py'):
        assert (share / 'launch' / launch).is_file()
    for config in (
        'plant_simulator.yaml',
        'fine_controller.yaml',
        'experiment.yaml',
        'hardware_bridge.yaml',
        'kinematics.yaml',
        'recorder.yaml',
    ):
        assert (share / 'config' / config).is_file()
    iface = install / 'micro_platform_interfaces'
    site = next(iface.glob('lib/python3*/site-packages'))
    env = _env()
    env['PYTHONPATH'] = f'{site}{os.pathsep}{env.get("PYTHONPATH", "")}'
    env['LD_LIBRARY_PATH'] = f'{iface / "lib"}{os.pathsep}{env.get("LD_LIBRARY_PATH", "")}'
    env.pop(
        '_ROS_WHEELS_BOOTSTRAP_COMPLETE', None
    )  # let the wheels' bootstrap rebuild the library path
    check = (
        'import micro_platform_interfaces.srv as s, sys; '
        'r = s.Jacobian.Request(); assert len(r.fine) == 3; '
        'print(s.ForwardKinematics.__module__)'
    )
    out = subprocess.run(
        [sys.executable, '-c', check], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    where = 'import micro_platform_interfaces as m; print(m.__file__)'
    assert (
        str(site)
        in subprocess.run(
            [sys.executable, '-c', where], env=env, capture_output=True, text=True
        ).stdout
    )
    # micro-platform on PATH: colcon's setup puts install/<pkg>/bin on PATH, and the command is
    # there
    exe = install / 'micro_platform_control' / 'bin' / 'micro-platform'
    assert exe.is_file() and os.access(exe, os.X_OK)
    # colcon test: each package's own tests, with the package's pytest.ini (never the repository's)
    test = _colcon() + [
        '--log-base',
        str(log),
        'test',
        '--base-paths',
        'ros_ws/src',
        '--build-base',
        str(build),
        '--install-base',
        str(install),
        '--packages-skip',
        'micro_platform_interfaces',
        '--event-handlers',
        'console_direct+',
    ]
    proc = subprocess.run(test, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = subprocess.run(
        _colcon() + ['test-result', '--test-result-base', str(build), '--all'],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    summary = result.stdout.strip().splitlines()[-1]
    assert re.match(r'Summary: [1-9]\d* tests, 0 errors, 0 failures', summary), result.stdout
    for pkg in PYTHON_PACKAGES:
        assert pkg in result.stdout, f'no test results for {pkg}'
