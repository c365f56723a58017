"""Parameter schema (ROS-free): one table per node drives declaration, validation, the YAML and the
docs.

A node's parameters are a :class:`NodeSchema`: a tuple of :class:`ParameterSpec` (name, type,
default, unit, description, range or choices, read-only, dynamic). From it come

* the rclpy declaration (``micro_platform_control.nodes.parameters``: a ``ParameterDescriptor``
  with the description and unit, ``FloatingPointRange``/``IntegerRange`` for scalars,
  ``read_only``),
* the validation of values (:func:`validate`, used by the node's set-parameters callback, at
  start-up and by ``micro-platform params --check``): wrong type, NaN/Inf, out of range, an unknown
  choice or a wrong array length are refused with a reason that names the parameter and the value,
* the installed YAML ``config/<node>.yaml`` (:func:`yaml_text`) and the parameter tables of
  ``docs/interfaces.md`` (:func:`markdown_table`), both generated and checked by tests.

Dotted names (``design.tau_c_s``) are ROS's nested parameters: the YAML nests them (``design:``
then ``tau_c_s:``), the node sees the dotted name.

Types: ``bool``, ``int``, ``float``, ``str`` and the arrays ``bool[]``, ``int[]``, ``float[]``,
``str[]`` (ROS parameter types; a ``float`` must be written as a float, ``5.0`` not ``5``, since
ROS fixes the type at declaration).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    'TYPES',
    'ParameterSpec',
    'NodeSchema',
    'check_value',
    'validate',
    'yaml_text',
    'markdown_table',
    'format_value',
]

#: The parameter types of ROS 2 that the nodes use.
TYPES = ('bool', 'int', 'float', 'str', 'bool[]', 'int[]', 'float[]', 'str[]')

_PYTHON = {'bool': (bool,), 'int': (int,), 'float': (float,), 'str': (str,)}


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter of a node.

    Attributes
    ----------
    name : str
        Parameter name; dots nest (``design.tau_c_s``).
    type : str
        One of :data:`TYPES`.
    default : object
        Default value (validated against the spec itself at construction; arrays as tuples).
    description : str
        What it does, for ``ros2 param describe`` and the docs (without the unit).
    unit : str
        SI unit (``s``, ``Hz``, ``V``, ``m``, ...) or ``''`` for none.
    range : tuple of float, optional
        Inclusive ``(low, high)``; for arrays it applies to each element.
    choices : tuple, optional
        Allowed values (for arrays: of each element).
    length : int, optional
        Arrays: the exact number of elements.
    read_only : bool
        Cannot be set after start (rclpy refuses it).
    dynamic : bool
        Takes effect at once when set while the node runs (otherwise: read-only, or applied at the
        next configure, as the description says).
    """

    name: str
    type: str
    default: Any
    description: str
    unit: str = ''
    range: tuple[float, float] | None = None
    choices: tuple[Any, ...] | None = None
    length: int | None = None
    read_only: bool = True
    dynamic: bool = False

    def __post_init__(self) -> None:
        if self.type not in TYPES:
            raise ValueError(f'parameter {self.name}: type {self.type!r} is not one of {TYPES}')
        if self.type.endswith('[]'):
            object.__setattr__(self, 'default', tuple(self.default))
            if not self.default:
                raise ValueError(
                    f'parameter {self.name}: an array default cannot be empty (ROS infers the '
                    'type)'
                )
        if self.read_only and self.dynamic:
            raise ValueError(f'parameter {self.name}: read_only and dynamic exclude each other')
        problem = check_value(self, self.default)
        if problem:
            raise ValueError(f'default of {problem}')

    @property
    def is_array(self) -> bool:
        return self.type.endswith('[]')

    @property
    def element_type(self) -> str:
        return self.type[:-2] if self.is_array else self.type

    def constraint_text(self) -> str:
        """The range, choices and length in words ('' for none)."""
        parts = []
        if self.range is not None:
            parts.append(f'{_num(self.range[0])}..{_num(self.range[1])}')
        if self.choices is not None:
            parts.append(' | '.join(str(c) for c in self.choices))
        if self.length is not None:
            parts.append(f'{self.length} values')
        return ', '.join(parts)

    def mutability_text(self) -> str:
        """``read-only``, ``dynamic`` or ``next configure``."""
        return 'read-only' if self.read_only else 'dynamic' if self.dynamic else 'next configure'


@dataclass(frozen=True)
class NodeSchema:
    """The parameter table of one node.

    Attributes
    ----------
    node : str
        Node name (the executable's name).
    summary : str
        One line for the YAML header and the docs.
    parameters : tuple of ParameterSpec
        In the order of the YAML and the docs; names unique.
    check : callable, optional
        Cross-parameter rule: ``check(values) -> reason`` ('' when the values fit together), run by
        :func:`validate` after the per-parameter checks on the complete set of values.
    """

    node: str
    summary: str
    parameters: tuple[ParameterSpec, ...]
    check: Callable[[Mapping[str, Any]], str] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        names = [p.name for p in self.parameters]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f'node {self.node}: parameter(s) {dup} listed twice')

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    def spec(self, name: str) -> ParameterSpec:
        """The spec of ``name`` (KeyError naming the known ones)."""
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(f'{self.node} has no parameter {name!r}; known: {", ".join(self.names)}')

    def defaults(self) -> dict[str, Any]:
        """Name -> default (arrays as lists, as rclpy hands them over)."""
        return {p.name: list(p.default) if p.is_array else p.default for p in self.parameters}

    def with_prefix(self, prefix: str) -> dict[str, Any]:
        """The defaults of the parameters under ``prefix`` (e.g. ``'design.'``), keyed without
        it."""
        return {k[len(prefix) :]: v for k, v in self.defaults().items() if k.startswith(prefix)}


