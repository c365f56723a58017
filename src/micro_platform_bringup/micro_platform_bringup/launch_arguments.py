"""The launch arguments both launch files share: a parameter file overlay and the design options.

* ``params_file:=FILE``: a ROS parameter file (the form of the installed ``config/*.yaml``) laid
  over the installed files, one section per node (``/platform/<node>``, ``<node>`` or ``/**``);
  checked against the parameter tables before any node starts. The fine_controller's section also
  reaches the fine_controller built inside the inner loop's host, as its ``fine_controller.*``.
* ``design.KEY:=VALUE``: one argument per design option of the laws, generated from the fine
  controller's parameter table (``ros2 launch ... --show-args`` lists each with its type, unit,
  range and default); empty (the default) leaves the option to the file or its default. An
  argument wins over the same option in ``params_file``.

No launch import here: the launch files call :func:`launch_overrides` from their
``OpaqueFunction`` with the arguments' text, and the tests call it without a launch.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from micro_platform_control.control.design_options import PARAMETER_PREFIX
from micro_platform_control.params.overrides import (
    DESIGN_SPECS,
    design_launch_values,
    design_option_help,
    load_parameter_overlay,
)

__all__ = ['PARAMS_FILE', 'OVERRIDE_ARGUMENTS', 'launch_overrides']

#: The design option whose default follows the clock mode (graph.design_for_clock).
_DELAY = f'{PARAMETER_PREFIX}ff_delay_samples'

#: Name of the parameter file argument.
PARAMS_FILE = 'params_file'

#: The shared launch arguments: name -> (default, description shown by ``--show-args``).
OVERRIDE_ARGUMENTS: dict[str, tuple[str, str]] = {
    PARAMS_FILE: (
        '',
        'ROS parameter file laid over the installed config/*.yaml (sections /platform/<node>, '
        'e.g. /platform/fine_controller: {ros__parameters: {design: {tau_c_s: 0.002}}}); checked '
        'against the parameter tables first (micro-platform params --check FILE)',
    ),
    **{
        spec.name: (
            '',
            f'fine_controller {spec.name}: {design_option_help(spec)}; empty: from params_file '
            + (
                'or the clock mode\'s (lockstep 0, real time 1)'
                if spec.name == _DELAY
                else 'or the default'
            ),
        )
        for spec in DESIGN_SPECS
    },
}


def launch_overrides(
    values: Mapping[str, str],
) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The design options and the per-node parameter overlay of the launch arguments ``values``.

    Returns
    -------
    design : dict
        ``{field: value}`` of the design options (``params_file``'s fine_controller ``design.*``,
        then the ``design.*`` arguments over them).
    overlay : dict
        Node name -> {parameter: value} of ``params_file`` (without the fine_controller's
        ``design.*``, which are in ``design``).

    Raises
    ------
    InvalidInputError
        A file or value that does not fit the tables (the message names it).
    """
    path = values.get(PARAMS_FILE, '').strip()
    overlay = load_parameter_overlay(path) if path else {}
    controller = overlay.get('fine_controller', {})
    design = {
        name[len(PARAMETER_PREFIX) :]: controller.pop(name)
        for name in list(controller)
        if name.startswith(PARAMETER_PREFIX)
    }
    design.update(design_launch_values(values))
    return design, overlay
