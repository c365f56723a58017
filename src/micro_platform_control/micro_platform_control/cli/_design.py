"""The design options of the laws on the command line, from the fine controller's parameter table.

One helper for every subcommand that designs laws (``run``, ``synth``, ``table2``): a repeatable
``--design KEY=VALUE`` for every option, and optional shortcut flags (``--tau-c-s 0.002``) for a
few, each typed, ranged and documented by its row of
:data:`~micro_platform_control.params.tables.FINE_CONTROLLER`. The values are checked by
:mod:`micro_platform_control.params.overrides` (the same rules as the launch arguments and
parameter files): a bad one ends the command with one line naming the key and what is allowed.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

from micro_platform_control.errors import InvalidInputError
from micro_platform_control.params.overrides import (
    DESIGN_SPECS,
    design_assignments,
    design_field,
    design_option_help,
    design_spec,
    parse_value,
)

__all__ = ['add_design_arguments', 'design_options']

#: The subcommands' shortcut flags for the options tuned most (``--tau-c-s`` etc.).
COMMON_SHORTCUTS = ('tau_c_s', 'derivative_filter_n', 'hinf_gamma_factor')


def _flag(field: str) -> str:
    return '--' + field.replace('_', '-')


def _dest(field: str) -> str:
    return f'design_flag_{field}'


def add_design_arguments(
    parser: argparse.ArgumentParser, *, shortcuts: Sequence[str] = (), note: str = ''
) -> None:
    """Add ``--design KEY=VALUE`` (repeatable) and a flag for each field in ``shortcuts``.

    ``note`` ends the help of ``--design`` (what the command does by default).
    """
    keys = '; '.join(f'{design_field(spec)}: {design_option_help(spec)}' for spec in DESIGN_SPECS)
    parser.add_argument(
        '--design',
        action='append',
        default=[],
        metavar='KEY=VALUE',
        help='a design option of the laws, the fine_controller\'s parameter design.KEY (repeat '
        'for more; arrays as 1,2,3,4; `micro-platform params fine_controller` shows the table). '
        f'Keys: {keys}.{" " + note if note else ""}',
    )
    for field in shortcuts:
        spec = design_spec(field)
        parser.add_argument(
            _flag(field),
            dest=_dest(field),
            default=None,
            metavar=spec.unit.upper() if spec.unit else 'VALUE',
            help=f'the same as --design {field}=VALUE: {design_option_help(spec)}',
        )


def design_options(args: argparse.Namespace) -> dict[str, Any]:
    """The design options given (``{field: value}``; the fields left out keep their defaults).

    Raises
    ------
    InvalidInputError
        A bad ``--design`` item or shortcut value, or a field given both ways.
    """
    options = design_assignments(args.design)
    for name, text in vars(args).items():
        if not name.startswith('design_flag_') or text is None:
            continue
        field = name[len('design_flag_') :]
        flag = _flag(field)
        if field in options:
            raise InvalidInputError(
                f'{flag} and --design {field}=... set the same option; give one of them'
            )
        options[field] = parse_value(design_spec(field), text, what=f'{flag} {text}')
    return options
