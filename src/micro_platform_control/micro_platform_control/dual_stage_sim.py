"""The offline move experiment: coarse axes, fine plant and coordinator in lockstep (no ROS).

Per sample k (what the lockstep node graph does, with zero computation delay)::

    c_enc = coarse.encoder_m();  y = scales -> pose (true pose FK(M X_f, Y_c) + noise, quantised)
    out = coordinator.step(c_enc, y, volts applied last)
    u = fine_law.step(out.fine_reference, out.fine_measurement)          (RuntimeController)
    fine.advance(u);  coarse.advance(out.coarse_position_m, out.coarse_velocity_m_s)

The fine plant is :class:`simulation.PlantSimulator` (eq. 8 legs, exact ZOH, saturation and
Bouc-Wen hysteresis as configured); its leg displacements ``X_f`` give the true pose through the
closed-form forward kinematics with the actuator mixing ``M`` (:mod:`dual_stage`). The linear
scales read the true pose with Gaussian noise and are quantised to their resolution
(:class:`ScaleSensor`); the pose comes from :func:`kinematics.pose_from_scales`. The coarse axes
are :class:`coarse.CoarseStage`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control import kinematics as kin
from micro_platform_control.analysis.moves import DEFAULT_MOVE_BAND, MoveMetrics, move_metrics
from micro_platform_control.coarse import (
    CoarseAxisParameters,
    CoarseStage,
    TrajectoryLimits,
    load_coarse_parameters,
)
from micro_platform_control.dual_stage import (
    CoordinatorSettings,
    MoveCoordinator,
    actuator_mixing,
    plan_coarse,
)
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import BoucWenHysteresis, NonIdealities, PlantSimulator

__all__ = [
    'ScaleSensor',
    'DualStagePlant',
    'random_moves',
    'MoveRecord',
    'MovesRun',
    'run_moves',
    'fine_settling_time',
    'MoveSchedule',
    'move_schedule',
    'GRAPH_MOVES',
]


@dataclass
class ScaleSensor:
    """The three linear scales on the end effector: noise (m, Gaussian) and resolution (m) per
    scale.

    Defaults: 1 nm resolution and 1 nm rms noise, an interferential scale with interpolation
    (documented assumption; the paper gives no scale data).
    """

    noise_std_m: float = 1e-9
    resolution_m: float = 1e-9
    seed: int = 0
    scales: kin.ScaleGeometry = field(default_factory=kin.ScaleGeometry)

    def __post_init__(self) -> None:
        """Validate and seed."""
        if not (
            math.isfinite(self.noise_std_m)
            and self.noise_std_m >= 0
            and math.isfinite(self.resolution_m)
            and self.resolution_m >= 0
        ):
            raise InvalidInputError('scale noise and resolution must be finite and >= 0')
        self._rng = np.random.default_rng(self.seed)

    def measure(self, pose: ArrayLike) -> NDArray[np.float64]:
        """The measured pose from the scale readings of ``pose``."""
        s = kin.scales_from_pose(pose, self.scales)
        if self.noise_std_m > 0:
            s = s + self._rng.normal(0.0, self.noise_std_m, 3)
        if self.resolution_m > 0:
            s = np.round(s / self.resolution_m) * self.resolution_m
        return kin.pose_from_scales(s, self.scales)


class DualStagePlant:
    """Coarse axes + fine legs + the nonlinear mechanism (module docstring)."""

    def __init__(
        self,
        dt_s: float,
        *,
        initial_pose: ArrayLike = (0.0, 0.0, 0.0),
        coarse: CoarseAxisParameters | None = None,
        fine_params: PlantParameters | None = None,
        fine_nonideal: NonIdealities | None = None,
        sensor: ScaleSensor | None = None,
        geo: kin.Geometry | None = None,
        voltage_bias: float = 5.0,
    ) -> None:
        self.geo = geo if geo is not None else kin.Geometry()
        self.fine_params = fine_params if fine_params is not None else PlantParameters()
        c0 = kin.inverse_coarse(initial_pose, np.zeros(3), self.geo)
        self.coarse = CoarseStage(dt_s, coarse, initial_m=c0)
        self.fine = PlantSimulator(
            dt_s=dt_s,
            params=self.fine_params,
            voltage_bias=voltage_bias,
            nonideal=fine_nonideal or NonIdealities(),
        )
        self.sensor = sensor if sensor is not None else ScaleSensor()
        self.mixing = actuator_mixing(self.geo, self.fine_params)

    def true_pose(self) -> NDArray[np.float64]:
        """FK(M X_f, Y_c) (m, m, rad)."""
        return kin.forward_closed_form(
            self.mixing @ self.fine.state[0::2], self.coarse.leg_m(), self.geo
        )

    def measured_pose(self) -> NDArray[np.float64]:
        """The scales' pose."""
        return self.sensor.measure(self.true_pose())

    def advance(
        self, volts: ArrayLike, coarse_position_m: ArrayLike, coarse_velocity_m_s: ArrayLike
    ) -> None:
        """One sample of both stages."""
        self.fine.advance(volts)
        self.coarse.advance(coarse_position_m, coarse_velocity_m_s)


