"""What loop delay does to the step experiment: the offline closed loop with whole samples of extra
delay.

Used to explain a hardware run against the simulator: a loop sampled on a timer at ``dt_s`` applies
a command that arrives within one period at the next sample, so any pipeline latency 0 < L <= dt_s
costs one sample, dt_s < L <= 2 dt_s two, and so on. :func:`first_step_table` runs
:func:`micro_platform_control.control.closed_loop.simulate` with ``extra_delay_samples = d`` and
measures the first step per axis with :func:`micro_platform_control.metrics.step_metrics` (SPEC
section 5 definitions) and :func:`~micro_platform_control.metrics.paper_index` (eq. 12). ROS-free.
"""

from __future__ import annotations

import numpy as np

from micro_platform_control.control.closed_loop import simulate
from micro_platform_control.control.laws import design_laws
from micro_platform_control.control.runtime import RuntimeController
from micro_platform_control.experiments import StepSchedule
from micro_platform_control.metrics import paper_index, step_metrics
from micro_platform_control.simulation import NonIdealities, PlantSimulator

__all__ = ['first_step_table']


def first_step_table(
    schedule: StepSchedule, *, controller: str = 'hinf', delay_samples: int = 0, dt_s: float = 1e-3
) -> dict[str, object]:
    """Overshoot (%), settling time (s) of the first step on x, y, alpha and the Index, with
    ``delay_samples``.

    Returns ``{'overshoot_pct': [x, y, a], 'settling_time_s': [x, y, a] (None = never), 'index':
    float|None}``.
    """
    ctl = RuntimeController(design_laws(loop_rate_hz=1.0 / dt_s), active=controller)
    sim = PlantSimulator(dt_s=dt_s, nonideal=NonIdealities(saturate=True, seed=0))
    res = simulate(
        schedule, controller=ctl, simulator=sim, dt_s=dt_s, extra_delay_samples=delay_samples
    )
    over: list[float | None] = [None, None, None]
    settle: list[float | None] = [None, None, None]
    prev = np.asarray(schedule.initial_pose, dtype=float)
    ends = [c.t_s for c in schedule.commands[1:]] + [schedule.duration_s]
    seen: set[int] = set()
    for cmd, t_end in zip(schedule.commands, ends):
        target = np.asarray(cmd.pose, dtype=float)
        for ax in range(3):
            if target[ax] != prev[ax] and ax not in seen:
                win = (res.times_s >= cmd.t_s - 1e-12) & (res.times_s < t_end - 1e-12)
                m = step_metrics(
                    res.times_s[win],
                    res.outputs[win, ax],
                    t_cmd_s=cmd.t_s,
                    initial=float(prev[ax]),
                    target=float(target[ax]),
                )
                over[ax], settle[ax] = m.overshoot_pct, m.settling_time_s
                seen.add(ax)
        prev = target
    index = paper_index(over, settle) if all(v is not None for v in over + settle) else None  # type: ignore[arg-type]
    return {'overshoot_pct': over, 'settling_time_s': settle, 'index': index}