def _num(v: float) -> str:
    return f'{v:g}'


def _type_ok(kind: str, value: Any) -> bool:
    if kind == 'float':
        return isinstance(value, float)
    if kind == 'int':
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, _PYTHON[kind])


def _element_problem(spec: ParameterSpec, value: Any, where: str) -> str:
    kind = spec.element_type
    if not _type_ok(kind, value):
        hint = (
            ' (write floats with a decimal point, e.g. 5.0)'
            if kind == 'float' and isinstance(value, int) and not isinstance(value, bool)
            else ''
        )
        return f'{where} = {value!r} must be of type {kind}{hint}'
    if kind == 'float' and not math.isfinite(value):
        return f'{where} = {value!r} must be finite'
    if spec.range is not None and not (spec.range[0] <= value <= spec.range[1]):
        unit = f' {spec.unit}' if spec.unit else ''
        return f'{where} = {value!r} is outside {_num(spec.range[0])}..{_num(spec.range[1])}{unit}'
    if spec.choices is not None and value not in spec.choices:
        return f'{where} = {value!r} is not one of {", ".join(repr(c) for c in spec.choices)}'
    return ''


def check_value(spec: ParameterSpec, value: Any) -> str:
    """The reason ``value`` is not valid for ``spec`` ('' when it is).

    The reason starts with ``parameter <name>`` and shows the value (NaN and Inf are refused for
    every float).
    """
    where = f'parameter {spec.name}'
    if not spec.is_array:
        return _element_problem(spec, value, where)
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        return f'{where} = {value!r} must be a list of {spec.element_type}'
    items = list(value)
    if spec.length is not None and len(items) != spec.length:
        return f'{where} = {items!r} must have {spec.length} values, not {len(items)}'
    for i, item in enumerate(items):
        problem = _element_problem(spec, item, f'{where}[{i}]')
        if problem:
            return problem
    return ''


def validate(
    schema: NodeSchema, values: Mapping[str, Any], *, complete: Mapping[str, Any] | None = None
) -> str:
    """The reason ``values`` cannot be set on ``schema``'s node ('' when they can).

    Parameters
    ----------
    schema : NodeSchema
    values : mapping of str to object
        The values to set (names of the table; an unknown name is refused).
    complete : mapping, optional, keyword-only
        The node's current values, which ``values`` update, for the cross-parameter rule
        (default: the table's defaults).

    Returns
    -------
    str
        '' or one line naming the parameter and the value.
    """
    for name, value in values.items():
        try:
            spec = schema.spec(name)
        except KeyError as exc:
            return str(exc.args[0])
        problem = check_value(spec, value)
        if problem:
            return problem
    if schema.check is not None:
        merged = {**(schema.defaults() if complete is None else dict(complete)), **values}
        return schema.check(merged)
    return ''


def format_value(value: Any) -> str:
    """``value`` as YAML that ROS reads back with the same type (floats keep a decimal point)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        if 'e' in text and '.' not in text:
            mantissa, exponent = text.split('e')
            text = f'{mantissa}.0e{exponent}'
        return text
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, Sequence):
        return '[' + ', '.join(format_value(v) for v in value) + ']'
    raise TypeError(f'cannot write {value!r} as a parameter value')


def _comment(spec: ParameterSpec) -> str:
    unit = f' ({spec.unit})' if spec.unit else ''
    constraint = spec.constraint_text()
    extra = f'; {constraint}' if constraint else ''
    return f'{spec.description}{unit}{extra}; {spec.mutability_text()}'


def yaml_text(schema: NodeSchema, *, namespace: str = '/platform', generator: str = '') -> str:
    """The node's parameter file: every parameter at its default, one comment each (description,
    unit, range).

    Dotted names are written nested. ``generator`` names the command that made the file (first
    line).
    """
    lines = [f'# {schema.node}: {schema.summary}']
    if generator:
        lines.append(
            f'# Generated by `{generator}` from the parameter table; edit the table, not this '
            'file.'
        )
    lines.append(
        '# SI units; floats keep their decimal point (ROS fixes a parameter\'s type when it is '
        'declared).'
    )
    lines += [f'{namespace}/{schema.node}:', '  ros__parameters:']
    if not schema.parameters:
        lines[-1] += ' {}'
        return '\n'.join(lines) + '\n'
    opened: list[str] = []
    for spec in schema.parameters:
        *groups, leaf = spec.name.split('.')
        common = 0
        while common < min(len(opened), len(groups)) and opened[common] == groups[common]:
            common += 1
        opened = opened[:common]
        for group in groups[common:]:
            lines.append('    ' + '  ' * len(opened) + f'{group}:')
            opened.append(group)
        indent = '    ' + '  ' * len(opened)
        lines.append(f'{indent}{leaf}: {format_value(spec.default)}  # {_comment(spec)}')
    return '\n'.join(lines) + '\n'


def markdown_table(schema: NodeSchema) -> str:
    """The node's parameters as a Markdown table (name, type, default, unit, range, when,
    description)."""

    def cell(text: str) -> str:
        return text.replace('|', '\\|')

    rows = [
        f'**{schema.node}**: {schema.summary}',
        '',
        '| name | type | default | unit | range / choices | set | description |',
        '|---|---|---|---|---|---|---|',
    ]
    for p in schema.parameters:
        rows.append(
            f'| `{p.name}` | {p.type} | `{cell(format_value(p.default))}` | {p.unit or "-"} | '
            f'{cell(p.constraint_text()) or "-"} | {p.mutability_text()} | {cell(p.description)} |'
        )
    return '\n'.join(rows) + '\n'
