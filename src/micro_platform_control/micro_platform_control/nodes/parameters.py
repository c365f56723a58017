"""rclpy side of the parameter tables (:mod:`micro_platform_control.params`): declare, read,
validate.

* :func:`declare_parameters` declares every parameter of a table with a ``ParameterDescriptor``:
  the description with its unit and constraints, ``read_only``,
  ``FloatingPointRange``/``IntegerRange`` for scalar numbers (rclpy enforces them; arrays and
  choices are checked by :func:`validate`). The values given at start (``--ros-args -p``, parameter
  files) are then validated as a whole: a bad one stops the node with
  :class:`~micro_platform_control.errors.InvalidInputError` naming it.
* :func:`install_validation` adds the on-set callback: every set is checked by the table (type,
  NaN/Inf, range, choices, length, the table's cross rule on the complete values) and then by the
  node's own rule, if any; a refusal carries the reason and leaves every value unchanged. A whole
  number set on a float parameter (``ros2 param set ... stale_timeout_s 1``) is taken as that float
  (a pre-set callback); any other type change is refused by rclpy itself ("Wrong parameter type",
  in the answer for that parameter).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Mapping
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from micro_platform_control.errors import InvalidInputError
from micro_platform_control.params.schema import NodeSchema, ParameterSpec, check_value, validate

__all__ = [
    'descriptor',
    'declare_parameters',
    'validated_values',
    'parameter_values',
    'install_validation',
]

_TYPES = {
    'bool': Parameter.Type.BOOL,
    'int': Parameter.Type.INTEGER,
    'float': Parameter.Type.DOUBLE,
    'str': Parameter.Type.STRING,
    'bool[]': Parameter.Type.BOOL_ARRAY,
    'int[]': Parameter.Type.INTEGER_ARRAY,
    'float[]': Parameter.Type.DOUBLE_ARRAY,
    'str[]': Parameter.Type.STRING_ARRAY,
}


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The rclpy descriptor of ``spec`` (what ``ros2 param describe`` shows)."""
    unit = f' ({spec.unit})' if spec.unit else ''
    when = {
        'dynamic': 'settable at run time',
        'read-only': 'read-only',
        'next configure': 'takes effect at the next configure',
    }[spec.mutability_text()]
    out = ParameterDescriptor(
        name=spec.name,
        type=int(_TYPES[spec.type].value),
        description=f'{spec.description}{unit}; {when}',
        additional_constraints=spec.constraint_text(),
        read_only=spec.read_only,
    )
    if spec.range is not None and spec.type == 'float':
        out.floating_point_range = [
            FloatingPointRange(
                from_value=float(spec.range[0]), to_value=float(spec.range[1]), step=0.0
            )
        ]
    elif spec.range is not None and spec.type == 'int':
        out.integer_range = [
            IntegerRange(from_value=int(spec.range[0]), to_value=int(spec.range[1]), step=1)
        ]
    return out


def _plain(value: Any) -> Any:
    """rclpy hands arrays over as ``array.array`` or lists; the tables compare lists."""
    if isinstance(value, (str, bytes, bool, int, float)) or value is None:
        return value
    return list(value)


def parameter_values(node: Node, schema: NodeSchema) -> dict[str, Any]:
    """The node's current values of the table's parameters."""
    return {name: _plain(node.get_parameter(name).value) for name in schema.names}


#: Start-up values that rclpy refused at declaration (wrong type, out of a descriptor's range), per
#: node: name -> reason. The parameter is declared at its default instead; the reason stays until a
#: set succeeds.
_START_PROBLEMS: weakref.WeakKeyDictionary[Node, dict[str, str]] = weakref.WeakKeyDictionary()


def declare_parameters(node: Node, schema: NodeSchema, *, check: bool = True) -> dict[str, Any]:
    """Declare ``schema`` on ``node`` and return the values in force (start-up overrides applied).

    A start-up value that rclpy itself refuses at declaration (wrong type, outside a descriptor's
    range) does not end the process with rclpy's exception: the parameter is declared at its
    default and the table's reason is kept for :func:`validated_values`. ``check=False`` leaves the
    check of the start-up values to :func:`validated_values` (a lifecycle node checks them in
    ``configure``, so that a bad value is a failed transition).

    Raises
    ------
    InvalidInputError
        ``check=True`` and a start-up value the table refuses (the message names the parameter and
        the value).
    """
    problems = _START_PROBLEMS.setdefault(node, {})
    for spec in schema.parameters:
        default = list(spec.default) if spec.is_array else spec.default
        try:
            node.declare_parameter(spec.name, default, descriptor(spec))
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            # rclpy keeps the start-up values in _parameter_overrides (no public accessor in Jazzy)
            given = getattr(node, '_parameter_overrides', {}).get(spec.name)
            value = _plain(given.value) if given is not None else None
            problems[spec.name] = check_value(spec, value) or f'parameter {spec.name}: {exc}'
            node.declare_parameter(spec.name, default, descriptor(spec), ignore_override=True)
    return validated_values(node, schema) if check else parameter_values(node, schema)


def validated_values(node: Node, schema: NodeSchema) -> dict[str, Any]:
    """The node's values of the table, checked as a whole (InvalidInputError naming the parameter
    and value, a refused start-up value first)."""
    refused = [
        reason for name, reason in _START_PROBLEMS.get(node, {}).items() if name in schema.names
    ]
    if refused:
        raise InvalidInputError('; '.join(refused))
    values = parameter_values(node, schema)
    problem = validate(schema, values, complete=values)
    if problem:
        raise InvalidInputError(problem)
    return values


def install_validation(
    node: Node,
    schema: NodeSchema,
    *,
    check: Callable[[Mapping[str, Any], Mapping[str, Any]], str] | None = None,
) -> None:
    """Validate every set of ``node``'s parameters against ``schema`` (module docstring).

    ``check(changed, complete)`` is the node's own rule (``''`` to accept): ``changed`` holds the
    new values of the table's parameters being set, ``complete`` all of them as they would be after
    the set. Parameters outside the table (``use_sim_time``) are left to rclpy.
    """

    def on_set(params: list[Parameter]) -> SetParametersResult:
        changed = {p.name: _plain(p.value) for p in params if p.name in schema.names}
        if not changed:
            return SetParametersResult(successful=True)
        complete = {**parameter_values(node, schema), **changed}
        problem = validate(schema, changed, complete=complete)
        if not problem and check is not None:
            problem = check(changed, complete)
        if problem:
            return SetParametersResult(successful=False, reason=f'{problem}; nothing was changed')
        return SetParametersResult(successful=True)

    floats = {spec.name for spec in schema.parameters if spec.element_type == 'float'}

    def whole_numbers_as_floats(params: list[Parameter]) -> list[Parameter]:
        """``ros2 param set ... rate 5`` means 5.0: rclpy would refuse the int for a float
        parameter."""
        out = []
        for p in params:
            if p.name in floats and p.type_ == Parameter.Type.INTEGER:
                p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
            elif p.name in floats and p.type_ == Parameter.Type.INTEGER_ARRAY:
                p = Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in p.value])
            out.append(p)
        return out

    def forget_refused_start_values(params: list[Parameter]) -> None:
        for p in params:
            _START_PROBLEMS.get(node, {}).pop(p.name, None)

    node.add_pre_set_parameters_callback(whole_numbers_as_floats)
    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(forget_refused_start_values)
