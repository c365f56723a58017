"""Every node declares exactly its parameter table, and refuses bad sets with the reason (real
processes).

All seven nodes run as separate processes on a private domain, each started from the parameter file
the table generates (config/<node>.yaml) as the launch files do. The test's own node asks each one
over the real rcl_interfaces services: ``list_parameters`` must give the table's names (plus the
two rclpy declares itself), ``describe_parameters`` each parameter's type, read-only flag, range
and a description that names the unit. Then bad values go through ``set_parameters`` of the fine
controller and of the hardware bridge (the one node whose parameters are settable): every one is
refused with its name in the reason, and ``get_parameters`` shows the old value afterwards.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters
from rclpy.parameter import parameter_value_to_python

from graph_helpers import Probe, assert_configure_refused, start_graph, test_domain_id
from micro_platform_bringup.graph import NodeSpec, config_file
from micro_platform_control.nodes.parameters import descriptor
from micro_platform_control.params.tables import TABLES

pytestmark = pytest.mark.graph

#: Declared by rclpy itself on every node (Jazzy).
RCLPY_OWN = {'use_sim_time', 'start_type_description_service'}
#: Brought up (configured, activated) by the launcher; the hardware bridge stays unconfigured (no
#: device).
LIFECYCLE = ('fine_controller', 'plant_simulator')
MODULES = {
    'fine_controller': 'micro_platform_control.nodes.fine_controller',
    'kinematics': 'micro_platform_control.nodes.kinematics',
    'recorder': 'micro_platform_control.nodes.recorder',
    'coordinator': 'micro_platform_control.nodes.coordinator',
    'plant_simulator': 'micro_platform_sim.plant_simulator',
    'experiment': 'micro_platform_sim.experiment',
    'hardware_bridge': 'micro_platform_hw.hardware_bridge',
}


def _overrides(tmp_path: Path) -> dict[str, dict[str, Any]]:
    return {
        'recorder': {'out': str(tmp_path / 'bag'), 'topics': ['pose_cmd']},
        'plant_simulator': {'rate_hz': 100.0},  # light: it runs in real time with nobody answering
        'experiment': {
            'wait_for_nodes': ['nobody']
        },  # keeps it waiting (it exits once its schedule is over)
    }


def _specs(tmp_path: Path) -> list[NodeSpec]:
    overrides = _overrides(tmp_path)
    return [
        NodeSpec(
            node,
            MODULES[node],
            overrides.get(node, {}),
            [config_file(f'{node}.yaml')],
            use_sim_time=False,
            lifecycle=node in LIFECYCLE,
        )
        for node in TABLES
    ]


def _get(probe: Probe, fqn: str, names: list[str]) -> list[Any]:
    request = GetParameters.Request(names=names)
    response = probe.call(GetParameters, f'{fqn}/get_parameters', request, timeout_s=30.0)
    return [parameter_value_to_python(v) for v in response.values]


def _plain(value: Any) -> Any:
    return value if isinstance(value, (str, bool, int, float)) else list(value)


@pytest.fixture(scope='module')
def graph_probe(tmp_path_factory: pytest.TempPathFactory) -> Any:
    tmp = tmp_path_factory.mktemp('parameter_nodes')
    domain, lock = test_domain_id()
    graph = start_graph(_specs(tmp), domain_id=domain, log_dir=tmp / 'logs')
    try:
        with Probe(domain) as probe:
            yield graph, probe, _overrides(tmp)
    finally:
        graph.stop()
        lock.close()


@pytest.mark.parametrize('node', list(TABLES))
def test_declared_parameters_are_the_table(graph_probe: Any, node: str) -> None:
    graph, probe, overrides = graph_probe
    fqn = f'/platform/{node}'
    assert graph.procs[node].poll() is None, graph.log_text(node)
    listed = probe.call(
        ListParameters, f'{fqn}/list_parameters', ListParameters.Request(), timeout_s=60.0
    )
    table = TABLES[node]
    assert set(listed.result.names) - RCLPY_OWN == set(table.names), graph.log_text(node)
    described = probe.call(
        DescribeParameters,
        f'{fqn}/describe_parameters',
        DescribeParameters.Request(names=list(table.names)),
        timeout_s=30.0,
    ).descriptors
    for spec, got in zip(table.parameters, described):
        want = descriptor(spec)
        assert (got.name, got.type, got.read_only) == (want.name, want.type, want.read_only), (
            spec.name
        )
        assert got.description == want.description and (
            not spec.unit or f'({spec.unit})' in got.description
        )
        assert got.additional_constraints == spec.constraint_text()
        if spec.range is not None and spec.type == 'float':
            r = got.floating_point_range[0]
            assert (r.from_value, r.to_value) == spec.range, spec.name
        elif spec.range is not None and spec.type == 'int':
            r = got.integer_range[0]
            assert (r.from_value, r.to_value) == spec.range, spec.name
        else:
            assert not got.floating_point_range and not got.integer_range, spec.name
    values = dict(zip(table.names, map(_plain, _get(probe, fqn, list(table.names)))))
    assert values == {**table.defaults(), **overrides.get(node, {})}


# (node, parameter, bad value, words the reason must hold) -- the table's checks, rclpy's range and
# type checks, and each node's own rule
BAD_SETS = [
    (
        'fine_controller',
        'controller',
        'lqr',
        ['controller must be one of', "got 'lqr'", 'laws built'],
    ),
    ('fine_controller', 'stale_timeout_s', math.nan, ['stale_timeout_s', 'nan']),
    ('fine_controller', 'stale_timeout_s', 100.0, ['stale_timeout_s', '100.0']),
    (
        'fine_controller',
        'stale_timeout_s',
        'abc',
        ['Wrong parameter type'],
    ),  # rclpy's own type check
    (
        'fine_controller',
        'stale_timeout_s',
        20,
        ['stale_timeout_s', '20.0'],
    ),  # taken as 20.0: out of range
    ('fine_controller', 'rate_hz', 2000.0, ['rate_hz', 'read-only']),
    ('fine_controller', 'design.tau_c_s', 0.002, ['design.tau_c_s', 'read-only']),
    ('hardware_bridge', 'voltage_min', [math.nan, 0.0, 0.0], ['voltage_min[0]', 'nan', 'finite']),
    ('hardware_bridge', 'voltage_max', [10.0, 10.0], ['voltage_max', '3 values']),
    ('hardware_bridge', 'safe_voltage', [0.0, 11.0, 0.0], ['safe_voltage[1]', '11.0', '0..10 V']),
    ('hardware_bridge', 'scale_sign', [1, 0, 1], ['scale_sign[1]', '0']),
    ('hardware_bridge', 'trigger', 'sometimes', ['trigger', "'sometimes'", 'timer']),
    ('hardware_bridge', 'sample_rate_hz', math.inf, ['sample_rate_hz', 'inf']),
    ('hardware_bridge', 'watchdog_s', 0.001, ['watchdog_s', '0.001', 'two sample periods']),
    (
        'hardware_bridge',
        'inner_loop_max_miss_rate',
        0.5,
        ['inner_loop_max_miss_rate', 'read-only'],
    ),
]


@pytest.mark.parametrize(
    'node, name, value, words', BAD_SETS, ids=[f'{n}.{p}' for n, p, _, _ in BAD_SETS]
)
def test_bad_sets_are_refused_and_change_nothing(
    graph_probe: Any, node: str, name: str, value: Any, words: list[str]
) -> None:
    graph, probe, _ = graph_probe
    fqn = f'/platform/{node}'
    before = _get(probe, fqn, [name])
    result = probe.set_parameters(fqn, {name: value}, timeout_s=60.0)[0]
    assert not result.successful, f'{name}={value!r} accepted'
    for word in words:
        assert word in result.reason, (word, result.reason)
    assert list(map(_plain, _get(probe, fqn, [name]))) == list(map(_plain, before))


def test_good_sets_are_taken(graph_probe: Any) -> None:
    graph, probe, _ = graph_probe
    assert probe.set_parameters('/platform/fine_controller', {'stale_timeout_s': 0.2})[
        0
    ].successful
    assert _get(probe, '/platform/fine_controller', ['stale_timeout_s']) == [0.2]
    assert probe.set_parameters('/platform/fine_controller', {'stale_timeout_s': 1})[
        0
    ].successful  # a whole number
    assert _get(probe, '/platform/fine_controller', ['stale_timeout_s']) == [1.0]
    result = probe.set_parameters('/platform/hardware_bridge', {'voltage_max': [9, 9, 9]})[0]
    assert result.successful, result.reason
    assert _plain(_get(probe, '/platform/hardware_bridge', ['voltage_max'])[0]) == [9.0, 9.0, 9.0]


@pytest.mark.parametrize(
    'name, value, expected',
    [
        (
            'design.integral_rule',
            'ziegler',
            "parameter design.integral_rule = 'ziegler' is not one of 'tau1', 'simc'",
        ),
        ('voltage_bias', 9.5, 'need voltage_min < voltage_max with voltage_bias between them'),
        (
            'rate_hz',
            1.0e6,
            'parameter rate_hz = 1000000.0 is outside 1..20000 Hz',
        ),  # refused by rclpy's range
        (
            'stale_timeout_s',
            1,
            'parameter stale_timeout_s = 1 must be of type float',
        ),  # refused by rclpy's type
    ],
)
def test_a_bad_start_value_fails_configure_with_its_name(
    tmp_path: Path, name: str, value: Any, expected: str
) -> None:
    """A value the table refuses, given at start (here with voltage_max 9 V for the bias case),
    also one that rclpy itself refuses when it declares the parameter: configure fails with the
    reason, the node stays unconfigured and runs on."""
    params: dict[str, Any] = {
        name: value,
        **({'voltage_max': 9.0} if name == 'voltage_bias' else {}),
    }
    spec = NodeSpec(
        'fine_controller',
        MODULES['fine_controller'],
        params,
        [config_file('fine_controller.yaml')],
        use_sim_time=False,
    )  # unmanaged: the test drives configure
    domain, lock = test_domain_id()
    graph = start_graph([spec], domain_id=domain, log_dir=tmp_path / 'logs')
    try:
        with Probe(domain) as probe:
            assert_configure_refused(probe, graph, 'fine_controller', expected)
    finally:
        graph.stop()
        lock.close()
