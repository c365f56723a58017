"""Steps found in a run's pose commands, and their measured responses (SPEC section 5).

A **step** on an axis is a change of that axis between consecutive pose commands (in command-time
order, ``t_cmd = max(header.stamp, log time)``). Commands that repeat the current target are not
steps. Its **window** runs from its command to the next command that changes any axis, or to the
end of the bag.

Before the first command the target is unknown; it is taken to be the measured pose: the mean of
the pose samples in the last 10 ms (at most 20 samples) before the first command. An axis of the
first command is a step if it differs from that by more than ``max(10 sigma, 1e-12)``, sigma being
the spread of those samples (so a first command that only restates the resting pose is not a step).
With no pose sample before the first command, the first command only sets the initial target.

The metrics of each step come from :func:`micro_platform_control.metrics.step_metrics` (one
implementation). The Index of a run (paper eq. 12,
:func:`~micro_platform_control.metrics.paper_index`) uses **the first step of each axis**; a run
with an axis that has no step gets no Index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.analysis.run import RunData
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.experiments import AXES
from micro_platform_control.metrics import StepMetrics, paper_index, step_metrics

__all__ = ['Step', 'StepResult', 'find_steps', 'measure_steps', 'run_index', 'CHANGE_TOL']

#: Absolute change (m or rad) below which two consecutive commands are "the same" on an axis.
CHANGE_TOL = 1e-12
_BASELINE_S = 0.010
_BASELINE_MAX_SAMPLES = 20


@dataclass(frozen=True)
class Step:
    """One step: axis index, command time (s, run time base), previous and new target, window end
    (s)."""

    axis: int
    t_cmd_s: float
    initial: float
    target: float
    t_end_s: float

    @property
    def axis_name(self) -> str:
        """``x``, ``y`` or ``alpha``."""
        return AXES[self.axis]


@dataclass(frozen=True)
class StepResult:
    """A step and its measured metrics (None if the window holds no pose sample)."""

    step: Step
    metrics: StepMetrics | None
    note: str | None = None


def _baseline(run: RunData) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Mean and spread of the pose just before the first command, or None if no sample precedes
    it."""
    t_first = run.cmd_t_s[0]
    before = np.flatnonzero(run.pose_t_s < t_first)
    if before.size == 0:
        return None
    sel = before[run.pose_t_s[before] >= t_first - _BASELINE_S][-_BASELINE_MAX_SAMPLES:]
    if sel.size == 0:
        sel = before[-1:]
    window = run.pose[sel]
    return window.mean(axis=0), window.std(axis=0)


def find_steps(run: RunData) -> list[Step]:
    """Every step of every axis in the run's pose commands (module docstring for the rules)."""
    if run.cmd_t_s.size == 0:
        return []
    end_of_bag = float(max(run.pose_t_s[-1], run.cmd_t_s[-1]))
    base = _baseline(run)
    events: list[tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]] = []
    if base is None:
        current, first = run.cmd[0].copy(), 1
    else:
        current, first = base[0].copy(), 0
    for k in range(first, run.cmd.shape[0]):
        tol = (
            np.maximum(10.0 * base[1], CHANGE_TOL) if (k == 0 and base is not None) else CHANGE_TOL
        )
        changed = np.abs(run.cmd[k] - current) > tol
        if np.any(changed):
            events.append((float(run.cmd_t_s[k]), current.copy(), run.cmd[k].copy(), changed))
        current = run.cmd[k].copy()  # unchanged axes adopt the commanded value
    steps: list[Step] = []
    for i, (t, initial, target, changed) in enumerate(events):
        t_end = events[i + 1][0] if i + 1 < len(events) else end_of_bag
        for axis in np.flatnonzero(changed):
            steps.append(
                Step(
                    axis=int(axis),
                    t_cmd_s=t,
                    initial=float(initial[axis]),
                    target=float(target[axis]),
                    t_end_s=float(t_end),
                )
            )
    return steps


def measure_steps(run: RunData, *, band: float = 0.02) -> list[StepResult]:
    """Find the steps of a run and measure each over its window with :func:`step_metrics`.

    The window holds the pose samples with ``t_cmd <= t < t_end`` (``t <= t_end`` for the last
    step).
    """
    results: list[StepResult] = []
    t = run.pose_t_s
    for step in find_steps(run):
        inside = (t >= step.t_cmd_s) & ((t < step.t_end_s) | (step.t_end_s >= t[-1]))
        if not np.any(inside):
            results.append(StepResult(step, None, 'no pose sample in the step window'))
            continue
        try:
            m = step_metrics(
                t[inside],
                run.pose[inside, step.axis],
                t_cmd_s=step.t_cmd_s,
                initial=step.initial,
                target=step.target,
                band=band,
            )
        except InvalidInputError as exc:
            results.append(StepResult(step, None, str(exc)))
            continue
        results.append(StepResult(step, m))
    return results


def run_index(results: list[StepResult]) -> tuple[float | None, str | None]:
    """Paper eq. (12) over the first measured step of each axis: (Index, None) or (None,
    reason)."""
    first: dict[int, StepMetrics] = {}
    for r in results:
        if r.metrics is not None and r.step.axis not in first:
            first[r.step.axis] = r.metrics
    missing = [AXES[a] for a in range(3) if a not in first]
    if missing:
        return None, f'no step on axis {", ".join(missing)}: Index omitted'
    overs = [first[a].overshoot_pct for a in range(3)]
    settles = [first[a].settling_time_s for a in range(3)]
    value = paper_index(overs, settles)
    if not np.isfinite(value):
        unsettled = [AXES[a] for a in range(3) if settles[a] is None]
        return (
            None,
            f'first step on {", ".join(unsettled)} never settles: Index infinite (reported as '
            'null)',
        )
    return float(value), None
