"""The project's own message types (micro_platform_interfaces) for the bag writer's type store.

The rosbags type store knows the standard Jazzy messages only. The definitions of ours are read
from the installed ``.msg`` files of micro_platform_interfaces
(``share/micro_platform_interfaces/msg`` under an ``AMENT_PREFIX_PATH`` entry or this interpreter's
prefix, as colcon and scripts/setup.sh install them), or from the source tree when running from it,
so the bag's schema is the interface package's text.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

__all__ = ['INTERFACES_PACKAGE', 'interface_msg_dirs', 'register_project_types']

INTERFACES_PACKAGE = 'micro_platform_interfaces'


def interface_msg_dirs() -> list[Path]:
    """Directories that may hold the package's ``msg/*.msg``, most specific first."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p] + [
        sys.prefix
    ]
    dirs = [Path(p) / 'share' / INTERFACES_PACKAGE / 'msg' for p in prefixes]
    dirs.append(
        Path(__file__).resolve().parents[3] / INTERFACES_PACKAGE / 'msg'
    )  # src/ in the source tree
    return dirs


def register_project_types(store: Any) -> list[str]:
    """Add every message of micro_platform_interfaces found on disk to a rosbags type store.

    Returns the type names added (empty when the package is not installed; the writer then reports
    an unknown type for a topic that needs one).
    """
    from rosbags.typesys import get_types_from_msg

    for directory in interface_msg_dirs():
        files = sorted(directory.glob('*.msg')) if directory.is_dir() else []
        if not files:
            continue
        types: dict[str, Any] = {}
        for f in files:
            types.update(
                get_types_from_msg(
                    f.read_text(encoding='utf-8'), f'{INTERFACES_PACKAGE}/msg/{f.stem}'
                )
            )
        store.register(types)
        return sorted(types)
    return []
