"""Moves of the dual stage: final error, move-and-settle time and fine stroke peak (SPEC section 5,
``moves``).

A **move** is one goal of the coordinator. In a bag it is one message on ``move_cmd``
(geometry_msgs/msg/PoseStamped: the target, published by the coordinator when it accepts the goal;
command time ``t_cmd = max(header.stamp, log time)`` as for ``pose_cmd``). Its window runs to the
next move or the end of the bag. For each move:

* ``distance`` = target - measured pose at the command (the last pose sample at or before it);
* ``final_error`` = target - mean pose over the last ``final_window_s`` (10 ms, at least one
  sample) of the window;
* ``settle_time_s`` = time from the command to the last entry into the absolute band ``|pose -
  target| <= band`` (per axis, default 20 nm, 20 nm, 1 urad) after which every axis stays inside
  until the window ends; null if the window ends outside;
* ``fine_stroke_peak`` = the largest ``max_i |V_i - V_bias| / ((V_max - V_min)/2)`` of the fine
  voltages in the window (0..1, default 5 V bias over 0..10 V; null without voltages).

One implementation: the offline move experiment (:mod:`micro_platform_control.dual_stage_sim`) and
``analyze`` both call :func:`move_metrics`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control.errors import InvalidInputError

if TYPE_CHECKING:
    from micro_platform_control.analysis.run import RunData

__all__ = [
    'MoveMetrics',
    'move_metrics',
    'measure_moves',
    'DEFAULT_MOVE_BAND',
    'FINAL_WINDOW_S',
    'parse_move_band',
    'stroke_fraction',
]

#: Absolute settling band of a move: x (m), y (m), alpha (rad).
DEFAULT_MOVE_BAND: tuple[float, float, float] = (20e-9, 20e-9, 1e-6)
#: Length of the window the final error is averaged over (s).
FINAL_WINDOW_S = 0.010


@dataclass(frozen=True)
class MoveMetrics:
    """One move's figures (module docstring); SI, seconds."""

    t_cmd_s: float
    target: tuple[float, float, float]
    distance: tuple[float, float, float]
    final_error: tuple[float, float, float]
    settle_time_s: float | None
    fine_stroke_peak: float | None

    def as_dict(self) -> dict[str, object]:
        """JSON-ready dict (tuples as lists)."""
        d = asdict(self)
        for key in ('target', 'distance', 'final_error'):
            d[key] = list(d[key])
        return d


def _triple(values: NDArray[np.float64]) -> tuple[float, float, float]:
    """(x, y, alpha) as plain floats."""
    return float(values[0]), float(values[1]), float(values[2])


def stroke_fraction(
    volts: ArrayLike,
    *,
    voltage_bias: float = 5.0,
    voltage_min: float = 0.0,
    voltage_max: float = 10.0,
) -> NDArray[np.float64]:
    """Fine stroke in use per sample: ``max_i |V_i - V_bias| / ((V_max - V_min) / 2)`` (n,)."""
    v = np.asarray(volts, dtype=float).reshape(-1, 3)
    return np.max(np.abs(v - voltage_bias), axis=1) / (0.5 * (voltage_max - voltage_min))


def parse_move_band(text: str) -> tuple[float, float, float]:
    """``--move-band``: one value (m) for x and y with the default alpha band, or three values
    ``x,y,alpha``.

    Raises
    ------
    InvalidInputError
        On anything but 1 or 3 finite positive numbers.
    """
    try:
        values = [float(v) for v in str(text).replace(' ', '').split(',') if v != '']
    except ValueError:
        raise InvalidInputError(
            f'--move-band must be X_M or X_M,Y_M,ALPHA_RAD (numbers), got {text!r}'
        ) from None
    if len(values) == 1:
        values = [values[0], values[0], DEFAULT_MOVE_BAND[2]]
    if len(values) != 3 or not all(math.isfinite(v) and v > 0 for v in values):
        raise InvalidInputError(
            f'--move-band must be 1 or 3 positive numbers (m, m, rad), got {text!r}'
        )
    return values[0], values[1], values[2]


