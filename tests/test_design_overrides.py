"""The typed user-facing forms of the design options and of parameter overlays.

``micro-platform run --design KEY=VALUE``, the launch arguments ``design.KEY:=VALUE`` and a
``params_file:=`` overlay all go through :mod:`micro_platform_control.params.overrides`; the
expected values are written out here by hand (not derived from the code under test), and every
refusal must name the key, the value and what is allowed.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from micro_platform_bringup.graph import design_for_clock, sim_graph
from micro_platform_bringup.launch_arguments import (
    OVERRIDE_ARGUMENTS,
    PARAMS_FILE,
    launch_overrides,
)
from micro_platform_control.cli import main
from micro_platform_control.control.design_options import DesignOptions
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.params.overrides import (
    DESIGN_SPECS,
    design_assignments,
    design_launch_values,
    load_parameter_overlay,
    parse_value,
)
from micro_platform_control.params.schema import format_value

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / 'src' / 'micro_platform_bringup' / 'launch'
ALL_KEYS = (
    'tau_c_s, derivative_filter_n, integral_rule, tracking_time_s, hinf_gamma_factor, '
    'ff_delay_samples, ff_substeps, ff_voltage_budget, robust_rise_time_s, robust_pidf'
)


def test_the_design_keys_are_the_dataclass_fields() -> None:
    assert [s.name for s in DESIGN_SPECS] == [f'design.{f}' for f in DesignOptions.field_names()]
    assert ', '.join(DesignOptions.field_names()) == ALL_KEYS


def test_assignments_are_typed_by_the_table() -> None:
    got = design_assignments(
        [
            'tau_c_s=0.002',
            'derivative_filter_n=8',  # an integer for a float: 8.0
            'integral_rule=simc',
            'ff_delay_samples=0',
            'design.hinf_gamma_factor=2e0',  # the parameter's full name is taken too
            'robust_pidf=27,1243,0.046,1.6e-4',  # no brackets; 1.6e-4 is text to YAML 1.1
            'tracking_time_s= 5e-3 ',
        ]
    )
    assert got == {
        'tau_c_s': 0.002,
        'derivative_filter_n': 8.0,
        'integral_rule': 'simc',
        'ff_delay_samples': 0,
        'hinf_gamma_factor': 2.0,
        'robust_pidf': (27.0, 1243.0, 0.046, 0.00016),
        'tracking_time_s': 0.005,
    }
    assert type(got['derivative_filter_n']) is float and type(got['ff_delay_samples']) is int
    assert design_assignments(['robust_pidf=[1, 2, 3, 4]'])['robust_pidf'] == (1.0, 2.0, 3.0, 4.0)
    assert design_assignments([]) == {}


@pytest.mark.parametrize('spec', DESIGN_SPECS, ids=lambda s: s.name)
def test_every_default_reads_back_from_its_yaml_text(spec) -> None:  # noqa: ANN001
    """The text the installed YAML holds for each default parses to the default."""
    text = format_value(list(spec.default) if spec.is_array else spec.default)
    if spec.type == 'str':
        text = spec.default  # typed by hand without quotes
    assert parse_value(spec, text, what='x') == spec.default


@pytest.mark.parametrize(
    'item, message',
    [
        ('tau_c_s', "--design 'tau_c_s': expected KEY=VALUE, e.g. --design tau_c_s=0.002; keys: "),
        ('=1', "--design '=1': expected KEY=VALUE"),
        (
            'antiwindup_rho=0.5',
            "--design antiwindup_rho=0.5: unknown design option "
            f"'antiwindup_rho'; allowed: {ALL_KEYS}",
        ),
        ('tau_c_s=0', '--design tau_c_s=0: parameter design.tau_c_s = 0.0 is outside 1e-05..1 s'),
        ('tau_c_s=abc', "parameter design.tau_c_s = 'abc' must be of type float"),
        ('tau_c_s=nan', 'parameter design.tau_c_s = nan must be finite'),
        ('tau_c_s=inf', 'parameter design.tau_c_s = inf must be finite'),
        ('tau_c_s=', 'parameter design.tau_c_s = None must be of type float'),
        ('ff_delay_samples=1.5', 'parameter design.ff_delay_samples = 1.5 must be of type int'),
        ('ff_delay_samples=11', 'design.ff_delay_samples = 11 is outside 0..10 samples'),
        ('integral_rule=pi', "design.integral_rule = 'pi' is not one of 'tau1', 'simc'"),
        ('robust_pidf=1,2,3', 'design.robust_pidf = [1.0, 2.0, 3.0] must have 4 values, not 3'),
        ('robust_pidf=1,2,3,-4', 'design.robust_pidf[3] = -4.0 is outside 0..1e+09'),
    ],
)
def test_bad_assignments_name_the_key_and_what_is_allowed(item: str, message: str) -> None:
    with pytest.raises(InvalidInputError) as info:
        design_assignments([item])
    assert message in str(info.value)


def test_a_key_given_twice_is_refused() -> None:
    with pytest.raises(InvalidInputError, match='--design tau_c_s is given twice'):
        design_assignments(['tau_c_s=0.002', 'design.tau_c_s=0.003'])


def test_run_refuses_a_bad_design_option_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(['run', '--out', str(tmp_path / 'bag'), '--design', 'tau_c_s=2'])
    err = capsys.readouterr().err
    assert status == 2 and err.count('\n') == 1, err
    assert '--design tau_c_s=2: parameter design.tau_c_s = 2.0 is outside 1e-05..1 s' in err
    assert not (tmp_path / 'bag').exists()


def test_table2_shortcut_is_ranged_by_the_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['table2', '--tau-c-s', '0']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1, err
    assert '--tau-c-s 0: parameter design.tau_c_s = 0.0 is outside 1e-05..1 s' in err


def test_synth_takes_design_and_its_shortcut_alike(capsys: pytest.CaptureFixture[str]) -> None:
    """``--design tau_c_s=0.002`` and ``--tau-c-s 0.002`` design the same PID, which is not the
    default one; both at once are refused."""
    reports = []
    for extra in (['--design', 'tau_c_s=0.002'], ['--tau-c-s', '0.002'], []):
        assert main(['synth', '--controller', 'pid', '--json', *extra]) == 0
        reports.append(json.loads(capsys.readouterr().out))
    assert reports[0] == reports[1] and reports[0] != reports[2]
    status = main(['synth', '--controller', 'pid', '--tau-c-s', '1e-3', '--design', 'tau_c_s=1'])
    assert status == 2
    assert '--tau-c-s and --design tau_c_s=... set the same option' in capsys.readouterr().err


def test_the_clock_mode_sets_the_feedforward_delay_unless_given() -> None:
    assert design_for_clock(None, clock_mode='lockstep') == {'ff_delay_samples': 0}
    assert design_for_clock({'tau_c_s': 0.002}, clock_mode='realtime') == {
        'ff_delay_samples': 1,
        'tau_c_s': 0.002,
    }
    assert design_for_clock({'ff_delay_samples': 2}, clock_mode='lockstep') == {
        'ff_delay_samples': 2
    }
    with pytest.raises(InvalidInputError, match='antiwindup_rho'):
        design_for_clock({'antiwindup_rho': 0.5}, clock_mode='lockstep')


def test_sim_graph_passes_the_options_as_typed_parameters(tmp_path: Path) -> None:
    """Lockstep: the fine_controller's ``design.*``; real time with the inner loop: the
    simulator's ``fine_controller.design.*``; the recorder stores what the laws were designed
    with."""
    options = {'tau_c_s': 0.002, 'robust_pidf': (1.0, 2.0, 3.0, 4.0)}
    specs = {s.name: s for s in sim_graph(out=tmp_path / 'a', design=options)}
    fc = specs['fine_controller'].params
    assert fc['design.tau_c_s'] == 0.002 and fc['design.ff_delay_samples'] == 0
    assert fc['design.robust_pidf'] == [1.0, 2.0, 3.0, 4.0]
    assert json.loads(specs['recorder'].params['run.gains']) == {
        'ff_delay_samples': 0,
        'robust_pidf': [1.0, 2.0, 3.0, 4.0],
        'tau_c_s': 0.002,
    }
    rt = {
        s.name: s
        for s in sim_graph(
            out=tmp_path / 'b', clock_mode='realtime', inner_loop=True, design=options
        )
    }
    assert 'fine_controller' not in rt
    sim = rt['plant_simulator'].params
    assert sim['fine_controller.design.tau_c_s'] == 0.002
    assert sim['fine_controller.design.ff_delay_samples'] == 1


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding='utf-8')
    return path


def test_parameter_overlay_by_node(tmp_path: Path) -> None:
    path = _write(
        tmp_path / 'mine.yaml',
        """\
