"""The dual stage: pose-dependent fine plant, jerk-limited coarse trajectories and the move
coordinator.

Everything here is ROS-free; the coordinator node and the offline move experiment
(:mod:`micro_platform_control.dual_stage_sim`) call it. docs/dual_stage.md explains the choices.

**Pose-dependent fine plant (eq. 8 over the workspace).** The identified output matrix ``C_0`` of
eq. (9) differs from the geometric fine Jacobian ``J_f0`` at the nominal pose (docs/modelling.md).
We read the difference as a property of the actuators (compliance, misalignment): ``C_0 = J_f0 M``
with the constant mixing ``M = J_f0^-1 C_0`` from piezo displacements to effective leg
displacements. At another pose ``p`` (coarse positions ``Y_c = inverse_coarse(p, 0)``), eq. (8)
keeps its per-leg dynamics and takes the output matrix ``C_p = J_f(p) M`` (eq. 6 at that
configuration). At the nominal pose ``C_p = C_0`` exactly, so Table II is unchanged. The truth of
the offline simulation is the nonlinear version ``p = FK(M X_f, Y_c)``.

**Scheduling by kinematics.** The fine laws were designed for ``C_0``. The coordinator hands the
fine law its reference and measurement *mapped into fine actuator space* and back through the
nominal Jacobian: ``z(p) = J_f0 inverse_fine(p, Y_c)`` (exact, closed form). The plant from volts
to ``z`` is then ``J_f0 M X_f = C_0 X_f``, the nominal plant, at every coarse pose: every law keeps
its nominal loop, and its final accuracy (``z_ref = z_meas`` means ``r = y``: ``inverse_fine`` is
one-to-one). Without scheduling the law sees ``y - FK(0, Y_c) ~ C_p X_f``: the "nominal decoupler"
whose loss docs/dual_stage.md quantifies.

**Coarse trajectory.** A straight line in coarse joint space from the present set-points to
``inverse_coarse(target, 0)`` (the fine stage ends at mid-stroke), timed by the time-optimal
rest-to-rest jerk-limited profile (:class:`SCurve`) of the leg with the longest travel; the other
legs follow in proportion, so all start and stop together and none exceeds its limits. That
duration is the coarse stage's minimum time: no coarse trajectory within the limits brings the
slowest leg there sooner.

**Fine stroke.** The fine reference is the planned pose ``FK(0, c_plan)``: the coarse carries the
whole motion and the fine stage only its tracking error (allocation by range). The stroke in use is
``max_i |V_i - V_bias| / ((V_max - V_min)/2)``; the governor takes the larger of it and the stroke
the coarse following error needs in steady state (seen before the fine loop has answered it). Above
``slow_above`` the coarse motion is slowed (its time scale ``lambda`` falls linearly to 0 at
``stop_above``; ``lambda`` changes at most ``lambda_rate_per_s``, so the set-points stay smooth);
at rest, a stroke above ``offload_above`` is offloaded to the coarse stage (the coarse moves by
``dc_i = (J_q)_ii / w_i q_i``, :func:`kinematics.coarse_jacobian`, and the fine stage returns
towards mid-stroke).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control import kinematics as kin
from micro_platform_control.coarse import CoarseAxisParameters, TrajectoryLimits
from micro_platform_control.errors import InvalidInputError, KinematicsError
from micro_platform_control.plant import PlantParameters

__all__ = [
    'DEFAULT_TOLERANCE',
    'actuator_mixing',
    'fine_output_matrix',
    'fine_plant_at',
    'nominal_equivalent_map',
    'fine_coordinates',
    'SCurve',
    'CoarsePlan',
    'plan_coarse',
    'CoordinatorSettings',
    'CoordinatorOutput',
    'MoveCoordinator',
]

#: Default settling band of a move: 20 nm (x), 20 nm (y), 1 urad (alpha) (SPEC section 5).
DEFAULT_TOLERANCE: tuple[float, float, float] = (20e-9, 20e-9, 1e-6)

Stage = Literal['idle', 'planning', 'coarse', 'settling', 'offload', 'done', 'aborted']


# -- the fine plant over the workspace ------------------------------------------------------------
def _nominal_jacobian(geo: kin.Geometry) -> NDArray[np.float64]:
    return kin.fine_jacobian(np.zeros(3), np.zeros(3), geo.nominal_coarse(), geo)


def actuator_mixing(
    geo: kin.Geometry | None = None, params: PlantParameters | None = None
) -> NDArray[np.float64]:
    """M = J_f0^-1 C_0: piezo displacements -> effective leg displacements (module docstring)."""
    g = geo if geo is not None else kin.Geometry()
    p = params if params is not None else PlantParameters()
    return np.asarray(np.linalg.solve(_nominal_jacobian(g), p.output_matrix), dtype=np.float64)


def fine_output_matrix(
    pose: ArrayLike, *, geo: kin.Geometry | None = None, params: PlantParameters | None = None
) -> NDArray[np.float64]:
    """C_p = J_f(p) M: the output matrix of eq. (8) with the coarse stage holding ``pose`` (fine at
    mid-stroke).

    Raises
    ------
    KinematicsError
        If the pose is unreachable or singular.
    """
    g = geo if geo is not None else kin.Geometry()
    p = np.asarray(pose, dtype=float).reshape(3)
    coarse = kin.inverse_coarse(p, np.zeros(3), g)
    return kin.fine_jacobian(p, np.zeros(3), coarse, g) @ actuator_mixing(g, params)


def fine_plant_at(
    pose: ArrayLike, *, geo: kin.Geometry | None = None, params: PlantParameters | None = None
) -> PlantParameters:
    """Eq. (8) at a coarse pose: the per-leg dynamics of ``params`` with the output matrix C_p."""
    base = params if params is not None else PlantParameters()
    return replace(base, output_matrix=fine_output_matrix(pose, geo=geo, params=base))


def nominal_equivalent_map(
    pose: ArrayLike, *, geo: kin.Geometry | None = None
) -> NDArray[np.float64]:
    """N_p = J_f0 J_f(p)^-1: the linearisation of the scheduling map z(p) at a coarse pose (pose ->
    z)."""
    g = geo if geo is not None else kin.Geometry()
    p = np.asarray(pose, dtype=float).reshape(3)
    coarse = kin.inverse_coarse(p, np.zeros(3), g)
    return _nominal_jacobian(g) @ np.linalg.inv(kin.fine_jacobian(p, np.zeros(3), coarse, g))


_J0_CACHE: dict[tuple[float, float, float], NDArray[np.float64]] = {}


def fine_coordinates(
    pose: ArrayLike, coarse_m: ArrayLike, *, geo: kin.Geometry | None = None
) -> NDArray[np.float64]:
    """z(p) = J_f0 inverse_fine(p, Y_c): a pose in the fine law's (nominal-pose) coordinates,
    module docstring.

    The plant from the fine voltages to ``z`` is the nominal plant of eq. (9) at every coarse
    position, so the laws, their decoupler and the fine-stroke check of the nominal pose apply to
    ``z`` unchanged.

    Raises
    ------
    UnreachablePoseError
        If the pose cannot be reached with the coarse axes at ``coarse_m``.
    """
    g = geo if geo is not None else kin.Geometry()
    key = (g.r1_m, g.link_length_m, g.r3)
    j0 = _J0_CACHE.get(key)
    if j0 is None:
        j0 = _J0_CACHE[key] = _nominal_jacobian(g)
    return j0 @ kin.inverse_fine(pose, coarse_m, g)


# -- jerk-limited trajectories --------------------------------------------------------------------
@dataclass(frozen=True)
class SCurve:
    """Time-optimal rest-to-rest profile over ``distance_m`` >= 0 within velocity, acceleration,
    jerk limits.

    Seven segments of constant jerk ``(+j, 0, -j, 0, -j, 0, +j)``. The acceleration phase to a peak
    velocity ``v`` lasts ``T_a = 2 T_j + T_c`` with ``T_j = a/j, T_c = v/a - a/j`` when ``v j >=
    a^2`` (the acceleration limit is reached), else ``T_j = sqrt(v/j), T_c = 0``; it covers ``v T_a
    / 2``. If two of them fit in the distance the velocity limit is reached (``v = v_max``, cruise
    for the rest); otherwise the peak velocity is the one for which they cover the distance exactly
    (bisection; the covered distance grows with ``v``). With constant jerk per segment the profile
    is a cubic spline; :meth:`evaluate` integrates it exactly.
    """

    distance_m: float
    limits: TrajectoryLimits
    segments: tuple[tuple[float, float], ...] = field(init=False)
    peak_velocity_m_s: float = field(init=False)

    def __post_init__(self) -> None:
        """Compute the seven segment durations."""
        d = float(self.distance_m)
        if not (math.isfinite(d) and d >= 0):
            raise InvalidInputError(f'S-curve distance must be finite and >= 0, got {d!r}')
        lim = self.limits
        vmax, amax, jmax = lim.velocity_max_m_s, lim.acceleration_max_m_s2, lim.jerk_max_m_s3

        def accel_phase(v: float) -> tuple[float, float]:
            if v * jmax >= amax * amax:
                return amax / jmax, v / amax - amax / jmax
            return math.sqrt(v / jmax), 0.0

        def covered(v: float) -> float:
            tj, tc = accel_phase(v)
            return v * (2 * tj + tc)  # two acceleration phases

        if d == 0.0:
            v = 0.0
        elif covered(vmax) <= d:
            v = vmax
        else:
            lo, hi = 0.0, vmax
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                if covered(mid) > d:
                    hi = mid
                else:
                    lo = mid
                if hi - lo <= 1e-15 * vmax:
                    break
            v = 0.5 * (lo + hi)
        tj, tc = accel_phase(v) if v > 0 else (0.0, 0.0)
        tv = (d - covered(v)) / v if v > 0 else 0.0
        tv = max(0.0, tv)
        segs = ((tj, jmax), (tc, 0.0), (tj, -jmax), (tv, 0.0), (tj, -jmax), (tc, 0.0), (tj, jmax))
        object.__setattr__(self, 'segments', segs)
        object.__setattr__(self, 'peak_velocity_m_s', v)

    @property
    def duration_s(self) -> float:
        """Total time (s)."""
        return float(sum(t for t, _ in self.segments))

    def evaluate(self, t_s: float) -> tuple[float, float, float]:
        """(position, velocity, acceleration) at ``t_s`` (clamped to [0, duration])."""
        t = min(max(float(t_s), 0.0), self.duration_s)
        p = v = a = 0.0
        for dur, jerk in self.segments:
            h = min(t, dur)
            p += v * h + a * h * h / 2 + jerk * h**3 / 6
            v += a * h + jerk * h * h / 2
            a += jerk * h
            t -= h
            if t <= 0.0:
                break
        if self.duration_s > 0 and float(t_s) >= self.duration_s:
            return self.distance_m, 0.0, 0.0
        return p, v, a


@dataclass(frozen=True)
class CoarsePlan:
    """A synchronised straight-line move of the three coarse axes (module docstring)."""

    start_m: NDArray[np.float64]
    end_m: NDArray[np.float64]
    profile: SCurve

    @property
    def duration_s(self) -> float:
        """Duration (s): the coarse stage's minimum time for this move."""
        return self.profile.duration_s

    def setpoint(self, tau_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Positions (m) and velocities (m/s) of the three axes at plan time ``tau_s``."""
        delta = self.end_m - self.start_m
        d = self.profile.distance_m
        if d == 0.0:
            return self.end_m.copy(), np.zeros(3)
        s, ds, _ = self.profile.evaluate(tau_s)
        return self.start_m + delta * (s / d), delta * (ds / d)


def plan_coarse(start_m: ArrayLike, end_m: ArrayLike, limits: TrajectoryLimits) -> CoarsePlan:
    """Plan the synchronised coarse move from ``start_m`` to ``end_m`` (m, per leg)."""
    a = np.asarray(start_m, dtype=float).reshape(3)
    b = np.asarray(end_m, dtype=float).reshape(3)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise InvalidInputError(
            f'coarse plan end points must be finite, got {a.tolist()} -> {b.tolist()}'
        )
    return CoarsePlan(a, b, SCurve(float(np.max(np.abs(b - a))), limits))


# -- the coordinator ------------------------------------------------------------------------------
@dataclass(frozen=True)
class CoordinatorSettings:
    """Tuning of the move coordinator (module docstring; docs/dual_stage.md).

    Attributes
    ----------
    voltage_bias, voltage_min, voltage_max : float
        Fine amplifier operating point and range (V).
    slow_above, stop_above : float
        Fine stroke fractions where the coarse motion starts to slow down and stops.
    offload_above : float
        Fine stroke fraction at rest above which the coarse stage takes the fine displacement over.
    lambda_rate_per_s : float
        Largest change of the coarse time scale per second (1/s).
    stall_error_m : float
        Following error (set-point - encoder) beyond which a coarse axis that does not move is
        stalled.
    stall_time_s : float
        How long the encoder must stay within a tenth of ``stall_error_m`` meanwhile.
    offload_delay_s : float
        How long the stroke must stay above ``offload_above`` at rest before it is offloaded.
    settle_hold_s : float
        How long the pose must stay inside the tolerance for the move to be done.
    settle_timeout_s : float
        Longest settling after the coarse trajectory; then the move aborts.
    """

    voltage_bias: float = 5.0
    voltage_min: float = 0.0
    voltage_max: float = 10.0
    slow_above: float = 0.5
    stop_above: float = 0.8
    offload_above: float = 0.25
    lambda_rate_per_s: float = 5.0
    stall_error_m: float = 60e-6
    stall_time_s: float = 0.02
    offload_delay_s: float = 0.05
    settle_hold_s: float = 0.02
    settle_timeout_s: float = 2.0

    def __post_init__(self) -> None:
        """Reject inconsistent thresholds, naming them."""
        values = (
            self.voltage_bias,
            self.voltage_min,
            self.voltage_max,
            self.slow_above,
            self.stop_above,
            self.offload_above,
            self.lambda_rate_per_s,
            self.stall_error_m,
            self.stall_time_s,
            self.offload_delay_s,
            self.settle_hold_s,
            self.settle_timeout_s,
        )
        if not all(math.isfinite(v) for v in values):
            raise InvalidInputError('coordinator settings must be finite')
        if not (self.voltage_min < self.voltage_bias < self.voltage_max):
            raise InvalidInputError(
                f'need voltage_min < voltage_bias < voltage_max, got {self.voltage_min}, '
                f'{self.voltage_bias}, {self.voltage_max}'
            )
        if not (0.0 < self.slow_above < self.stop_above <= 1.0):
            raise InvalidInputError(
                f'need 0 < slow_above < stop_above <= 1, got {self.slow_above}, {self.stop_above}'
            )
        if not (0.0 < self.offload_above < 1.0):
            raise InvalidInputError(f'offload_above must be in (0, 1), got {self.offload_above}')
        if (
            min(
                self.lambda_rate_per_s,
                self.stall_error_m,
                self.stall_time_s,
                self.offload_delay_s,
                self.settle_hold_s,
                self.settle_timeout_s,
            )
            <= 0
        ):
            raise InvalidInputError(
                'lambda_rate_per_s, stall_error_m, stall_time_s, offload_delay_s, settle_hold_s '
                'and settle_timeout_s must be > 0'
            )


@dataclass
class CoordinatorOutput:
    """What the coordinator commands for one sample.

    Attributes
    ----------
    coarse_position_m, coarse_velocity_m_s : ndarray, shape (3,)
        Set-points of Y_C1..3 with their velocity feedforward (coarse/position_cmd).
    fine_reference, fine_measurement : ndarray, shape (3,)
        What the fine law gets as reference and measurement (nominal-equivalent coordinates ``z``).
    planned_pose : ndarray, shape (3,)
        The pose the fine stage is asked to hold now (m, m, rad).
    stage : str
        planning, coarse, settling, offload, done or aborted.
    stroke_used : float
        Fine stroke fraction in use (0..1).
    time_scale : float
        lambda, the coarse time scale (1 = planned speed).
    next_planned_pose : ndarray, shape (3,)
        The planned pose one sample ahead (for a fine controller in another process, which must
        hold the reference for a sample before that sample's measurement arrives).
    """

    coarse_position_m: NDArray[np.float64]
    coarse_velocity_m_s: NDArray[np.float64]
    fine_reference: NDArray[np.float64]
    fine_measurement: NDArray[np.float64]
    planned_pose: NDArray[np.float64]
    stage: str
    stroke_used: float
    time_scale: float
    next_planned_pose: NDArray[np.float64] | None = None


class MoveCoordinator:
    """Plans a move, runs the coarse trajectory, hands the fine stage its reference, keeps it in
    its stroke.

    One instance per stage; one move at a time. Per sample: :meth:`step` with the coarse encoder
    positions, the measured pose and the fine voltages applied last. :meth:`begin` starts a move; a
    running move is preempted smoothly (its trajectory is stopped along its path by ramping the
    time scale to 0, then the new move is planned from there, at rest). :meth:`abort` stops it in a
    defined state (coarse set-points frozen at the encoders, fine stage back to mid-stroke).

    Parameters
    ----------
    dt_s : float
        Sample period (s).
    geo : Geometry, optional
    coarse : CoarseAxisParameters, optional
        Travel limits of the axes (goal checks).
    limits : TrajectoryLimits, optional
        Planner limits.
    settings : CoordinatorSettings, optional
    fine_params : PlantParameters, optional
        Fine plant (its force constant and stiffness give the fine displacement per volt for the
        offload).
    """

    def __init__(
        self,
        dt_s: float,
        *,
        geo: kin.Geometry | None = None,
        coarse: CoarseAxisParameters | None = None,
        limits: TrajectoryLimits | None = None,
        settings: CoordinatorSettings | None = None,
        fine_params: PlantParameters | None = None,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise InvalidInputError(f'dt_s must be finite and > 0, got {dt_s!r}')
        self.dt_s = float(dt_s)
        self.geo = geo if geo is not None else kin.Geometry()
        self.coarse = coarse if coarse is not None else CoarseAxisParameters()
        self.limits = limits if limits is not None else TrajectoryLimits()
        self.settings = settings if settings is not None else CoordinatorSettings()
        self.fine_params = fine_params if fine_params is not None else PlantParameters()
        self._mixing = actuator_mixing(self.geo, self.fine_params)
        self._metres_per_volt = (
            self.fine_params.force_per_volt_n_per_v / self.fine_params.stiffness_n_per_m
        )
        self.plan: CoarsePlan | None = None
        self.target: NDArray[np.float64] | None = None
        self.stage: Stage = 'idle'
        self.reason = ''
        self._tau = 0.0
        self._lambda = 1.0
        self._hold_m: NDArray[np.float64] | None = None
        self._stall_s = np.zeros(3)
        self._pending: NDArray[np.float64] | None = None
        self._stall_enc = np.zeros(3)
        self._over_s = 0.0
        self._need = 0.0
        self._inside_since: float | None = None
        self.offload_count = 0
        self.tolerance = np.asarray(DEFAULT_TOLERANCE)
        self.elapsed_s = 0.0
        self.move_time_s: float | None = None
        self.settle_time_s: float | None = None

    # -- goals ------------------------------------------------------------------------------------
    def check_goal(self, target: ArrayLike) -> str | None:
        """None if ``target`` can be served, else the reason (finite, workspace, reachability,
        coarse travel)."""
        p = np.asarray(target, dtype=float).reshape(-1)
        if p.shape != (3,):
            return f'the target needs 3 values (x, y, alpha), got {p.size}'
        for name, value in zip(('x', 'y', 'alpha'), p):
            if not math.isfinite(value):
                return f'target {name} is not finite: {value!r}'
        for name, value in zip(('x', 'y', 'alpha'), p):
            lo, hi = kin.WORKSPACE[name]
            if not (lo - 1e-12 <= value <= hi + 1e-12):
                unit, scale = ('deg', 180.0 / math.pi) if name == 'alpha' else ('mm', 1e3)
                return (
                    f'target {name} = {value * scale:.6g} {unit} is outside the workspace '
                    f'[{lo * scale:.6g}, {hi * scale:.6g}] {unit}'
                )
        try:
            c = kin.inverse_coarse(p, np.zeros(3), self.geo)
        except KinematicsError as exc:
            return str(exc)
        for i, ci in enumerate(c):
            if not (self.coarse.travel_min_m <= ci <= self.coarse.travel_max_m):
                return (
                    f'target needs coarse axis {i + 1} at {ci * 1e3:.4f} mm, outside its travel '
                    f'[{self.coarse.travel_min_m * 1e3:g}, {self.coarse.travel_max_m * 1e3:g}] mm'
                )
        return None

    def begin(
        self, target: ArrayLike, coarse_encoder_m: ArrayLike, *, tolerance: ArrayLike | None = None
    ) -> CoarsePlan:
        """Start a move to ``target`` from the present coarse set-points (or the encoders if idle).

        ``tolerance`` (x m, y m, alpha rad): the band of "settled"; a zero or missing entry takes
        the default (:data:`DEFAULT_TOLERANCE`). Times (:attr:`move_time_s`, :attr:`settle_time_s`)
        count from here.

        Raises
        ------
        InvalidInputError
            If :meth:`check_goal` rejects the target (the message is the reason).
        """
        reason = self.check_goal(target)
        if reason is not None:
            raise InvalidInputError(reason)
        p = np.asarray(target, dtype=float).reshape(3)
        enc = np.asarray(coarse_encoder_m, dtype=float).reshape(3)
        tol = np.asarray(
            DEFAULT_TOLERANCE if tolerance is None else tolerance, dtype=float
        ).reshape(-1)
        if tol.shape != (3,) or not np.all(np.isfinite(tol)) or np.any(tol < 0):
            raise InvalidInputError(f'tolerance must be 3 finite values >= 0, got {tol.tolist()}')
        self.tolerance = np.where(tol > 0, tol, DEFAULT_TOLERANCE)
        end = kin.inverse_coarse(p, np.zeros(3), self.geo)
        running = (
            self.plan is not None
            and self.stage in ('planning', 'coarse', 'offload')
            and self._lambda > 0.0
            and self._tau < self.plan.duration_s
        )
        if running:
            # preemption of a running trajectory: stop along it first (time scale ramped to 0),
            # then plan anew
            self._pending = end
        else:
            if self.plan is not None:
                start, _ = self.plan.setpoint(self._tau)  # at rest on the last plan's set-points
            elif self._hold_m is not None:
                start = self._hold_m.copy()
            else:
                start = enc.copy()
            self.plan = plan_coarse(start, end, self.limits)
            self._pending = None
            self._tau = 0.0
            self._lambda = 1.0
        self.target = p
        self.stage = 'planning'
        self.reason = ''
        self._stall_s[:] = 0.0
        self._over_s = 0.0
        self._inside_since = None
        self.elapsed_s = 0.0
        self.move_time_s = None
        self.settle_time_s = None
        self.offload_count = 0
        assert (
            self.plan is not None
        )  # set above, or the running plan that the preemption stops along
        return self.plan

    def abort(self, reason: str, coarse_encoder_m: ArrayLike) -> None:
        """Stop the move: coarse set-points frozen at the encoders, the fine stage back to
        mid-stroke."""
        self._hold_m = np.asarray(coarse_encoder_m, dtype=float).reshape(3).copy()
        self.plan = None
        self._pending = None
        self.stage = 'aborted'
        self.reason = reason

    # -- the per-sample work ----------------------------------------------------------------------
    def stroke_used(self, volts: ArrayLike) -> float:
        """max_i |V_i - V_bias| / ((V_max - V_min) / 2)."""
        s = self.settings
        v = np.asarray(volts, dtype=float).reshape(3)
        return float(np.max(np.abs(v - s.voltage_bias)) / (0.5 * (s.voltage_max - s.voltage_min)))

    def fine_coordinates(self, pose: ArrayLike, coarse_m: ArrayLike) -> NDArray[np.float64]:
        """z(p): the law's coordinates of a pose with the coarse axes at ``coarse_m`` (module
        docstring)."""
        return fine_coordinates(pose, coarse_m, geo=self.geo)

    def _time_scale_target(self, used: float) -> float:
        s = self.settings
        if used <= s.slow_above:
            return 1.0
        if used >= s.stop_above:
            return 0.0
        return (s.stop_above - used) / (s.stop_above - s.slow_above)

    def step(
        self, coarse_encoder_m: ArrayLike, pose: ArrayLike, volts: ArrayLike
    ) -> CoordinatorOutput:
        """One sample (class docstring). A stalled axis or a move that does not settle aborts the
        move."""
        enc = np.asarray(coarse_encoder_m, dtype=float).reshape(3)
        y = np.asarray(pose, dtype=float).reshape(3)
        used = self.stroke_used(volts)
        dt = self.dt_s
        try:
            z_meas: NDArray[np.float64] | None = self.fine_coordinates(y, enc)
        except KinematicsError as exc:
            # a measured pose that no fine stroke reaches from these encoders: the scales or the
            # encoders are wrong; a running move stops (safe state), the law sees no error
            z_meas = None
            if self.plan is not None:
                self.abort(
                    f'the measured pose and the coarse encoders disagree ({exc}): check the '
                    'scales and the encoders',
                    enc,
                )
        self.elapsed_s += dt
        if self.plan is None:
            hold = self._hold_m if self._hold_m is not None else enc
            mid = kin.forward_closed_form(
                np.zeros(3), enc, self.geo
            )  # the fine stage at mid-stroke
            z_mid = self.fine_coordinates(mid, enc)
            return CoordinatorOutput(
                hold.copy(),
                np.zeros(3),
                z_mid,
                z_mid if z_meas is None else z_meas,
                mid,
                self.stage,
                used,
                0.0,
                mid,
            )
        assert self.target is not None and z_meas is not None  # a disagreement aborted above
        stopping = self.stage == 'planning' and self._pending is not None
        if self.stage == 'planning' and not stopping:
            self.stage = 'coarse'
        moving = self.stage in ('coarse', 'offload') or stopping
        if moving:
            goal = 0.0 if stopping else self._time_scale_target(max(used, self._need))
            rate = self.settings.lambda_rate_per_s * dt
            self._lambda = (
                min(goal, self._lambda + rate)
                if goal > self._lambda
                else max(goal, self._lambda - rate)
            )
            self._tau = min(self.plan.duration_s, self._tau + self._lambda * dt)
        c_cmd, v_plan = self.plan.setpoint(self._tau)
        if stopping and (self._lambda == 0.0 or self._tau >= self.plan.duration_s):
            assert self._pending is not None
            self.plan = plan_coarse(
                c_cmd, self._pending, self.limits
            )  # at rest: the preempting move
            self._pending = None
            self._tau, self._lambda = 0.0, 1.0
            self.stage = 'coarse'
            stopping = False
            c_cmd, v_plan = self.plan.setpoint(0.0)
        v_cmd = v_plan * self._lambda if moving else np.zeros(3)
        # stall: a following error beyond stall_error_m while the encoder has not moved by a tenth
        # of it for stall_time_s (a slow axis that still moves is left to the governor)
        lagging = np.abs(c_cmd - enc) > self.settings.stall_error_m
        moved = np.abs(enc - self._stall_enc) > 0.1 * self.settings.stall_error_m
        restart = ~lagging | moved
        self._stall_enc = np.where(restart, enc, self._stall_enc)
        self._stall_s = np.where(restart, 0.0, self._stall_s + dt)
        stalled = np.flatnonzero(self._stall_s >= self.settings.stall_time_s)
        if stalled.size:
            leg = int(stalled[0])
            self.abort(
                f'coarse axis {leg + 1} stalled: following error '
                f'{(c_cmd[leg] - enc[leg]) * 1e3:.3f} mm '
                f'for {self._stall_s[leg]:.3f} s',
                enc,
            )
            return self.step(enc, y, volts)
        if moving and not stopping and self._tau >= self.plan.duration_s:
            if self.stage == 'coarse':
                self.move_time_s = self.elapsed_s
            self.stage = 'settling'
            self._over_s = 0.0
        if self.stage in ('settling', 'done'):
            self._over_s = self._over_s + dt if used > self.settings.offload_above else 0.0
            if self._over_s >= self.settings.offload_delay_s:
                self._offload(volts)
                c_cmd, _ = self.plan.setpoint(self._tau)
        if self.stage == 'settling':
            inside = bool(np.all(np.abs(self.target - y) <= self.tolerance))
            if not inside:
                self._inside_since = None
            elif self._inside_since is None:
                self._inside_since = self.elapsed_s
            if (
                self._inside_since is not None
                and self.elapsed_s - self._inside_since >= self.settings.settle_hold_s
            ):
                self.settle_time_s = self._inside_since
                self.stage = 'done'
            elif (
                self.move_time_s is not None
                and self.elapsed_s - self.move_time_s > self.settings.settle_timeout_s
            ):
                self.abort(
                    f'the move did not settle within {self.settings.settle_timeout_s:g} s after '
                    'the coarse '
                    f'trajectory (error {((self.target - y) * [1e9, 1e9, 1e6]).round(1).tolist()} '
                    'nm, nm, urad)',
                    enc,
                )
                return self.step(enc, y, volts)
        on_path = self.stage == 'coarse' or stopping
        planned = kin.forward_closed_form(np.zeros(3), c_cmd, self.geo) if on_path else self.target
        ahead = planned
        if on_path:
            c_next, _ = self.plan.setpoint(
                min(self.plan.duration_s, self._tau + self._lambda * dt)
            )
            ahead = kin.forward_closed_form(np.zeros(3), c_next, self.geo)
        self._need = self._stroke_needed(planned, enc)
        return CoordinatorOutput(
            c_cmd,
            v_cmd,
            self.fine_coordinates(planned, enc),
            z_meas,
            planned,
            self.stage,
            used,
            self._lambda,
            ahead,
        )

    def _stroke_needed(self, pose: NDArray[np.float64], enc: NDArray[np.float64]) -> float:
        """Stroke fraction the fine stage needs in steady state to hold ``pose`` with the coarse at
        ``enc``.

        ``q = inverse_fine(pose, enc)`` (effective leg displacement), piezo displacement ``M^-1
        q``, volts ``M^-1 q k / kappa``; the coarse following error shows here before the fine
        stage has answered it.
        """
        try:
            q = kin.inverse_fine(pose, enc, self.geo)
        except KinematicsError:
            return 1.0
        volts = np.linalg.solve(self._mixing, q) / self._metres_per_volt
        s = self.settings
        return float(np.max(np.abs(volts)) / (0.5 * (s.voltage_max - s.voltage_min)))

    def _offload(self, volts: ArrayLike) -> None:
        """Move the coarse set-points by the coarse equivalent of the present fine displacement.

        Holding the pose, a fine displacement q_i of leg i is replaced by the coarse motion
        ``dc_i = (J_q)_ii / w_i q_i`` (from df_i = 0; :func:`kinematics.coarse_jacobian`), with
        ``q = M (V - V_bias) kappa / k`` the effective leg displacement in steady state.
        """
        assert self.plan is not None and self.target is not None
        dv = np.asarray(volts, dtype=float).reshape(3) - self.settings.voltage_bias
        q_eff = self._mixing @ (dv * self._metres_per_volt)
        end = self.plan.end_m
        _, jq = kin.jacobians(self.target, np.zeros(3), end, self.geo)
        w = self.target[1] - end + np.array([0.0, 0.0, self.geo.r1_m * math.sin(self.target[2])])
        dc = np.diag(jq) / w * q_eff
        self.plan = plan_coarse(end, end + dc, self.limits)
        self._tau = 0.0
        self._lambda = 1.0
        self._over_s = 0.0
        self.stage = 'offload'
        self.offload_count += 1
