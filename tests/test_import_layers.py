"""The package layers of docs/architecture.md, checked on the source: no module imports upward.

Layers, bottom up (an arrow is "may import"):

    micro_platform_interfaces  <-  micro_platform_control (core)  <-  control's nodes
                                   ^            ^                      ^
                      micro_platform_sim   micro_platform_hw   <-  micro_platform_bringup  <-  control's CLI

* the core of micro_platform_control (everything but ``nodes/`` and ``cli/``) is ROS-free: no
  rclpy, no message package, no launch, and none of the other project packages;
* control's nodes import the core and ROS, never sim, hw or bringup;
* control's CLI may import bringup (which starts graphs), never sim or hw directly;
* sim and hw import control (and ROS), never each other nor bringup;
* bringup may import everything.

Every ``import`` / ``from ... import`` statement counts, also those inside functions (deferred
imports are still dependencies); the source is parsed with :mod:`ast`, nothing is imported.
"""  # noqa: E501

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
PROJECT = (
    'micro_platform_control',
    'micro_platform_sim',
    'micro_platform_hw',
    'micro_platform_bringup',
    'micro_platform_interfaces',
)
#: Top-level modules that mean "this needs ROS" (the core must not import them).
ROS_MODULES = (
    'rclpy',
    'rcl_interfaces',
    'builtin_interfaces',
    'rosgraph_msgs',
    'std_msgs',
    'std_srvs',
    'geometry_msgs',
    'sensor_msgs',
    'diagnostic_msgs',
    'lifecycle_msgs',
    'launch',
    'launch_ros',
    'ament_index_python',
    'micro_platform_interfaces',
    'rosidl_runtime_py',
)


def imported_modules(path: Path, *, package_root: Path) -> set[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved inside its
    package)."""
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    here = path.relative_to(package_root).with_suffix('').parts  # e.g. (pkg, 'nodes', 'recorder')
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level]
                out.add('.'.join(base + ((node.module,) if node.module else ())))
            elif node.module:
                out.add(node.module)
    return out


def layer_of(module: str) -> str:
    """The layer a module of the project belongs to (see module docstring)."""
    parts = module.split('.')
    if parts[0] == 'micro_platform_control' and len(parts) > 1 and parts[1] in ('nodes', 'cli'):
        return f'control.{parts[1]}'
    return {'micro_platform_control': 'control.core'}.get(
        parts[0], parts[0].removeprefix('micro_platform_')
    )


#: layer -> project layers it must not import.
FORBIDDEN = {
    'control.core': {'control.nodes', 'control.cli', 'sim', 'hw', 'bringup'},
    'control.nodes': {'control.cli', 'sim', 'hw', 'bringup'},
    'control.cli': {'control.nodes', 'sim', 'hw'},
    'sim': {'control.cli', 'hw', 'bringup'},
    'hw': {'control.cli', 'sim', 'bringup'},
    'bringup': {'control.cli'},
}


def violations(files: dict[str, list[Path]], *, src: Path = SRC) -> list[str]:
    """``file: imports X (layer A must not import layer B)`` for every upward import; ROS in the
    core too."""
    found = []
    for package, paths in files.items():
        for path in paths:
            module = '.'.join(path.relative_to(src / package).with_suffix('').parts)
            layer = layer_of(module)
            for imported in sorted(imported_modules(path, package_root=src / package)):
                top = imported.split('.')[0]
                if top in PROJECT and top != 'micro_platform_interfaces':
                    target = layer_of(imported)
                    if target in FORBIDDEN.get(layer, set()):
                        found.append(
                            f'{path.relative_to(src)}: imports {imported} ({layer} must not '
                            f'import {target})'
                        )
                if layer == 'control.core' and top in ROS_MODULES:
                    found.append(
                        f'{path.relative_to(src)}: imports {imported} (the core is ROS-free)'
                    )
    return found


def _project_files() -> dict[str, list[Path]]:
    return {p: sorted((SRC / p / p).rglob('*.py')) for p in PROJECT[:4]}


def test_no_module_imports_upward() -> None:
    """The whole tree obeys the layers (each violation named with file and import)."""
    files = _project_files()
    assert all(files.values()), 'no sources found'
    assert violations(files) == []


@pytest.mark.parametrize(
    ('package', 'relative', 'line', 'expected'),
    [
        (
            'micro_platform_control',
            'cli/run.py',
            'from micro_platform_sim.experiment import schedule_for',
            'control.cli must not import sim',
        ),
        (
            'micro_platform_hw',
            'hw_run.py',
            '    from micro_platform_sim.graph import sim_graph',
            'hw must not import sim',
        ),
        ('micro_platform_control', 'simulation.py', 'import rclpy', 'the core is ROS-free'),
        (
            'micro_platform_sim',
            'plant_simulator.py',
            'from micro_platform_bringup import graph',
            'sim must not import bringup',
        ),
        (
            'micro_platform_control',
            'analysis/run.py',
            'from ..nodes import recorder',
            'control.core must not import control.nodes',
        ),
    ],
)
def test_an_upward_import_is_caught(
    tmp_path: Path, package: str, relative: str, line: str, expected: str
) -> None:
    """The checker fails on each kind of upward import (a module written into a copy of the layout,
    the import inside a function as deferred imports are)."""
    path = tmp_path / package / package / relative
    path.parent.mkdir(parents=True)
    path.write_text(f'def f():\n    {line.strip()}\n')
    found = violations({package: [path]}, src=tmp_path)
    assert len(found) == 1 and expected in found[0], found
