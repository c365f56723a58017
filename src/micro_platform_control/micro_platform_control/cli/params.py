"""``micro-platform params``: the nodes' parameter tables, the files generated from them, and file
checks."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from micro_platform_control.errors import InvalidInputError

COMMAND = 'params'
HELP = (
    'parameter tables of the nodes: show them, write config/*.yaml and the docs, check a '
    'parameter file'
)
DESCRIPTION = """\
Every node's parameters come from one table (name, type, default, unit, range or choices, read-only or
dynamic). The table drives the node's declaration and validation, the installed config/<node>.yaml of
micro_platform_bringup and the parameter section of docs/interfaces.md; this command prints and writes those.

examples:
  micro-platform params                                  # the nodes and their parameter counts
  micro-platform params fine_controller                  # the table, as in the docs
  micro-platform params fine_controller --yaml           # the installed parameter file
  micro-platform params --write                          # regenerate config/*.yaml and docs/interfaces.md
  micro-platform params --check my_params.yaml           # validate a parameter file before a launch

Checks refuse wrong types (write floats as 5.0), NaN/Inf, values out of range, unknown choices and names.
"""  # noqa: E501


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        'node', nargs='?', help='a node name (fine_controller, plant_simulator, ...)'
    )
    parser.add_argument(
        '--yaml', action='store_true', help="print the node's parameter file instead of its table"
    )
    parser.add_argument(
        '--write',
        action='store_true',
        help='write src/micro_platform_bringup/config/*.yaml and the tables of docs/interfaces.md '
        'under --root',
    )
    parser.add_argument(
        '--root', type=Path, default=Path('.'), help='repository root for --write (default: .)'
    )
    parser.add_argument(
        '--check',
        type=Path,
        metavar='FILE',
        help='validate a ROS parameter file against the tables; exit 1 if a value does not fit',
    )


def run(args: argparse.Namespace) -> int:
    from micro_platform_control.params import generate
    from micro_platform_control.params.schema import markdown_table
    from micro_platform_control.params.tables import TABLES, table

    if args.check is not None:
        problems = generate.check_parameter_file(args.check)
        for line in problems:
            print(line, file=sys.stderr)
        if not problems:
            print(f'{args.check}: every value fits its node\'s table')
        return 1 if problems else 0
    if args.write:
        config_dir, docs = args.root / generate.CONFIG_DIR, args.root / generate.DOCS_FILE
        if not config_dir.is_dir() or not docs.is_file():
            raise InvalidInputError(
                f'{args.root.resolve()} is not the repository root (no {generate.CONFIG_DIR} '
                f'or {generate.DOCS_FILE}); run from it or pass --root'
            )
        for node in TABLES:
            (config_dir / f'{node}.yaml').write_text(generate.config_text(node), encoding='utf-8')
        docs.write_text(
            generate.with_docs_section(docs.read_text(encoding='utf-8')), encoding='utf-8'
        )
        print(f'wrote {len(TABLES)} files in {config_dir} and the parameter tables of {docs}')
        return 0
    if args.node is None:
        for name, t in TABLES.items():
            print(f'{name:16s} {len(t.parameters):3d} parameters  {t.summary}')
        return 0
    try:
        schema = table(args.node)
    except KeyError as exc:
        raise InvalidInputError(str(exc.args[0])) from None
    print(generate.config_text(args.node) if args.yaml else markdown_table(schema), end='')
    return 0
