"""Package tests of micro_platform_bringup (``colcon test``): parameter files, launch files, the
graph."""

import ast
from pathlib import Path

import yaml

from micro_platform_bringup.graph import NAMESPACE, sim_graph

PACKAGE = Path(__file__).resolve().parents[1]


def test_every_parameter_file_is_for_one_node_of_the_namespace() -> None:
    """config/<node>.yaml holds exactly ``/platform/<node>: ros__parameters``."""
    files = sorted((PACKAGE / 'config').glob('*.yaml'))
    assert {f.stem for f in files} >= {
        'fine_controller',
        'plant_simulator',
        'experiment',
        'hardware_bridge',
    }
    for f in files:
        data = yaml.safe_load(f.read_text())
        assert (
            list(data) == [f'{NAMESPACE}/{f.stem}']
            and 'ros__parameters' in data[f'{NAMESPACE}/{f.stem}']
        )


def test_launch_files_define_the_entry_point() -> None:
    """Both launch files parse and define generate_launch_description()."""
    for name in ('sim.launch.py', 'hw.launch.py'):
        tree = ast.parse((PACKAGE / 'launch' / name).read_text())
        assert 'generate_launch_description' in {
            n.name for n in tree.body if isinstance(n, ast.FunctionDef)
        }


def test_lockstep_graph_is_ordered_by_events() -> None:
    """The controller's start gate is the schedule's length; the experiment waits for named
    readers."""
    specs = {s.name: s for s in sim_graph(out='/tmp/unused-bag')}
    assert specs['fine_controller'].params['start_after_commands'] == 3
    assert specs['experiment'].params['wait_for_nodes'] == ['fine_controller', 'recorder']
