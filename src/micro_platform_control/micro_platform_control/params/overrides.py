"""Typed parameter values from text, checked against the parameter tables (ROS-free).

Three user-facing forms set the fine controller's design options (the ``design.*`` parameters of
:data:`~micro_platform_control.params.tables.FINE_CONTROLLER`) and, for a parameter file, any
node's parameters; all three end here, so they accept the same values and refuse the same ones:

* ``micro-platform run --design KEY=VALUE`` (repeatable; :func:`design_assignments`),
* one launch argument per design option, ``design.KEY:=VALUE`` (:func:`design_launch_values`),
* a ROS parameter file given as ``params_file:=FILE`` to a launch (:func:`load_parameter_overlay`).

A value is read as ``ros2 param set`` and ``-p name:=value`` read it (YAML: ``0.002``, ``true``,
``[1.0, 2.0]``), with two allowances for text typed by hand: any number is taken for a float
parameter (``tau_c_s=1`` is 1.0, ``tau_c_s=2e-3`` is 0.002), and an array may be written without
brackets
(``robust_pidf=27,1243,0.046,1.6e-4``). Then the table's rules apply (type, NaN/Inf, range,
choices, array length); a refusal is one line that names the key, the value and what is allowed.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from micro_platform_control.control.design_options import PARAMETER_PREFIX, DesignOptions
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.params.schema import ParameterSpec, check_value
from micro_platform_control.params.tables import FINE_CONTROLLER, TABLES

__all__ = [
    'DESIGN_SPECS',
    'design_spec',
    'design_field',
    'design_option_help',
    'parse_value',
    'design_assignments',
    'design_launch_values',
    'load_parameter_overlay',
]

#: The fine controller's ``design.*`` parameters (its table's rows; the option is the name without
#: the prefix).
DESIGN_SPECS: tuple[ParameterSpec, ...] = tuple(
    p for p in FINE_CONTROLLER.parameters if p.name.startswith(PARAMETER_PREFIX)
)


def design_field(spec: ParameterSpec) -> str:
    """The option's name: the parameter's without ``design.``."""
    return spec.name[len(PARAMETER_PREFIX) :]


def _allowed() -> str:
    return ', '.join(design_field(s) for s in DESIGN_SPECS)


def design_spec(key: str, *, what: str = 'design option') -> ParameterSpec:
    """The table row of design option ``key`` (``tau_c_s`` or ``design.tau_c_s``).

    Raises
    ------
    InvalidInputError
        ``key`` is not a design option; the message names it and the allowed keys.
    """
    name = key if key.startswith(PARAMETER_PREFIX) else PARAMETER_PREFIX + key
    for spec in DESIGN_SPECS:
        if spec.name == name:
            return spec
    raise InvalidInputError(f'{what}: unknown design option {key!r}; allowed: {_allowed()}')


def design_option_help(spec: ParameterSpec) -> str:
    """One line for ``--help`` and ``--show-args``: description, type, unit, range, default."""
    facts = [spec.type]
    if spec.unit:
        facts.append(spec.unit)
    if spec.constraint_text():
        facts.append(spec.constraint_text())
    values = spec.default if spec.is_array else (spec.default,)
    default = ', '.join(f'{v:g}' if isinstance(v, float) else str(v) for v in values)
    return f'{spec.description} ({"; ".join(facts)}; default {default})'


def parse_value(spec: ParameterSpec, text: str, *, what: str) -> Any:
    """``text`` as a value of ``spec`` (module docstring); arrays as tuples.

    Parameters
    ----------
    spec : ParameterSpec
    text : str
        The value as typed.
    what : str, keyword-only
        How the user gave it (``--design tau_c_s=abc``), to start the message with.

    Raises
    ------
    InvalidInputError
        Not a value of the parameter's type, or outside its range or choices.
    """
    raw = text.strip()
    if spec.element_type == 'str' and not spec.is_array:
        value: Any = text
    else:
        if spec.is_array and not raw.startswith('['):
            raw = f'[{raw}]'
        try:
            value = yaml.safe_load(raw) if raw else None
        except yaml.YAMLError:
            value = text
        value = _widened(spec, value)
    problem = check_value(spec, value)
    if problem:
        raise InvalidInputError(f'{what}: {problem}')
    return tuple(value) if spec.is_array else value


def _widened(spec: ParameterSpec, value: Any) -> Any:
    """Numbers written for a float parameter (or float array) as floats: integers, and what YAML
    leaves as text but Python reads as a float (``1e-3``, ``nan``, ``inf``: the last two are then
    refused as not finite)."""

    def one(v: Any) -> Any:
        if spec.element_type != 'float' or isinstance(v, bool):
            return v
        if isinstance(v, int):
            return float(v)
        if isinstance(v, str):
            try:
                return float(v)
            except ValueError:
                return v
        return v

    if spec.is_array and isinstance(value, list):
        return [one(v) for v in value]
    return one(value)


def design_assignments(items: Iterable[str], *, option: str = '--design') -> dict[str, Any]:
    """The design options of ``KEY=VALUE`` items (``['tau_c_s=0.002']`` -> ``{'tau_c_s':
    0.002}``).

    Raises
    ------
    InvalidInputError
        An item without ``=``, an unknown key, a key given twice or a bad value (the message
        names ``option``, the item and the allowed keys or values).
    """
    options: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition('=')
        key = key.strip()
        if not sep or not key:
            raise InvalidInputError(
                f'{option} {item!r}: expected KEY=VALUE, e.g. {option} tau_c_s=0.002; '
                f'keys: {_allowed()}'
            )
        spec = design_spec(key, what=f'{option} {item}')
        field = design_field(spec)
        if field in options:
            raise InvalidInputError(f'{option} {field} is given twice; give each key once')
        options[field] = parse_value(spec, text, what=f'{option} {item}')
    DesignOptions.from_mapping(options)  # the dataclass takes them (a test keeps both in step)
    return options


def design_launch_values(values: Mapping[str, str]) -> dict[str, Any]:
    """The design options of the launch arguments ``design.KEY`` that are set (not empty).

    ``values`` maps launch argument names to their text (other names are ignored).

    Raises
    ------
    InvalidInputError
        A bad value (the message names the argument as ``design.KEY:=VALUE``).
    """
    options: dict[str, Any] = {}
    for spec in DESIGN_SPECS:
        text = values.get(spec.name, '')
        if text.strip():
            options[design_field(spec)] = parse_value(spec, text, what=f'{spec.name}:={text}')
    return options


def load_parameter_overlay(path: str | Path) -> dict[str, dict[str, Any]]:
    """The parameters of a ROS parameter file, by node, checked against the tables.

    Node keys may be ``/platform/<node>``, ``<node>`` or ``/**`` (a ``/**`` value goes to every
    node whose table has that parameter); values in the file take the nested form of the installed
    ``config/*.yaml`` (``design: {tau_c_s: 0.002}``). ``use_sim_time`` is left to the launcher.

    Returns
    -------
    dict
        Node name -> {dotted parameter name: value}.

    Raises
    ------
    InvalidInputError
        The file cannot be read, is not a parameter file, or a value does not fit its node's table
        (every problem is listed, each naming the file, the node and the parameter).
    """
    from micro_platform_control.params.generate import check_parameter_file, flatten

    p = Path(path).expanduser()
    problems = check_parameter_file(p)
    if problems:
        raise InvalidInputError('; '.join(problems))
    data = yaml.safe_load(p.read_text(encoding='utf-8'))
    overlay: dict[str, dict[str, Any]] = {}
    for key, section in data.items():
        values = {
            k: v for k, v in flatten(section['ros__parameters']).items() if k != 'use_sim_time'
        }
        node = str(key).rstrip('/').rsplit('/', 1)[-1]
        targets = TABLES if node == '**' else (node,)
        for target in targets:
            names = set(TABLES[target].names)
            mine = {k: v for k, v in values.items() if node != '**' or k in names}
            if mine:
                overlay.setdefault(target, {}).update(mine)
    return overlay