def random_moves(
    n: int = 50, *, seed: int = 0, start: ArrayLike = (0.0, 0.0, 0.0)
) -> list[NDArray[np.float64]]:
    """``n`` chained targets over the whole workspace, all axes at once.

    Per move and axis: a distance drawn log-uniformly in 0.01 .. 5 mm (x, y) and uniformly up to
    100 deg (alpha), a random direction, each limited to what the workspace leaves from the present
    pose in the chosen direction (the other direction if that leaves more). The first move is the
    full diagonal (-2.5 mm, -2.5 mm, -50 deg) -> (2.5 mm, 2.5 mm, 50 deg) after a move to its
    start.
    """
    rng = np.random.default_rng(seed)
    ws = kin.WORKSPACE
    lo = np.array([ws['x'][0], ws['y'][0], ws['alpha'][0]])
    hi = np.array([ws['x'][1], ws['y'][1], ws['alpha'][1]])
    targets = [lo.copy(), hi.copy()]
    pose = hi.copy()
    while len(targets) < n:
        d = np.array(
            [
                10 ** rng.uniform(-5, math.log10(5e-3)),
                10 ** rng.uniform(-5, math.log10(5e-3)),
                rng.uniform(0.0, np.deg2rad(100.0)),
            ]
        )
        sign = rng.choice([-1.0, 1.0], 3)
        room_pos, room_neg = hi - pose, pose - lo
        room = np.where(sign > 0, room_pos, room_neg)
        flip = room < np.minimum(d, np.where(sign > 0, room_neg, room_pos))
        sign = np.where(flip, -sign, sign)
        room = np.where(sign > 0, room_pos, room_neg)
        pose = np.clip(pose + sign * np.minimum(d, room), lo, hi)
        targets.append(pose.copy())
    return targets[:n]


@dataclass(frozen=True)
class MoveRecord:
    """One move of a run: its metrics, the coarse minimum time, the bound and the saturated
    samples."""

    metrics: MoveMetrics
    true_final_error: tuple[float, float, float]
    coarse_min_time_s: float
    bound_s: float
    saturated_samples: int
    offloads: int
    slowest_time_scale: float

    @property
    def within_band(self) -> bool:
        """True final error inside the default band on every axis."""
        return bool(np.all(np.abs(self.true_final_error) <= np.asarray(DEFAULT_MOVE_BAND)))


@dataclass
class MovesRun:
    """A whole move schedule: the per-move records and the sampled traces (SI, V)."""

    dt_s: float
    law: str
    fine_settle_s: float
    moves: list[MoveRecord]
    times_s: NDArray[np.float64]
    pose: NDArray[np.float64]
    true_pose: NDArray[np.float64]
    coarse_pose: NDArray[np.float64]
    coarse_encoder_m: NDArray[np.float64]
    volts: NDArray[np.float64]
    targets: NDArray[np.float64]
    move_starts: list[int]
    abort_reason: str = ''

    def summary(self) -> dict[str, object]:
        """Distribution of the figures over the moves (min, median, max) and the pass counts."""
        err = np.abs(np.array([m.true_final_error for m in self.moves]))
        settle = np.array(
            [
                m.metrics.settle_time_s if m.metrics.settle_time_s is not None else np.inf
                for m in self.moves
            ]
        )
        ratio = settle / np.array([m.bound_s / 1.2 for m in self.moves])
        stroke = np.array([m.metrics.fine_stroke_peak or 0.0 for m in self.moves])

        def dist(x: NDArray[np.float64]) -> list[float]:
            return [float(np.min(x)), float(np.median(x)), float(np.max(x))]

        return {
            'moves': len(self.moves),
            'law': self.law,
            'loop_rate_hz': 1.0 / self.dt_s,
            'fine_settle_s': self.fine_settle_s,
            'final_error_x_nm': dist(err[:, 0] * 1e9),
            'final_error_y_nm': dist(err[:, 1] * 1e9),
            'final_error_alpha_urad': dist(err[:, 2] * 1e6),
            'settle_time_s': dist(settle),
            'settle_over_min_plus_fine': dist(ratio),
            'coarse_min_time_s': dist(np.array([m.coarse_min_time_s for m in self.moves])),
            'fine_stroke_peak': dist(stroke),
            'saturated_samples': int(sum(m.saturated_samples for m in self.moves)),
            'within_band': int(sum(m.within_band for m in self.moves)),
            'within_time_bound': int(
                sum(
                    bool(
                        m.metrics.settle_time_s is not None
                        and m.metrics.settle_time_s <= m.bound_s
                    )
                    for m in self.moves
                )
            ),
            'offloads': int(sum(m.offloads for m in self.moves)),
        }


