"""Launch files for a real Jazzy install: valid Python that names existing executables and
parameter files.

``launch``/``launch_ros`` are not on PyPI, so the files cannot run here. What can be checked: they
parse, they define ``generate_launch_description``, every (package, executable) they start is a
console script of that package, every ``config/*.yaml`` they load exists (and is a well-formed ROS
parameter file for the right node), and the simulator launch builds its nodes from the same
``sim_graph`` as ``micro-platform run``.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
import yaml

from micro_platform_bringup.graph import NAMESPACE, sim_graph

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / 'src'
LAUNCH_FILES = [
    SRC / 'micro_platform_bringup' / 'launch' / 'sim.launch.py',
    SRC / 'micro_platform_bringup' / 'launch' / 'hw.launch.py',
]


def _console_scripts(package: str) -> set[str]:
    text = (SRC / package / 'setup.py').read_text()
    return set(re.findall(r"'([A-Za-z_][\w-]*) = [\w.]+:main'", text))


def _constant_kwargs(tree: ast.AST, func_name: str) -> list[dict[str, object]]:
    calls = []
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Call)
            and getattr(node.func, 'id', getattr(node.func, 'attr', None)) == func_name
        ):
            calls.append(
                {k.arg: k.value.value for k in node.keywords if isinstance(k.value, ast.Constant)}
            )
    return calls


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_parses_and_defines_the_entry_point(path: Path) -> None:
    """Valid Python 3 with a top-level generate_launch_description(); installed by setup.py's
    glob."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in names
    assert path.name.endswith(
        '.launch.py'
    )  # setup.py installs launch/*.launch.py; ros2 launch needs the suffix
    compile(path.read_text(), str(path), 'exec')


def test_hw_launch_starts_existing_executables_with_existing_configs() -> None:
    """Every Node(package=, executable=) is a console script; every _config(pkg, name) file
    exists."""
    path = LAUNCH_FILES[1]
    tree = ast.parse(path.read_text())
    nodes = _constant_kwargs(tree, 'Node') + _constant_kwargs(tree, 'LifecycleNode')
    started = {(n['package'], n['executable']) for n in nodes}
    assert started == {
        ('micro_platform_hw', 'hardware_bridge'),
        ('micro_platform_control', 'kinematics'),
        ('micro_platform_control', 'fine_controller'),
        ('micro_platform_sim', 'experiment'),
        ('micro_platform_control', 'recorder'),
    }
    for package, exe in started:
        assert exe in _console_scripts(package), (package, exe)
    for n in nodes:
        assert n['name'] == n['executable'] and n.get('namespace', NAMESPACE) == NAMESPACE
    configs = [
        c.args[0].value
        for c in ast.walk(tree)
        if isinstance(c, ast.Call) and getattr(c.func, 'id', None) == '_config'
    ]
    assert configs
    for name in configs:
        f = SRC / 'micro_platform_bringup' / 'config' / name
        assert f.is_file(), f
        data = yaml.safe_load(f.read_text())
        node = name.removesuffix('.yaml')
        assert (
            list(data) == [f'{NAMESPACE}/{node}']
            and 'ros__parameters' in data[f'{NAMESPACE}/{node}']
        )


def test_sim_launch_uses_the_run_graph_and_existing_executables() -> None:
    """sim.launch.py maps every node of sim_graph() to a console script of the right package."""
    tree = ast.parse(LAUNCH_FILES[0].read_text())
    package_of = next(
        ast.literal_eval(n.value)
        for n in tree.body
        if isinstance(n, ast.Assign) and getattr(n.targets[0], 'id', '') == 'PACKAGE_OF'
    )
    specs = sim_graph(out='/tmp/unused-bag')
    assert {s.name for s in specs} == set(package_of)
    for spec in specs:
        assert spec.name in _console_scripts(package_of[spec.name]), spec.name
        assert spec.module.startswith(package_of[spec.name] + '.')
        for f in spec.param_files:
            data = yaml.safe_load(Path(f).read_text())
            assert list(data) == [f'{NAMESPACE}/{spec.name}'], f
    assert 'sim_graph' in LAUNCH_FILES[0].read_text()


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_arguments_are_documented_and_every_node_ends_the_launch(path: Path) -> None:
    """Every launch argument has a description (``--show-args``); every node started gets an
    OnProcessExit handler that emits Shutdown (shared helper), so the launch ends with the run or
    when a node dies."""
    tree = ast.parse(path.read_text())
    arguments = next(
        ast.literal_eval(n.value)
        for n in tree.body
        if isinstance(n, ast.Assign) and getattr(n.targets[0], 'id', '') == 'ARGUMENTS'
    )
    assert arguments
    for name, (default, text) in arguments.items():
        assert isinstance(default, str) and len(text) > 15, name
    text = path.read_text()
    assert 'run_end.on_exit_of(node,' in text
    assert 'DeclareLaunchArgument(name, default_value=default, description=text)' in text
    helper = (
        SRC / 'micro_platform_bringup' / 'micro_platform_bringup' / 'launch_actions.py'
    ).read_text()
    assert 'OnProcessExit' in helper and 'Shutdown(' in helper


def test_hw_launch_has_a_device_argument() -> None:
    """hw.launch.py device:= sets the bridge's device_address."""
    text = LAUNCH_FILES[1].read_text()
    assert "'device':" in text and "'device_address': value['device']" in text


def test_hw_launch_security_wiring() -> None:
    """hw.launch.py: link_key_file:= reaches the bridge; keystore:= turns DDS security on
    (ROS_SECURITY_* and one enclave per node); without it, discovery stays on localhost."""
    path = SRC / 'micro_platform_bringup' / 'launch' / 'hw.launch.py'
    text = path.read_text()
    tree = ast.parse(text)
    args = next(
        n
        for n in ast.walk(tree)
        if isinstance(n, ast.Assign) and getattr(n.targets[0], 'id', '') == 'ARGUMENTS'
    )
    names = {k.value for k in args.value.keys}  # type: ignore[attr-defined]
    assert {'link_key_file', 'keystore'} <= names
    assert "'link_key_file': os.path.expanduser(value['link_key_file'])" in text
    assert "SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')" in text
    nodes = [
        n
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and getattr(n.func, 'id', '') in ('Node', 'LifecycleNode')
    ]
    assert nodes and all(any(k.arg == 'ros_arguments' for k in n.keywords) for n in nodes)
    from micro_platform_hw.dds_security import NODE_ACCESS, enclave_args, security_env

    for n in nodes:
        name = next(k.value.value for k in n.keywords if k.arg == 'name')
        assert name in NODE_ACCESS, name  # every launched node has its enclave
        assert enclave_args(name) == ['--enclave', f'/platform/{name}']
    assert set(security_env('/ks')) == {
        'ROS_SECURITY_KEYSTORE',
        'ROS_SECURITY_ENABLE',
        'ROS_SECURITY_STRATEGY',
    }
