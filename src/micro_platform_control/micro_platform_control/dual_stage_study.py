"""How much the fine plant changes over the workspace, and what the fine laws lose without
scheduling.

* :func:`fine_plant_variation`: the DC gain ``G_p(0) = C_p kappa / k`` of eq. (8) at every pose of
  a grid over the workspace (:func:`dual_stage.fine_plant_at`): entries relative to the nominal
  pose, the condition number of the scaled gain ``diag(1, 1, R1) G_p(0)`` (alpha as an arc at the
  platform radius, so that the three outputs share a unit), and ``||S G_p(0) G_0(0)^-1 S^-1 -
  I||_2`` with that scaling S, the decoupling error of the nominal decoupler. Entry (x, V3) is zero
  at the nominal pose (eq. 9); its largest size is reported relative to (x, V1).
* :func:`index_at_poses`: the paper's steps (Table II set-up) at other poses, each law designed at
  the nominal pose and run on the plant at the pose, (a) with the nominal decoupler (the law gets
  pose errors) and (b) scheduled (the law gets ``N_p (r, y)``, ``N_p = J_f0 J_f(p)^-1``, the
  linearised kinematic map of :class:`dual_stage.MoveCoordinator`). Metrics are always measured on
  the real pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control import kinematics as kin
from micro_platform_control.dual_stage import fine_plant_at, nominal_equivalent_map
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import PlantSimulator

__all__ = ['STUDY_POSES', 'fine_plant_variation', 'index_at_poses', 'MappedSimulator']

#: Three poses across the workspace (m, m, rad) besides the nominal one.
STUDY_POSES: tuple[tuple[float, float, float], ...] = (
    (2.5e-3, 2.5e-3, math.radians(50.0)),
    (-2.5e-3, -2.5e-3, math.radians(-50.0)),
    (2.5e-3, -2.5e-3, math.radians(25.0)),
)


def fine_plant_variation(
    *, n_xy: int = 5, n_alpha: int = 11, params: PlantParameters | None = None
) -> dict[str, object]:
    """Statistics of G_p(0) over an ``n_xy x n_xy x n_alpha`` grid of the workspace (module
    docstring)."""
    base = params if params is not None else PlantParameters()
    geo = kin.Geometry()
    scale = np.diag([1.0, 1.0, geo.r1_m])
    g0 = base.dc_gain
    g0_inv = np.linalg.inv(g0)
    ws = kin.WORKSPACE
    rel_min = np.full((3, 3), np.inf)
    rel_max = np.full((3, 3), -np.inf)
    conds, errors = [], []
    worst_pose, worst_err = None, -1.0
    x_v3 = 0.0
    for x in np.linspace(*ws['x'], n_xy):
        for y in np.linspace(*ws['y'], n_xy):
            for a in np.linspace(*ws['alpha'], n_alpha):
                gp = fine_plant_at((x, y, a), params=base).dc_gain
                with np.errstate(divide='ignore', invalid='ignore'):
                    rel = np.where(np.abs(g0) > 0, gp / np.where(g0 != 0, g0, 1.0), np.nan)
                rel_min = np.fmin(rel_min, rel)
                rel_max = np.fmax(rel_max, rel)
                conds.append(float(np.linalg.cond(scale @ gp)))
                err = float(
                    np.linalg.norm(scale @ gp @ g0_inv @ np.linalg.inv(scale) - np.eye(3), 2)
                )
                x_v3 = max(x_v3, abs(gp[0, 2]) / abs(g0[0, 0]))
                errors.append(err)
                if err > worst_err:
                    worst_err, worst_pose = err, (float(x), float(y), float(a))
    return {
        'grid': [n_xy, n_xy, n_alpha],
        'nominal_condition': float(np.linalg.cond(scale @ g0)),
        'condition_min_max': [float(min(conds)), float(max(conds))],
        'entry_ratio_min': [
            [None if not math.isfinite(v) else float(v) for v in row] for row in rel_min
        ],
        'entry_ratio_max': [
            [None if not math.isfinite(v) else float(v) for v in row] for row in rel_max
        ],
        'x_per_v3_over_x_per_v1_max': float(x_v3),
        'decoupling_error_max': float(max(errors)),
        'decoupling_error_median': float(np.median(errors)),
        'worst_pose': worst_pose,
    }


@dataclass
class MappedSimulator:
    """A :class:`PlantSimulator` whose measurement is mapped by ``n`` (what the scheduled law
    sees)."""

    inner: PlantSimulator
    n: NDArray[np.float64]

    @property
    def dt_s(self) -> float:
        """Sample period of the inner simulator."""
        return self.inner.dt_s

    def reset(self) -> None:
        """Reset the inner simulator."""
        self.inner.reset()

    def output(self) -> NDArray[np.float64]:
        """N_p y."""
        return self.n @ self.inner.output()

    def advance(self, volts: ArrayLike) -> None:
        """Advance the inner simulator."""
        self.inner.advance(volts)


def index_at_poses(
    poses: Sequence[Sequence[float]] = STUDY_POSES,
    *,
    names: Sequence[str] = ('pid', 'h2', 'hinf', 'fast', 'robust'),
    loop_rate_hz: float = 10000.0,
    band: float = 0.02,
) -> list[dict[str, object]]:
    """Index (eq. 12) of each law at each pose, nominal decoupler vs scheduled (module docstring).

    Returns one row per (pose, law): ``pose``, ``controller``, ``index_nominal_pose`` (the law at
    the nominal pose: Table II / fast / robust today), ``index_unscheduled``, ``index_scheduled``
    (None when a step never settles), ``stable_unscheduled``, and the saturated samples of both
    runs (``saturated_*``): where the plant gain is lower, the same pose step needs more voltage,
    and a law that already uses most of the 0..10 V range at the nominal pose (pid, fast) saturates
    there whatever the decoupler.
    """
    from micro_platform_control.control.closed_loop import simulate
    from micro_platform_control.control.laws import DEFAULT_OPTIONS, LAW_REGISTRY, design_laws
    from micro_platform_control.control.runtime import RuntimeController
    from micro_platform_control.control.table2 import run_law, schedule_steps
    from micro_platform_control.experiments import AXES, StepSchedule, paper_steps
    from micro_platform_control.metrics import paper_index, step_metrics

    nominal = PlantParameters()
    laws = design_laws(loop_rate_hz=loop_rate_hz, names=tuple(names))
    schedule = paper_steps()

    def finite(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    rows: list[dict[str, object]] = []
    base_index = {}
    for name in names:
        delay = LAW_REGISTRY[name].design_delay_samples(DEFAULT_OPTIONS)
        base_index[name] = run_law(
            name, laws, schedule=schedule, params=nominal, band=band, extra_delay_samples=delay
        ).index
    for pose in poses:
        plant = fine_plant_at(pose)
        n_p = nominal_equivalent_map(pose)
        mapped = StepSchedule.from_rows(
            [(c.t_s, *(n_p @ np.asarray(c.pose))) for c in schedule.commands],
            duration_s=schedule.duration_s,
            name='mapped',
        )
        for name in names:
            delay = LAW_REGISTRY[name].design_delay_samples(DEFAULT_OPTIONS)
            plain = run_law(
                name,
                laws,
                schedule=schedule,
                params=nominal,
                sim_params=plant,
                band=band,
                extra_delay_samples=delay,
            )
            sim = MappedSimulator(PlantSimulator(dt_s=1.0 / loop_rate_hz, params=plant), n_p)
            res = simulate(
                mapped,
                controller=RuntimeController(laws, active=name),
                simulator=sim,
                dt_s=1.0 / loop_rate_hz,
                extra_delay_samples=delay,
            )
            real = res.outputs @ np.linalg.inv(n_p).T
            metrics = {}
            t = res.times_s
            dt = 1.0 / loop_rate_hz
            for axis, t_cmd, initial, target, t_end in schedule_steps(schedule):
                window = (t >= t_cmd - 1e-9 * dt) & (t < t_end - 1e-9 * dt)
                metrics[AXES[axis]] = step_metrics(
                    t[window],
                    real[window, axis],
                    t_cmd_s=t_cmd,
                    initial=initial,
                    target=target,
                    band=band,
                )
            sched = paper_index(
                [metrics[a].overshoot_pct for a in AXES],
                [metrics[a].settling_time_s for a in AXES],
            )
            rows.append(
                {
                    'pose': [float(v) for v in pose],
                    'controller': name,
                    'index_nominal_pose': finite(base_index[name]),
                    'index_unscheduled': finite(plain.index),
                    'index_scheduled': finite(sched),
                    'stable_unscheduled': bool(plain.stable),
                    'saturated_unscheduled': int(plain.result.saturation_count),
                    'saturated_scheduled': int(res.saturation_count),
                }
            )
    return rows


def main() -> int:
    """Print the tables of docs/dual_stage.md: ``python -m micro_platform_control.dual_stage_study
    [--moves]``."""
    import json
    import sys

    from micro_platform_control.dual_stage_sim import random_moves, run_moves

    print('fine plant over the workspace (5 x 5 x 11 grid):')
    print(json.dumps(fine_plant_variation(), indent=1))
    print('\nIndex at three poses (10 kHz, paper steps, laws designed at the nominal pose):')
    print(
        '| pose (mm, mm, deg) | law | nominal pose | unscheduled | scheduled | saturated samples '
        '(unsch./sch.) |'
    )
    print('|---|---|---|---|---|---|')
    for row in index_at_poses():
        x, y, a = (float(v) for v in cast(Sequence[float], row['pose']))
        cells = [
            f'{v:.4f}' if isinstance(v, float) else '-'
            for v in (row['index_nominal_pose'], row['index_unscheduled'], row['index_scheduled'])
        ]
        print(
            f'| ({x * 1e3:g}, {y * 1e3:g}, {math.degrees(a):g}) | {row["controller"]} | '
            + ' | '.join(cells)
            + f' | {row["saturated_unscheduled"]} / {row["saturated_scheduled"]} |'
        )
    if '--moves' in sys.argv[1:]:
        run = run_moves(random_moves(50, seed=0))
        print('\n50 random moves (min, median, max):')
        print(json.dumps(run.summary(), indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