def fine_settling_time(law: str, *, loop_rate_hz: float) -> float:
    """The fine law's settling time (s): the slowest axis of the paper's steps (2 % band) at the
    loop rate."""
    from micro_platform_control.control.laws import design_laws
    from micro_platform_control.control.table2 import run_law
    from micro_platform_control.experiments import paper_steps

    laws = design_laws(loop_rate_hz=loop_rate_hz, names=(law,))
    run = run_law(law, laws, schedule=paper_steps(), params=PlantParameters())
    times = [m.settling_time_s for m in run.metrics.values()]
    settled = [t for t in times if t is not None]
    if len(settled) < len(times):
        raise InvalidInputError(
            f'law {law!r} does not settle at {loop_rate_hz:g} Hz on the nominal plant'
        )
    return float(max(settled))


def run_moves(
    targets: list[NDArray[np.float64]] | list[ArrayLike],
    *,
    law: str = 'hinf',
    loop_rate_hz: float = 1000.0,
    coarse_nonideal: bool = True,
    fine_nonideal: bool = True,
    settle_window_s: float = 0.3,
    seed: int = 0,
    settings: CoordinatorSettings | None = None,
    coarse: CoarseAxisParameters | None = None,
    limits: TrajectoryLimits | None = None,
    stall: tuple[int, float] | None = None,
    hold_after_abort_s: float = 0.0,
) -> MovesRun:
    """Run a chain of moves in lockstep (module docstring) and measure each with
    :func:`move_metrics`.

    Parameters
    ----------
    targets : list of poses
        Targets in order; the stage starts at rest at the nominal pose.
    law : str, keyword-only
        Fine law (registry name); 1-DOF laws suit moves (module docs/dual_stage.md).
    loop_rate_hz : float, keyword-only
    coarse_nonideal, fine_nonideal : bool, keyword-only
        Coarse backlash and friction (the YAML's ``nonideal`` block); fine saturation, Bouc-Wen
        hysteresis, scale noise (1 nm) and resolution (1 nm). Encoder resolution (1 um) is always
        on.
    settle_window_s : float, keyword-only
        Time each move runs after its coarse trajectory (window for settling), s.
    stall : (leg, t_s), optional, keyword-only
        Fault injection: coarse axis ``leg`` stalls ``t_s`` after the first move starts.
    hold_after_abort_s : float, keyword-only
        Keep simulating this long after an aborted move (the schedule ends there).
    """
    from micro_platform_control.control.laws import design_laws
    from micro_platform_control.control.runtime import RuntimeController

    dt = 1.0 / loop_rate_hz
    axis_default, limits_default = load_coarse_parameters(nonideal=coarse_nonideal)
    axis = coarse if coarse is not None else axis_default
    lim = limits if limits is not None else limits_default
    nonideal = (
        NonIdealities(saturate=True, hysteresis=BoucWenHysteresis())
        if fine_nonideal
        else NonIdealities()
    )
    sensor = (
        ScaleSensor(seed=seed) if fine_nonideal else ScaleSensor(noise_std_m=0.0, resolution_m=0.0)
    )
    plant = DualStagePlant(dt, coarse=axis, fine_nonideal=nonideal, sensor=sensor)
    coordinator = MoveCoordinator(dt, coarse=axis, limits=lim, settings=settings)
    controller = RuntimeController(
        design_laws(loop_rate_hz=loop_rate_hz, names=(law,)), active=law
    )
    fine_settle = fine_settling_time(law, loop_rate_hz=loop_rate_hz)
    rows: dict[str, list] = {k: [] for k in ('t', 'y', 'yt', 'pc', 'enc', 'v', 'tgt')}
    starts: list[int] = []
    records: list[MoveRecord] = []
    k = 0
    for target in targets:
        tgt = np.asarray(target, dtype=float).reshape(3)
        enc = plant.coarse.encoder_m()
        reason = coordinator.check_goal(tgt)
        if reason is not None:
            raise InvalidInputError(f'move {len(starts) + 1}: {reason}')
        plan = coordinator.begin(tgt, enc)
        t_min = plan_coarse(plan.start_m, plan.end_m, lim).duration_s
        starts.append(k)
        sat0 = controller.saturation_count
        k_end = k + int(math.ceil((t_min + settle_window_s) / dt))
        slowest = 1.0
        while k < k_end:
            if stall is not None and k == starts[0] + int(round(stall[1] / dt)):
                plant.coarse.stall(stall[0])
            enc = plant.coarse.encoder_m()
            y_true = plant.true_pose()
            y = plant.sensor.measure(y_true)
            out = coordinator.step(enc, y, controller.last_output)
            u = controller.step(out.fine_reference, out.fine_measurement)
            rows['t'].append(k * dt)
            rows['y'].append(y)
            rows['yt'].append(y_true)
            rows['pc'].append(
                kin.forward_closed_form(np.zeros(3), plant.coarse.leg_m(), plant.geo)
            )
            rows['enc'].append(enc)
            rows['v'].append(u.copy())
            rows['tgt'].append(tgt)
            plant.advance(u, out.coarse_position_m, out.coarse_velocity_m_s)
            slowest = min(slowest, out.time_scale) if out.stage == 'coarse' else slowest
            k += 1
            if out.stage == 'coarse' and k == k_end - 1:
                k_end += 1  # slowed down: the window follows the coarse trajectory
            if out.stage == 'aborted' and k_end > k + int(round(hold_after_abort_s / dt)):
                k_end = k + int(round(hold_after_abort_s / dt))
        t_arr = np.asarray(rows['t'][starts[-1] :])
        y_arr = np.asarray(rows['y'][starts[-1] :])
        yt_arr = np.asarray(rows['yt'][starts[-1] :])
        v_arr = np.asarray(rows['v'][starts[-1] :])
        start_pose = y_arr[
            0
        ]  # the pose at the command sample (analysis.moves: last sample at or before it)
        metrics = move_metrics(
            t_arr,
            y_arr,
            t_cmd_s=starts[-1] * dt,
            target=tgt,
            start=start_pose,
            volts_t_s=t_arr,
            volts=v_arr,
        )
        true_metrics = move_metrics(
            t_arr, yt_arr, t_cmd_s=starts[-1] * dt, target=tgt, start=start_pose
        )
        records.append(
            MoveRecord(
                metrics=metrics,
                true_final_error=true_metrics.final_error,
                coarse_min_time_s=t_min,
                bound_s=1.2 * (t_min + fine_settle),
                saturated_samples=controller.saturation_count - sat0,
                offloads=coordinator.offload_count,
                slowest_time_scale=slowest,
            )
        )
        if coordinator.stage == 'aborted':
            break
    return MovesRun(
        dt_s=dt,
        law=law,
        fine_settle_s=fine_settle,
        moves=records,
        times_s=np.asarray(rows['t']),
        pose=np.asarray(rows['y']),
        true_pose=np.asarray(rows['yt']),
        coarse_pose=np.asarray(rows['pc']),
        coarse_encoder_m=np.asarray(rows['enc']),
        volts=np.asarray(rows['v']),
        targets=np.asarray(rows['tgt']),
        move_starts=starts,
        abort_reason=coordinator.reason if coordinator.stage == 'aborted' else '',
    )


