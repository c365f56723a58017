"""Packaging and architecture rules: manifests, console scripts, and a core that never imports
rclpy."""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = [
    'micro_platform_control',
    'micro_platform_sim',
    'micro_platform_hw',
    'micro_platform_bringup',
]
#: subpackages/modules that are allowed to import rclpy (the thin ROS layer)
ROS_LAYER = {
    'micro_platform_control.nodes',
    'micro_platform_sim.plant_simulator',
    'micro_platform_sim.experiment',
    'micro_platform_sim.nodes',
    'micro_platform_hw.hardware_bridge',
    'micro_platform_hw.nodes',
    # the launcher and launch helpers (launch_actions needs the launch package)
    'micro_platform_bringup',
}


def console_scripts(pkg: str) -> list[tuple[str, str]]:
    """(name, 'module:function') pairs declared in a package's setup.py, read from its AST."""
    tree = ast.parse((ROOT / 'src' / pkg / 'setup.py').read_text())
    entries: list[tuple[str, str]] = []
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and ' = ' in node.value
            and ':' in node.value
        ):
            name, target = (part.strip() for part in node.value.split('=', 1))
            entries.append((name, target))
    return entries


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_manifest_is_format_3_ament_python(pkg: str) -> None:
    from catkin_pkg.package import parse_package

    manifest = parse_package(str(ROOT / 'src' / pkg / 'package.xml'))
    assert manifest.package_format == 3
    assert manifest.name == pkg
    assert [e.content for e in manifest.exports if e.tagname == 'build_type'] == ['ament_python']
    # raises on an invalid maintainer e-mail, which would demote it to a plain (python) package
    manifest.validate()
    assert (ROOT / 'src' / pkg / 'resource' / pkg).is_file()
    cfg = (ROOT / 'src' / pkg / 'setup.cfg').read_text()
    assert f'script_dir=$base/lib/{pkg}' in cfg and f'install_scripts=$base/lib/{pkg}' in cfg


def test_spec_executables_are_declared() -> None:
    declared = {pkg: {name for name, _ in console_scripts(pkg)} for pkg in PACKAGES}
    assert {'fine_controller', 'kinematics', 'recorder', 'micro-platform'} <= declared[
        'micro_platform_control'
    ]
    assert {'plant_simulator', 'experiment'} <= declared['micro_platform_sim']
    assert {'hardware_bridge', 'device_emulator'} <= declared['micro_platform_hw']
    assert {'hw_run'} <= declared['micro_platform_bringup']


@pytest.mark.parametrize('pkg', PACKAGES)
def test_every_console_script_target_exists(pkg: str) -> None:
    import importlib

    for name, target in console_scripts(pkg):
        module_name, func = target.split(':')
        module = importlib.import_module(module_name)
        assert callable(getattr(module, func)), f'{name}: {target} is not callable'


def test_installed_command_line_runs() -> None:
    exe = Path(sys.executable).parent / 'micro-platform'
    assert exe.is_file(), 'scripts/setup.sh must install .venv/bin/micro-platform'
    out = subprocess.run([str(exe), '--help'], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    for command in ('run', 'analyze', 'synth', 'table2', 'replay', 'sysid'):
        assert command in out.stdout


def _core_modules() -> list[str]:
    names = []
    for pkg in PACKAGES:
        base = ROOT / 'src' / pkg
        for info in pkgutil.walk_packages([str(base / pkg)], prefix=f'{pkg}.'):
            if any(info.name == m or info.name.startswith(m + '.') for m in ROS_LAYER):
                continue
            if info.name.endswith('.__main__'):  # runs the command line when imported
                continue
            names.append(info.name)
    return names


def test_core_modules_do_not_import_rclpy() -> None:
    modules = _core_modules()
    assert (
        'micro_platform_control.plant' in modules
        and 'micro_platform_control.kinematics' in modules
    )
    code = (
        'import importlib, sys\n'
        f'for m in {modules!r}:\n'
        '    importlib.import_module(m)\n'
        "bad = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.'))\n"
        'print(bad)\n'
        'sys.exit(1 if bad else 0)\n'
    )
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, f'rclpy imported by the core: {out.stdout} {out.stderr[-2000:]}'
