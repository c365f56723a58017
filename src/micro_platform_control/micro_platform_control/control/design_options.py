"""The design options of the fine controller's laws as one frozen dataclass.

The fine_controller node takes them as the nested parameters ``design.<field>`` (typed, validated
by the parameter table ``micro_platform_control.params.tables.FINE_CONTROLLER``), builds a
:class:`DesignOptions` from them and passes :meth:`DesignOptions.as_kwargs` to
:func:`~micro_platform_control.control.laws.design_laws`. The defaults are those of
:data:`~micro_platform_control.control.laws.DEFAULT_OPTIONS` (a test checks that they agree).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from micro_platform_control.control.defaults import (
    DEFAULT_DERIVATIVE_FILTER_N,
    DEFAULT_GAMMA_FACTOR,
    DEFAULT_TAU_C_S,
    DEFAULT_TRACKING_TIME_S,
    ROBUST_PIDF,
    ROBUST_RISE_TIME_S,
)
from micro_platform_control.errors import InvalidInputError

__all__ = ['DesignOptions', 'PARAMETER_PREFIX', 'design_parameters']

#: Prefix of the design options among the fine_controller's parameters.
PARAMETER_PREFIX = 'design.'


@dataclass(frozen=True)
class DesignOptions:
    """Options of :func:`~micro_platform_control.control.laws.design_laws`.

    Attributes
    ----------
    tau_c_s : float
        SIMC closed-loop time constant of the PID (s).
    derivative_filter_n : float
        Derivative filter ratio N = tau_D / tau_F of the PID.
    integral_rule : str
        ``tau1`` (the paper) or ``simc``.
    tracking_time_s : float
        Anti-windup back-calculation time constant of every law (s).
    hinf_gamma_factor : float
        The H-infinity law uses gamma = factor x the optimal gamma.
    ff_delay_samples : int
        Computation delay (samples) the feedforward laws are designed for: 0 in lockstep, 1 in real
        time.
    ff_substeps : int
        Sub-steps of the feedforward's inverse-model integration per sample.
    ff_voltage_budget : float
        Largest feedforward voltage excursion about the bias (V).
    robust_rise_time_s : float
        Duration of the robust law's minimum-jerk reference (s).
    robust_pidf : tuple of 4 float
        The robust law's parallel PIDF gains (kp, ki, kd, tf).
    """

    tau_c_s: float = DEFAULT_TAU_C_S
    derivative_filter_n: float = DEFAULT_DERIVATIVE_FILTER_N
    integral_rule: str = 'tau1'
    tracking_time_s: float = DEFAULT_TRACKING_TIME_S
    hinf_gamma_factor: float = DEFAULT_GAMMA_FACTOR
    ff_delay_samples: int = 1
    ff_substeps: int = 4
    ff_voltage_budget: float = 4.5
    robust_rise_time_s: float = ROBUST_RISE_TIME_S
    robust_pidf: tuple[float, float, float, float] = ROBUST_PIDF

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> DesignOptions:
        """Options from ``{field: value}`` (e.g. ``micro-platform run --design KEY=VALUE``);
        unknown fields refused.

        Raises
        ------
        InvalidInputError
            Naming the unknown field(s) and the known ones.
        """
        unknown = sorted(set(values) - set(cls.field_names()))
        if unknown:
            raise InvalidInputError(
                f'unknown design option(s) {unknown}; known: {", ".join(cls.field_names())}'
            )
        return cls(**{k: _typed(k, v, getattr(_DEFAULTS, k)) for k, v in values.items()})

    @classmethod
    def from_parameters(
        cls, parameters: Mapping[str, Any], *, prefix: str = PARAMETER_PREFIX
    ) -> DesignOptions:
        """Options from node parameters named ``<prefix><field>`` (other names are ignored)."""
        return cls.from_mapping(
            {k[len(prefix) :]: v for k, v in parameters.items() if k.startswith(prefix)}
        )

    def as_kwargs(self) -> dict[str, Any]:
        """``design_laws(**options.as_kwargs())`` (hashable values: the law cache keys on them)."""
        return dataclasses.asdict(self) | {'robust_pidf': tuple(self.robust_pidf)}

    def parameters(
        self, *, prefix: str = PARAMETER_PREFIX, only: Iterable[str] | None = None
    ) -> dict[str, Any]:
        """As node parameters ``{'design.tau_c_s': ..., ...}`` (arrays as lists); ``only``: these
        fields."""
        keep = set(self.field_names() if only is None else only)
        return {
            f'{prefix}{k}': (list(v) if isinstance(v, tuple) else v)
            for k, v in self.as_kwargs().items()
            if k in keep
        }


_DEFAULTS = DesignOptions()


def _typed(name: str, value: Any, default: Any) -> Any:
    """``value`` with the type of the field's default (YAML and hand-typed text write 1 for 1.0);
    InvalidInputError if impossible."""
    try:
        if isinstance(default, tuple):
            if isinstance(value, (str, bytes)):
                raise TypeError(name)
            return tuple(float(v) for v in value)
        if isinstance(default, bool) or isinstance(default, str):
            if not isinstance(value, type(default)):
                raise TypeError(name)
            return value
        if isinstance(default, int):
            if isinstance(value, bool) or float(value) != int(value):
                raise TypeError(name)
            return int(value)
        if isinstance(value, bool):
            raise TypeError(name)
        return float(value)
    except (TypeError, ValueError, OverflowError):
        raise InvalidInputError(
            f'design option {name} = {value!r} must be a {type(default).__name__} like {default!r}'
        ) from None


def design_parameters(
    options: Mapping[str, Any], *, prefix: str = PARAMETER_PREFIX
) -> dict[str, Any]:
    """The fine_controller parameters ``design.<field>`` for the options given (``{'tau_c_s':
    0.002}`` -> ``{'design.tau_c_s': 0.002}``), typed like the fields; InvalidInputError on an
    unknown field or a bad type."""
    return DesignOptions.from_mapping(options).parameters(prefix=prefix, only=options.keys())
