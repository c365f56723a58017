"""Gains files: discrete laws written by ``micro-platform autotune`` and loaded by the fine
controller.

A gains file is YAML (JSON is valid YAML too)::

    format: micro_platform_gains/1
    created_by: micro-platform autotune 0.1.0
    plant: {natural_frequency_rad_s: ..., damping_ratio: ..., dc_gain: [[...], ...]}   # what the laws were designed for
    laws:
      <name>:
        dt_s: 0.001
        a: [[...]]   b: [[...]]   c: [[...]]   d: [[...]]
        b_ref: [[...]]  d_ref: [[...]]  ref_init: [[...]]      # optional, two-degree-of-freedom laws
        antiwindup_gain: [[...]]                               # optional
        info: {...}                                            # free-form design data

Every matrix is checked for shape and finiteness when loaded (by :class:`DiscreteLaw` itself); a
file that is not YAML, has the wrong format tag, or holds a bad matrix raises
:class:`ControllerError` naming the law and the field.
"""  # noqa: E501

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from micro_platform_control.control.runtime import DiscreteLaw
from micro_platform_control.errors import ControllerError

__all__ = ['FORMAT', 'save_laws', 'load_laws']

FORMAT = 'micro_platform_gains/1'
_MATRICES = ('a', 'b', 'c', 'd', 'b_ref', 'd_ref', 'ref_init', 'antiwindup_gain')


def _plain(value: Any) -> Any:
    """YAML-safe plain Python (lists, floats, str) from numpy values and nested mappings."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def save_laws(
    path: str | Path,
    laws: Mapping[str, DiscreteLaw],
    *,
    plant: Mapping[str, Any] | None = None,
    created_by: str = 'micro-platform',
) -> Path:
    """Write ``laws`` (and what they were designed for) to a gains file; returns the path."""
    entries: dict[str, Any] = {}
    field_names = {f.name for f in dataclasses.fields(DiscreteLaw)}
    for name, law in laws.items():
        entry: dict[str, Any] = {'dt_s': float(law.dt_s)}
        for key in _MATRICES:
            if key in field_names and getattr(law, key) is not None:
                entry[key] = _plain(np.asarray(getattr(law, key)))
        entry['info'] = _plain(dict(law.info))
        entries[name] = entry
    doc = {
        'format': FORMAT,
        'created_by': created_by,
        'plant': _plain(dict(plant or {})),
        'laws': entries,
    }
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(yaml.safe_dump(doc, sort_keys=False, width=120))
    return out


def load_laws(path: str | Path) -> dict[str, DiscreteLaw]:
    """Read a gains file written by :func:`save_laws`.

    Raises
    ------
    ControllerError
        If the file is missing, not YAML, of another format, or holds an invalid law (the message
        names it).
    """
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise ControllerError(f'cannot read gains file {p}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise ControllerError(f'gains file {p} is not valid YAML: {exc}') from None
    if not isinstance(doc, dict) or doc.get('format') != FORMAT:
        raise ControllerError(
            f'gains file {p} is not a {FORMAT} file (format: '
            f'{doc.get("format") if isinstance(doc, dict) else type(doc).__name__!r})'
        )
    laws_doc = doc.get('laws')
    if not isinstance(laws_doc, dict) or not laws_doc:
        raise ControllerError(f'gains file {p} holds no laws')
    field_names = {f.name for f in dataclasses.fields(DiscreteLaw)}
    laws: dict[str, DiscreteLaw] = {}
    for name, entry in laws_doc.items():
        if not isinstance(entry, dict):
            raise ControllerError(f'gains file {p}: law {name!r} is not a mapping')
        kwargs: dict[str, Any] = {'name': str(name)}
        try:
            kwargs['dt_s'] = float(entry['dt_s'])
            for key in _MATRICES:
                if key in entry and key in field_names:
                    kwargs[key] = np.asarray(entry[key], dtype=float)
            for key in ('a', 'b', 'c', 'd'):
                if key not in kwargs:
                    raise KeyError(key)
        except KeyError as exc:
            raise ControllerError(
                f'gains file {p}: law {name!r} lacks field {exc.args[0]!r}'
            ) from None
        except (TypeError, ValueError) as exc:
            raise ControllerError(
                f'gains file {p}: law {name!r} has a malformed matrix: {exc}'
            ) from None
        kwargs['info'] = dict(entry.get('info') or {})
        try:
            laws[str(name)] = DiscreteLaw(**kwargs)
        except ControllerError as exc:
            raise ControllerError(f'gains file {p}: {exc}') from None
    return laws