def move_metrics(
    t_s: ArrayLike,
    pose: ArrayLike,
    *,
    t_cmd_s: float,
    target: ArrayLike,
    start: ArrayLike,
    t_end_s: float | None = None,
    band: ArrayLike = DEFAULT_MOVE_BAND,
    volts_t_s: ArrayLike | None = None,
    volts: ArrayLike | None = None,
    voltage_bias: float = 5.0,
    voltage_min: float = 0.0,
    voltage_max: float = 10.0,
    final_window_s: float = FINAL_WINDOW_S,
) -> MoveMetrics:
    """Measure one move over its window ``t_cmd_s <= t <= t_end_s`` (module docstring).

    Parameters
    ----------
    t_s, pose : array_like
        Pose sample times (s) and poses (n, 3).
    t_cmd_s : float, keyword-only
    target, start : array_like, keyword-only
        Target pose and the pose at the command (m, m, rad).
    t_end_s : float, optional, keyword-only
        End of the window (default: the last sample).
    band : array_like, keyword-only
        Absolute band per axis.
    volts_t_s, volts : array_like, optional, keyword-only
        Fine voltages for the stroke peak.

    Raises
    ------
    InvalidInputError
        On a non-positive band, a non-finite target, or no pose sample in the window.
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(pose, dtype=float).reshape(-1, 3)
    tgt = np.asarray(target, dtype=float).reshape(3)
    b = np.asarray(band, dtype=float).reshape(3)
    if not (np.all(np.isfinite(b)) and np.all(b > 0)):
        raise InvalidInputError(f'move band must be 3 positive numbers, got {b.tolist()}')
    if not np.all(np.isfinite(tgt)):
        raise InvalidInputError(f'move target must be finite, got {tgt.tolist()}')
    end = (
        float(t[-1])
        if (t_end_s is None and t.size)
        else (float(t_end_s) if t_end_s is not None else -math.inf)
    )
    inside_window = (t >= t_cmd_s) & (t <= end) & np.all(np.isfinite(y), axis=1)
    tw, yw = t[inside_window], y[inside_window]
    if tw.size == 0:
        raise InvalidInputError(f'no pose sample in the move window starting at t={t_cmd_s:.6f} s')
    outside = np.any(np.abs(yw - tgt) > b, axis=1)
    if outside[-1]:
        settle: float | None = None
    elif not outside.any():
        settle = float(tw[0] - t_cmd_s)
    else:
        settle = float(tw[int(np.flatnonzero(outside)[-1]) + 1] - t_cmd_s)
    tail = tw >= tw[-1] - final_window_s + 1e-12
    final_error = tgt - yw[tail].mean(axis=0)
    peak: float | None = None
    if volts is not None and volts_t_s is not None:
        vt = np.asarray(volts_t_s, dtype=float)
        vv = np.asarray(volts, dtype=float).reshape(-1, 3)
        sel = (vt >= t_cmd_s) & (vt <= end)
        if np.any(sel):
            peak = float(
                np.max(
                    stroke_fraction(
                        vv[sel],
                        voltage_bias=voltage_bias,
                        voltage_min=voltage_min,
                        voltage_max=voltage_max,
                    )
                )
            )
    st = np.asarray(start, dtype=float).reshape(3)
    return MoveMetrics(
        t_cmd_s=float(t_cmd_s),
        target=_triple(tgt),
        distance=_triple(tgt - st),
        final_error=_triple(final_error),
        settle_time_s=settle,
        fine_stroke_peak=peak,
    )


def measure_moves(
    run: RunData, *, band: ArrayLike = DEFAULT_MOVE_BAND
) -> tuple[list[MoveMetrics], list[str]]:
    """Every move of a run (``move_cmd``) measured with :func:`move_metrics`; (metrics, warnings).

    The window of move j holds the pose samples with ``t_cmd_j <= t < t_cmd_{j+1}`` (to the end of
    the bag for the last move); the start pose is the last pose sample at or before the command
    (the first one in the window if none precedes it).
    """
    out: list[MoveMetrics] = []
    warnings: list[str] = []
    n = run.move_t_s.size
    if n == 0 or run.pose_t_s.size == 0:
        return out, warnings
    end_of_bag = float(max(run.pose_t_s[-1], run.move_t_s[-1]))
    for j in range(n):
        t_cmd = float(run.move_t_s[j])
        t_end = float(run.move_t_s[j + 1]) - 1e-12 if j + 1 < n else end_of_bag
        before = np.flatnonzero(run.pose_t_s <= t_cmd)
        inside = np.flatnonzero((run.pose_t_s >= t_cmd) & (run.pose_t_s <= t_end))
        if inside.size == 0:
            warnings.append(
                f'{run.bag}: move at t={t_cmd:.6f} s not measured: no pose sample in its window'
            )
            continue
        start = run.pose[before[-1]] if before.size else run.pose[inside[0]]
        volts_t = run.volts_t_s if run.volts_t_s.size else None
        volts = run.volts if run.volts_t_s.size else None
        try:
            out.append(
                move_metrics(
                    run.pose_t_s,
                    run.pose,
                    t_cmd_s=t_cmd,
                    target=run.move[j],
                    start=start,
                    t_end_s=t_end,
                    band=band,
                    volts_t_s=volts_t,
                    volts=volts,
                )
            )
        except InvalidInputError as exc:
            warnings.append(f'{run.bag}: move at t={t_cmd:.6f} s not measured: {exc}')
            continue
        if out[-1].settle_time_s is None:
            warnings.append(
                f'{run.bag}: move at t={t_cmd:.6f} s does not settle into the band before its '
                'window '
                'ends'
            )
    return out, warnings