/platform/fine_controller:
  ros__parameters:
    voltage_max: 9.0
    design:
      tau_c_s: 0.002
      robust_pidf: [1.0, 2.0, 3.0, 4.0]
experiment:
  ros__parameters:
    experiment: simultaneous
/**:
  ros__parameters:
    use_sim_time: true
    rate_hz: 2000.0
""",
    )
    overlay = load_parameter_overlay(path)
    assert overlay['fine_controller'] == {
        'voltage_max': 9.0,
        'design.tau_c_s': 0.002,
        'design.robust_pidf': [1.0, 2.0, 3.0, 4.0],
        'rate_hz': 2000.0,
    }
    assert overlay['experiment'] == {'experiment': 'simultaneous'}
    assert overlay['plant_simulator'] == {'rate_hz': 2000.0}
    assert 'recorder' not in overlay  # no rate_hz in its table
    design, rest = launch_overrides({PARAMS_FILE: str(path), 'design.tau_c_s': '0.003'})
    assert design == {'tau_c_s': 0.003, 'robust_pidf': [1.0, 2.0, 3.0, 4.0]}  # the argument wins
    assert rest['fine_controller'] == {'voltage_max': 9.0, 'rate_hz': 2000.0}


@pytest.mark.parametrize(
    'text, message',
    [
        (
            'fine_controller:\n  ros__parameters:\n    design: {tau_c_s: 5.0}\n',
            'fine_controller: parameter design.tau_c_s = 5.0 is outside 1e-05..1 s',
        ),
        (
            'fine_controller:\n  ros__parameters:\n    desing: {tau_c_s: 0.002}\n',
            "fine_controller has no parameter 'desing.tau_c_s'",
        ),
        (
            'fine_controller:\n  ros__parameters:\n    voltage_max: 9\n',
            'voltage_max = 9 must be of type float (write floats with a decimal point',
        ),
        ('ghost:\n  ros__parameters: {a: 1}\n', "no parameter table for node 'ghost'"),
        ('[1, 2]\n', 'a parameter file maps node names to {ros__parameters: ...}'),
        ('a: [\n', 'cannot read the parameter file'),
    ],
)
def test_a_bad_overlay_is_refused_naming_the_file_and_the_value(
    tmp_path: Path, text: str, message: str
) -> None:
    path = _write(tmp_path / 'bad.yaml', text)
    with pytest.raises(InvalidInputError) as info:
        launch_overrides({PARAMS_FILE: str(path)})
    assert str(path) in str(info.value) and message in str(info.value)
    with pytest.raises(InvalidInputError, match='cannot read the parameter file'):
        load_parameter_overlay(tmp_path / 'missing.yaml')


def test_launch_design_arguments() -> None:
    assert design_launch_values({'design.tau_c_s': '', 'controller': 'pid'}) == {}
    assert design_launch_values({'design.ff_substeps': '8', 'design.tau_c_s': '2e-3'}) == {
        'ff_substeps': 8,
        'tau_c_s': 0.002,
    }
    with pytest.raises(InvalidInputError, match=r'design\.ff_substeps:=0: parameter design'):
        design_launch_values({'design.ff_substeps': '0'})


def test_both_launch_files_declare_one_argument_per_design_option() -> None:
    """The arguments come from the table (with their type, unit and range in the description);
    no launch argument takes JSON."""
    assert list(OVERRIDE_ARGUMENTS) == [PARAMS_FILE] + [s.name for s in DESIGN_SPECS]
    for name, (default, text) in OVERRIDE_ARGUMENTS.items():
        assert default == '' and len(text) > 40, name
    assert '(float; s; 1e-05..1; default 0.0006)' in OVERRIDE_ARGUMENTS['design.tau_c_s'][1]
    for path in (LAUNCH / 'sim.launch.py', LAUNCH / 'hw.launch.py'):
        text = path.read_text()
        assert 'for name, (default, text) in _arguments().items()' in text
        assert 'launch_overrides(value)' in text
        arguments = next(
            ast.literal_eval(n.value)
            for n in ast.parse(text).body
            if isinstance(n, ast.Assign) and getattr(n.targets[0], 'id', '') == 'ARGUMENTS'
        )
        assert not set(arguments) & set(OVERRIDE_ARGUMENTS)
        assert 'import json' not in text and 'json.' not in text
        assert 'design_options' not in arguments
