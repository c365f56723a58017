"""The sine-dwell identification experiment (paper Sec. III.C, Fig. 4) as a pure plan: volts at
time t.

The paper excites the fine actuators with sinusoids of several frequencies (not white noise, "to
ignore the nonlinear property like backlash") and measures the magnitude change and phase delay of
each output. A :class:`SineDwellPlan` says exactly what to apply, one channel at a time::

    for channel in channels:                 # V1, V2, V3 in turn; the others stay at bias
        for f in frequencies_hz:             # in the given order
            settle_cycles + dwell_cycles of  bias + amplitude sin(2 pi f (t - t_start))
            rest_s at bias                   # a quiet gap: lets the response decay, marks the segment

Every segment starts at phase 0, so the voltage is continuous. The experiment node publishes
``volts_at(t)`` on ``fine/voltage_cmd`` (simulator or hardware);
:mod:`~micro_platform_control.analysis.sysid` finds the segments again from the recorded voltages
alone (the rest gaps), not from this plan.
"""  # noqa: E501

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control.errors import InvalidInputError

__all__ = ['DwellSegment', 'SineDwellPlan', 'DEFAULT_FREQUENCIES_HZ']

#: Default frequencies (Hz): a decade below to ~4x above the nominal natural frequency (35.5 Hz).
DEFAULT_FREQUENCIES_HZ: tuple[float, ...] = (2.0, 5.0, 10.0, 20.0, 30.0, 40.0, 60.0, 90.0, 140.0)


@dataclass(frozen=True)
class DwellSegment:
    """One excitation: channel (0..2), frequency (Hz), start, end of settling, end of dwell (s)."""

    channel: int
    frequency_hz: float
    t_start_s: float
    t_settled_s: float
    t_end_s: float


@dataclass(frozen=True)
class SineDwellPlan:
    """Sine-dwell schedule (module docstring).

    Attributes
    ----------
    frequencies_hz : tuple of float
        Excitation frequencies, each > 0.
    amplitude_v : float
        Sine amplitude (V), > 0; ``bias_v +- amplitude_v`` must stay in [voltage_min, voltage_max].
    bias_v : float
        Operating-point voltage of every leg (V).
    dwell_cycles : int
        Cycles per frequency used for the measurement (>= 2).
    settle_cycles : int
        Cycles before them, for the transient to decay (>= 0).
    rest_s : float
        Gap at bias after each segment (s), > 0.
    lead_s : float
        Time at bias before the first segment (s).
    channels : tuple of int
        Channels excited, in order (0 = V1).
    voltage_min, voltage_max : float
        Amplifier range (V).
    """

    frequencies_hz: tuple[float, ...] = DEFAULT_FREQUENCIES_HZ
    amplitude_v: float = 0.5
    bias_v: float = 5.0
    dwell_cycles: int = 6
    settle_cycles: int = 3
    rest_s: float = 0.05
    lead_s: float = 0.05
    channels: tuple[int, ...] = (0, 1, 2)
    voltage_min: float = 0.0
    voltage_max: float = 10.0

    def __post_init__(self) -> None:
        """Validate, naming the offending field."""
        if not self.frequencies_hz or not all(
            np.isfinite(f) and f > 0 for f in self.frequencies_hz
        ):
            raise InvalidInputError(
                f'frequencies_hz must be finite and > 0, got {self.frequencies_hz!r}'
            )
        if not (np.isfinite(self.amplitude_v) and self.amplitude_v > 0):
            raise InvalidInputError(f'amplitude_v must be > 0, got {self.amplitude_v!r}')
        if not (
            self.voltage_min <= self.bias_v - self.amplitude_v
            and self.bias_v + self.amplitude_v <= self.voltage_max
        ):
            raise InvalidInputError(
                f'bias_v +- amplitude_v ({self.bias_v} +- {self.amplitude_v}) leaves '
                f'[{self.voltage_min}, {self.voltage_max}] V'
            )
        if self.dwell_cycles < 2 or self.settle_cycles < 0:
            raise InvalidInputError(
                f'dwell_cycles must be >= 2 and settle_cycles >= 0, got '
                f'{self.dwell_cycles}, {self.settle_cycles}'
            )
        if not (
            np.isfinite(self.rest_s)
            and self.rest_s > 0
            and np.isfinite(self.lead_s)
            and self.lead_s >= 0
        ):
            raise InvalidInputError(
                f'rest_s must be > 0 and lead_s >= 0, got {self.rest_s}, {self.lead_s}'
            )
        if not self.channels or any(c not in (0, 1, 2) for c in self.channels):
            raise InvalidInputError(
                f'channels must be a non-empty subset of (0, 1, 2), got {self.channels!r}'
            )

    def segments(self) -> list[DwellSegment]:
        """The excitations in time order."""
        out: list[DwellSegment] = []
        t = self.lead_s
        for ch in self.channels:
            for f in self.frequencies_hz:
                t_settled = t + self.settle_cycles / f
                t_end = t_settled + self.dwell_cycles / f
                out.append(DwellSegment(ch, float(f), t, t_settled, t_end))
                t = t_end + self.rest_s
        return out

    @property
    def duration_s(self) -> float:
        """End of the last rest gap (s)."""
        return self.segments()[-1].t_end_s + self.rest_s

    def volts_at(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Voltages (V1, V2, V3) at time(s) ``t_s``: shape (3,) for a scalar, (n, 3) for an array.

        .. math:: V_c(t) = V_{bias} + A \\sin(2 \\pi f (t - t_{start})) \\text{ inside a segment of channel c}
        """  # noqa: E501
        t = np.asarray(t_s, dtype=float)
        scalar = t.ndim == 0
        tt = np.atleast_1d(t)
        v = np.full((tt.size, 3), self.bias_v)
        for seg in self.segments():
            inside = (tt >= seg.t_start_s) & (tt < seg.t_end_s)
            v[inside, seg.channel] += self.amplitude_v * np.sin(
                2 * np.pi * seg.frequency_hz * (tt[inside] - seg.t_start_s)
            )
        return v[0] if scalar else v
