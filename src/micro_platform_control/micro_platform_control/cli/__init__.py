"""The ``micro-platform`` command line (SPEC section 5).

Each subcommand is one module in this package that defines::

    COMMAND: str                      # the subcommand name
    HELP: str                         # one line for the overview
    DESCRIPTION: str                  # the --help text (may hold examples)
    def add_arguments(parser) -> None
    def run(args) -> int              # exit status

Modules are discovered automatically, so adding a subcommand touches no other file. Errors that the
project raises on purpose (:class:`~micro_platform_control.errors.MicroPlatformError`) and bad
files end the command with one line on stderr and a non-zero exit status, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
from types import ModuleType
from typing import Sequence

from micro_platform_control.errors import MicroPlatformError

__all__ = ['main', 'build_parser']

_EPILOG = """\
typical session:
  micro-platform run --controller hinf --out bags/hinf      # simulate the paper's steps through the node graph
  micro-platform analyze bags/hinf --plots reports/         # overshoot, settling time, Index, plots
  micro-platform table2                                     # the paper's Table II beside ours

units: SI everywhere (m, rad, V, s) unless an option says otherwise.
"""  # noqa: E501


def _subcommand_modules() -> list[ModuleType]:
    modules = []
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith('_'):
            continue
        module = importlib.import_module(f'{__name__}.{info.name}')
        if hasattr(module, 'COMMAND') and hasattr(module, 'run'):
            modules.append(module)
    return modules


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every discovered subcommand."""
    parser = argparse.ArgumentParser(
        prog='micro-platform',
        description='Control, simulate, record and analyse the dual-stage 3-DOF micro parallel '
        'positioning platform (fine stage: PID, mixed-sensitivity H2 and H-infinity laws).',
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND')
    subparsers.required = True
    for module in _subcommand_modules():
        sub = subparsers.add_parser(
            module.COMMAND,
            help=module.HELP.replace('%', '%%'),  # argparse formats help with %
            description=getattr(module, 'DESCRIPTION', module.HELP),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(sub)
        sub.set_defaults(_run=module.run, _command=module.COMMAND)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args))
    except MicroPlatformError as exc:
        print(f'micro-platform {args._command}: error: {exc}', file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(
            f'micro-platform {args._command}: error: {exc.strerror}: {exc.filename}',
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print(f'micro-platform {args._command}: interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our output went away (e.g. `| head`): not an error of ours; silence the
        # final flush
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())