#: Moves of ``micro-platform run --experiment moves`` and the time each gets after its coarse
#: trajectory (s).
GRAPH_MOVES = 10
GRAPH_SETTLE_WINDOW_S = 0.3
GRAPH_LEAD_S = 0.05


@dataclass(frozen=True)
class MoveSchedule:
    """Targets and start times of a move run: move i starts at ``start_s[i]``, lasts its coarse
    minimum time plus ``settle_window_s``, and the next one starts when its window ends (the
    offline rule of :func:`run_moves`); ``duration_s`` is the end of the last window."""

    targets: tuple[tuple[float, float, float], ...]
    start_s: tuple[float, ...]
    duration_s: float


def move_schedule(
    n: int = GRAPH_MOVES,
    *,
    seed: int = 0,
    settle_window_s: float = GRAPH_SETTLE_WINDOW_S,
    lead_s: float = GRAPH_LEAD_S,
    limits: TrajectoryLimits | None = None,
    geo: kin.Geometry | None = None,
) -> MoveSchedule:
    """The seeded random move schedule (:func:`random_moves`) with its timing, from the nominal
    pose."""
    g = geo if geo is not None else kin.Geometry()
    lim = limits if limits is not None else load_coarse_parameters()[1]
    if n < 1:
        raise InvalidInputError(f'a move schedule needs at least one move, got {n}')
    targets = random_moves(n, seed=seed)
    coarse = g.nominal_coarse()
    t = lead_s
    starts = []
    for target in targets:
        end = kin.inverse_coarse(target, np.zeros(3), g)
        starts.append(t)
        t += plan_coarse(coarse, end, lim).duration_s + settle_window_s
        coarse = end
    return MoveSchedule(
        tuple((float(p[0]), float(p[1]), float(p[2])) for p in targets), tuple(starts), t
    )
