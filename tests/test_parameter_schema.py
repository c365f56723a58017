"""The parameter tables (ROS-free): validation, the generated YAML and docs, the design options.

The references are independent of the generator where it matters: the committed files are compared
with the generated text, and read back with PyYAML (an independent YAML reader) to the table's
defaults and types.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import yaml

from micro_platform_control.analysis.sine_dwell import SineDwellPlan
from micro_platform_control.cli import main as cli_main
from micro_platform_control.control.design_options import DesignOptions, design_parameters
from micro_platform_control.control.laws import DEFAULT_OPTIONS
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.params import generate
from micro_platform_control.params.schema import (
    NodeSchema,
    ParameterSpec,
    check_value,
    format_value,
    validate,
)
from micro_platform_control.params.tables import (
    BRIDGE_DEVICE_PARAMETERS,
    FINE_CONTROLLER,
    SINE_DWELL_PREFIX,
    TABLES,
    EXPERIMENT,
)

ROOT = Path(__file__).resolve().parents[1]
NODES = (
    'fine_controller',
    'plant_simulator',
    'kinematics',
    'recorder',
    'experiment',
    'coordinator',
    'hardware_bridge',
)


def test_every_node_has_a_table() -> None:
    assert tuple(TABLES) == NODES


@pytest.mark.parametrize('node', NODES)
def test_committed_config_is_the_generated_one(node: str) -> None:
    committed = (ROOT / generate.CONFIG_DIR / f'{node}.yaml').read_text(encoding='utf-8')
    assert committed == generate.config_text(node), f'run {generate.GENERATOR}'


@pytest.mark.parametrize('node', NODES)
def test_config_reads_back_to_the_defaults_with_their_types(node: str) -> None:
    data = yaml.safe_load(
        (ROOT / generate.CONFIG_DIR / f'{node}.yaml').read_text(encoding='utf-8')
    )
    assert list(data) == [f'/platform/{node}']
    values = generate.flatten(data[f'/platform/{node}']['ros__parameters'])
    defaults = TABLES[node].defaults()
    assert values == defaults
    for name, value in values.items():  # 5.0e-09 must stay a float, 1 an int, true a bool
        assert type(value) is type(defaults[name]), name
        if isinstance(value, list):
            assert [type(v) for v in value] == [type(v) for v in defaults[name]], name


def test_docs_section_is_the_generated_one() -> None:
    text = (ROOT / generate.DOCS_FILE).read_text(encoding='utf-8')
    assert generate.with_docs_section(text) == text, f'run {generate.GENERATOR}'
    for node in NODES:
        assert f'**{node}**' in text


def test_docs_without_markers_are_refused() -> None:
    with pytest.raises(InvalidInputError, match='markers'):
        generate.with_docs_section('# Interfaces\n')


def test_nested_names_are_written_nested() -> None:
    text = generate.config_text('fine_controller')
    assert '    design:\n      tau_c_s: 0.0006  #' in text
    assert 'design.' not in text.split('ros__parameters:')[1].split('#')[0]


def test_floats_keep_a_decimal_point() -> None:
    assert format_value(5e-9) == '5.0e-09' and yaml.safe_load(format_value(5e-9)) == 5e-9
    assert (
        format_value(1000.0) == '1000.0'
        and format_value(1) == '1'
        and format_value(True) == 'true'
    )
    assert format_value(['a', '']) == '["a", ""]'


@pytest.mark.parametrize(
    'name, value, words',
    [
        ('rate_hz', math.nan, ['rate_hz', 'nan', 'finite']),
        ('rate_hz', math.inf, ['rate_hz', 'inf', 'finite']),
        ('rate_hz', -math.inf, ['rate_hz', '-inf']),
        ('rate_hz', 30000.0, ['rate_hz', '30000.0', '1..20000 Hz']),
        ('rate_hz', 1000, ['rate_hz', '1000', 'float', '5.0']),
        ('voltage_bias', True, ['voltage_bias', 'True', 'float']),
        ('start_after_commands', -1, ['start_after_commands', '-1', '0..100000']),
        ('start_after_commands', 1.5, ['start_after_commands', '1.5', 'int']),
        ('controller', 3, ['controller', '3', 'str']),
        ('design.integral_rule', 'ziegler', ['design.integral_rule', "'ziegler'", 'tau1']),
        ('design.robust_pidf', [1.0, 2.0, 3.0], ['design.robust_pidf', '4 values', 'not 3']),
        ('design.robust_pidf', [1.0, 2.0, math.nan, 4.0], ['design.robust_pidf[2]', 'nan']),
        ('design.robust_pidf', 'abc', ['design.robust_pidf', "'abc'", 'list']),
        ('no_such_parameter', 1.0, ['no_such_parameter', 'known']),
    ],
)
def test_bad_values_are_refused_with_their_name_and_value(
    name: str, value: object, words: list[str]
) -> None:
    reason = validate(FINE_CONTROLLER, {name: value})
    assert reason, f'{name}={value!r} was accepted'
    for word in words:
        assert word in reason, (word, reason)


def test_good_values_pass_and_edges_are_inclusive() -> None:
    assert validate(FINE_CONTROLLER, {'rate_hz': 1.0}) == ''
    assert (
        validate(FINE_CONTROLLER, {'rate_hz': 20000.0, 'design.robust_pidf': [0.0, 1.0, 2.0, 3.0]})
        == ''
    )


def test_cross_rule_sees_the_complete_values() -> None:
    reason = validate(FINE_CONTROLLER, {'voltage_max': 4.0})  # bias 5 V would leave the range
    assert 'voltage_bias=5.0' in reason and 'voltage_max=4.0' in reason
    assert validate(FINE_CONTROLLER, {'voltage_max': 4.0, 'voltage_bias': 2.0}) == ''
    complete = {**FINE_CONTROLLER.defaults(), 'voltage_bias': 2.0}
    assert validate(FINE_CONTROLLER, {'voltage_max': 4.0}, complete=complete) == ''


def test_array_choices_and_lengths() -> None:
    channels = EXPERIMENT.spec(f'{SINE_DWELL_PREFIX}channels')
    assert check_value(channels, [0, 2]) == ''
    assert '[1] = 3' in check_value(channels, [0, 3])
    sign = TABLES['hardware_bridge'].spec('scale_sign')
    assert 'scale_sign[0] = 0' in check_value(sign, [0, 1, 1])
    assert 'must have 3 values' in check_value(sign, [1, 1])


def test_a_table_cannot_hold_a_bad_default_or_a_name_twice() -> None:
    with pytest.raises(ValueError, match='x = 2.0 is outside 0..1'):
        ParameterSpec('x', 'float', 2.0, 'test', range=(0.0, 1.0))
    with pytest.raises(ValueError, match='cannot be empty'):
        ParameterSpec('x', 'str[]', (), 'test')
    with pytest.raises(ValueError, match='exclude'):
        ParameterSpec('x', 'bool', False, 'test', read_only=True, dynamic=True)
    spec = ParameterSpec('x', 'int', 0, 'test')
    with pytest.raises(ValueError, match='twice'):
        NodeSchema('n', 'test', (spec, spec))


def test_every_float_of_every_table_refuses_nan() -> None:
    for schema in TABLES.values():
        for spec in schema.parameters:
            if spec.element_type == 'float':
                bad = [math.nan] * (spec.length or 1) if spec.is_array else math.nan
                assert 'nan' in check_value(spec, bad), f'{schema.node}.{spec.name}'


def test_design_options_agree_with_the_laws_and_the_table() -> None:
    assert DesignOptions().as_kwargs() == DEFAULT_OPTIONS
    assert FINE_CONTROLLER.with_prefix('design.') == DesignOptions().parameters(prefix='')
    values = {
        **FINE_CONTROLLER.defaults(),
        'design.tau_c_s': 0.002,
        'design.robust_pidf': [1.0, 2.0, 3.0, 4.0],
    }
    options = DesignOptions.from_parameters(values)
    assert options.tau_c_s == 0.002 and options.robust_pidf == (1.0, 2.0, 3.0, 4.0)
    assert hash(tuple(sorted(options.as_kwargs().items())))  # the law cache keys on them
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.tau_c_s = 1.0  # type: ignore[misc]


def test_design_parameters_from_a_mapping() -> None:
    assert design_parameters({'tau_c_s': 0.002, 'ff_delay_samples': 1}) == {
        'design.tau_c_s': 0.002,
        'design.ff_delay_samples': 1,
    }
    assert design_parameters({'ff_voltage_budget': 4}) == {
        'design.ff_voltage_budget': 4.0
    }  # a file's or a hand-typed 4 is 4.0
    assert type(design_parameters({'ff_voltage_budget': 4})['design.ff_voltage_budget']) is float
    with pytest.raises(
        InvalidInputError, match=r"unknown design option\(s\) \['antiwindup_rho'\]"
    ):
        design_parameters({'antiwindup_rho': 0.5})
    with pytest.raises(InvalidInputError, match='ff_delay_samples = 1.5'):
        design_parameters({'ff_delay_samples': 1.5})


def test_sine_dwell_and_bridge_defaults_come_from_one_place() -> None:
    plan = SineDwellPlan()
    for field in dataclasses.fields(SineDwellPlan):
        default = EXPERIMENT.spec(f'{SINE_DWELL_PREFIX}{field.name}').default
        assert default == getattr(plan, field.name), field.name
    from micro_platform_hw.config import DEFAULTS, validate_params

    assert list(DEFAULTS) == [s.name for s in BRIDGE_DEVICE_PARAMETERS]
    assert validate_params(DEFAULTS).sample_rate_hz == 1000.0


def test_check_parameter_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / 'good.yaml'
    good.write_text(
        '/platform/fine_controller:\n  ros__parameters:\n    rate_hz: 2000.0\n'
        '    design:\n      tau_c_s: 0.001\n',
        encoding='utf-8',
    )
    assert cli_main(['params', '--check', str(good)]) == 0
    bad = tmp_path / 'bad.yaml'
    bad.write_text(
        'fine_controller:\n  ros__parameters:\n    rate_hz: .nan\n'
        'plant_simulator:\n  ros__parameters:\n    rate_hz: 1000\n'
        'lidar:\n  ros__parameters:\n    x: 1\n',
        encoding='utf-8',
    )
    assert cli_main(['params', '--check', str(bad)]) == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3
    assert 'fine_controller: parameter rate_hz = nan must be finite' in err[0]
    assert 'plant_simulator: parameter rate_hz = 1000 must be of type float' in err[1]
    assert "no parameter table for node 'lidar'" in err[2]
    assert cli_main(['params', '--check', str(tmp_path / 'missing.yaml')]) == 2


def test_cli_prints_tables_and_files(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(['params', 'kinematics', '--yaml']) == 0
    assert capsys.readouterr().out == generate.config_text('kinematics')
    assert cli_main(['params', 'lidar']) == 2
    assert "no parameter table for node 'lidar'" in capsys.readouterr().err
    assert cli_main(['params', '--write', '--root', '/nonexistent']) == 2
