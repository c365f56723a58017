"""The coarse stage: three vertical servo linear axes Y_C1..Y_C3, simulated per loop sample, and
identified.

The paper gives no coarse dynamics (it names the coarse integration as its next step), so this is
our model of a DC-servo ball-screw linear axis with a rotary encoder (parameters and their sources:
``data/coarse_stage.yaml``, docs/dual_stage.md). Per axis, a cascade:

.. math::
    p_{ref}(t) &= p_{cmd,k} + v_{ff,k} (t - t_k)                       && \\text{(drive interpolation)}\\\\
    v_{cmd} &= \\mathrm{clip}(v_{ff} + \\omega_p (p_{ref} - q(p_m)),\\ \\pm v_{max})  && \\text{(position loop)}\\\\
    a &= \\mathrm{clip}(k_v (v_{cmd} - v),\\ \\pm a_{max}) - a_c\\,\\mathrm{sign}(v) && \\text{(velocity loop, friction)}\\\\
    \\dot p_m &= v,\\quad \\dot v = a,\\qquad p_{leg} = \\mathrm{play}_b(p_m)      && \\text{(backlash)}

``q`` is the encoder (``resolution_m`` per count), ``omega_p = 2 pi position_bandwidth_hz`` (with
the fast velocity loop the position loop is first order with this bandwidth), ``k_v = 2 pi
velocity_bandwidth_hz``. Coulomb friction ``a_c`` (force / moving mass) opposes motion; at rest the
axis sticks while the drive acceleration is below ``a_c`` (stiction). Backlash is the play operator
of width ``backlash_m`` between the motor side (encoder) and the leg: the leg stops while the motor
crosses the gap. ``coarse/state`` reports the encoder position and the drive's velocity, as a real
drive does.

Integration: semi-implicit Euler with ``substeps`` per loop sample, the set-point held with its
velocity feedforward over the sample (the drive interpolates linearly between set-points).
"""  # noqa: E501

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control.errors import InvalidInputError, ModelError

__all__ = [
    'CoarseAxisParameters',
    'TrajectoryLimits',
    'CoarseStage',
    'IdentifiedAxis',
    'identify_axis',
    'load_coarse_parameters',
    'DEFAULT_COARSE_YAML',
]

#: The parameter file shipped with the package (package data, so the ROS-free core finds it without
#: ROS).
DEFAULT_COARSE_YAML = Path(__file__).resolve().parent / 'data' / 'coarse_stage.yaml'


def _positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise ModelError(
            f'coarse parameter {name} must be finite and {">=" if allow_zero else ">"} 0, got '
            f'{value!r}'
        )


@dataclass(frozen=True)
class CoarseAxisParameters:
    """One coarse servo axis (identical for the three legs), SI. Defaults:
    ``data/coarse_stage.yaml``.

    Attributes
    ----------
    position_bandwidth_hz : float
        Position-loop bandwidth f_p; omega_p = 2 pi f_p (1/s) is the proportional gain.
    velocity_bandwidth_hz : float
        Velocity-loop bandwidth f_v; k_v = 2 pi f_v (1/s).
    velocity_max_m_s, acceleration_max_m_s2 : float
        Drive limits.
    resolution_m : float
        Encoder count (m); 0 = ideal encoder.
    backlash_m : float
        Play between the encoder side and the leg (m); 0 = none.
    coulomb_friction_m_s2 : float
        Coulomb friction as a deceleration (N/kg); 0 = none.
    travel_min_m, travel_max_m : float
        Travel of the axis (m).
    substeps : int
        Integration substeps per loop sample.
    """

    position_bandwidth_hz: float = 20.0
    velocity_bandwidth_hz: float = 100.0
    velocity_max_m_s: float = 0.030
    acceleration_max_m_s2: float = 0.4
    resolution_m: float = 1e-6
    backlash_m: float = 0.0
    coulomb_friction_m_s2: float = 0.0
    travel_min_m: float = -0.005
    travel_max_m: float = 0.056
    substeps: int = 5

    def __post_init__(self) -> None:
        """Reject non-physical values, naming the field."""
        for name in (
            'position_bandwidth_hz',
            'velocity_bandwidth_hz',
            'velocity_max_m_s',
            'acceleration_max_m_s2',
        ):
            _positive(name, float(getattr(self, name)))
        for name in ('resolution_m', 'backlash_m', 'coulomb_friction_m_s2'):
            _positive(name, float(getattr(self, name)), allow_zero=True)
        if not (
            math.isfinite(self.travel_min_m)
            and math.isfinite(self.travel_max_m)
            and self.travel_min_m < self.travel_max_m
        ):
            raise ModelError(
                f'coarse travel must be finite with travel_min_m < travel_max_m, got '
                f'{self.travel_min_m!r} .. {self.travel_max_m!r}'
            )
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ModelError(
                f'coarse parameter substeps must be an integer >= 1, got {self.substeps!r}'
            )
        if self.coulomb_friction_m_s2 >= self.acceleration_max_m_s2:
            raise ModelError(
                f'coulomb_friction_m_s2 ({self.coulomb_friction_m_s2}) must be below '
                f'acceleration_max_m_s2 ({self.acceleration_max_m_s2}): the drive could not move'
            )

    @property
    def omega_p(self) -> float:
        """Position-loop gain omega_p = 2 pi f_p (1/s)."""
        return 2.0 * math.pi * self.position_bandwidth_hz

    @property
    def k_v(self) -> float:
        """Velocity-loop gain k_v = 2 pi f_v (1/s)."""
        return 2.0 * math.pi * self.velocity_bandwidth_hz


@dataclass(frozen=True)
class TrajectoryLimits:
    """Limits of the planned coarse trajectory per axis (below the drive limits, so the servo keeps
    up)."""

    velocity_max_m_s: float = 0.025
    acceleration_max_m_s2: float = 0.25
    jerk_max_m_s3: float = 5.0

    def __post_init__(self) -> None:
        """All three finite and > 0."""
        for f in fields(self):
            _positive(f.name, float(getattr(self, f.name)))


def load_coarse_parameters(
    path: str | Path | None = None, *, nonideal: bool = False
) -> tuple[CoarseAxisParameters, TrajectoryLimits]:
    """Read the coarse-stage YAML (default: the packaged ``data/coarse_stage.yaml``).

    Parameters
    ----------
    path : path-like, optional
    nonideal : bool, keyword-only
        Take backlash and friction from the file's ``nonideal`` block (else those of ``axis``).

    Raises
    ------
    ModelError
        If the file cannot be read, has unknown keys or invalid values (the message names them).
    """
    import yaml

    p = Path(path) if path is not None else DEFAULT_COARSE_YAML
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ModelError(f'cannot read the coarse-stage parameters {p}: {exc}') from None
    if not isinstance(data, Mapping):
        raise ModelError(f'{p}: expected a mapping with blocks axis, nonideal, trajectory')

    def block(name: str, cls: type) -> dict[str, Any]:
        values = data.get(name) or {}
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ModelError(
                f'{p}: unknown key(s) {sorted(unknown)} in block {name!r}; known: {sorted(known)}'
            )
        return dict(values)

    axis_values = block('axis', CoarseAxisParameters)
    if nonideal:
        extra = data.get('nonideal') or {}
        unknown = set(extra) - {'backlash_m', 'coulomb_friction_m_s2'}
        if unknown:
            raise ModelError(f'{p}: unknown key(s) {sorted(unknown)} in block nonideal')
        axis_values.update(extra)
    try:
        typed: dict[str, Any] = {
            k: (int(v) if k == 'substeps' else float(v)) for k, v in axis_values.items()
        }
        axis = CoarseAxisParameters(**typed)
        traj = TrajectoryLimits(
            **{k: float(v) for k, v in block('trajectory', TrajectoryLimits).items()}
        )
    except (TypeError, ValueError) as exc:
        raise ModelError(f'{p}: {exc}') from None
    return axis, traj


class CoarseStage:
    """Three coarse axes simulated sample by sample (model: module docstring).

    Parameters
    ----------
    dt_s : float
        Loop sample period (s).
    params : CoarseAxisParameters, optional
    initial_m : array_like, shape (3,)
        Initial leg positions (m); the motor sides start centred in their backlash gap.

    Usage: read :meth:`encoder_m` / :meth:`velocity_m_s` (coarse/state at sample k), then
    :meth:`advance` with the set-point and velocity feedforward in force over the sample.
    """

    def __init__(
        self,
        dt_s: float,
        params: CoarseAxisParameters | None = None,
        *,
        initial_m: ArrayLike = (0.0, 0.0, 0.0),
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ModelError(f'dt_s must be finite and > 0, got {dt_s!r}')
        self.dt_s = float(dt_s)
        self.params = params if params is not None else CoarseAxisParameters()
        init = np.asarray(initial_m, dtype=float).reshape(-1)
        if init.shape != (3,) or not np.all(np.isfinite(init)):
            raise InvalidInputError(
                f'initial_m must be 3 finite positions, got {np.asarray(initial_m).tolist()}'
            )
        self._initial = [float(v) for v in init]
        self.reset()

    def reset(self) -> None:
        """Back to rest at the initial positions, no stall."""
        self.motor = list(self._initial)
        self.leg = list(self._initial)
        self.velocity = [0.0, 0.0, 0.0]
        self.stalled = [False, False, False]
        self.k = 0

    def stall(self, leg: int, stalled: bool = True) -> None:
        """Fault injection: a stalled axis (jammed screw, tripped drive) does not move whatever it
        is told."""
        self.stalled[leg] = bool(stalled)
        if stalled:
            self.velocity[leg] = 0.0

    def _count(self, value: float) -> float:
        res = self.params.resolution_m
        return round(value / res) * res if res > 0 else value

    def encoder_m(self) -> NDArray[np.float64]:
        """Encoder positions (m), quantised to the resolution: what coarse/state reports."""
        return np.array([self._count(v) for v in self.motor])

    def velocity_m_s(self) -> NDArray[np.float64]:
        """Drive velocities (m/s)."""
        return np.array(self.velocity)

    def leg_m(self) -> NDArray[np.float64]:
        """True leg positions Y_C (m), after the backlash: what the mechanism sees."""
        return np.array(self.leg)

    def advance(self, position_cmd_m: ArrayLike, velocity_ff_m_s: ArrayLike) -> None:
        """Hold the set-points (with their velocity feedforward) over one sample and step to k + 1.

        Set-points outside the travel are clamped to it (a drive's software limits).

        Raises
        ------
        InvalidInputError
            If a set-point or feedforward is not finite (state unchanged).
        """
        pc = np.asarray(position_cmd_m, dtype=float).reshape(-1)
        vf = np.asarray(velocity_ff_m_s, dtype=float).reshape(-1)
        if (
            pc.shape != (3,)
            or vf.shape != (3,)
            or not (np.all(np.isfinite(pc)) and np.all(np.isfinite(vf)))
        ):
            raise InvalidInputError(
                f'coarse set-points must be 3 finite positions and 3 finite velocities, got '
                f'{pc.tolist()} and {vf.tolist()}'
            )
        par = self.params
        n = par.substeps
        h = self.dt_s / n
        wp, kv, vmax, amax, fc = (
            par.omega_p,
            par.k_v,
            par.velocity_max_m_s,
            par.acceleration_max_m_s2,
            par.coulomb_friction_m_s2,
        )
        half_gap = 0.5 * par.backlash_m
        lo, hi = par.travel_min_m, par.travel_max_m
        for i in range(3):
            if self.stalled[i]:
                continue
            p_cmd = min(max(float(pc[i]), lo), hi)
            v_ff = float(vf[i])
            pm, v, leg = self.motor[i], self.velocity[i], self.leg[i]
            for j in range(n):
                p_ref = p_cmd + v_ff * (j * h)
                v_cmd = v_ff + wp * (p_ref - self._count(pm))
                v_cmd = vmax if v_cmd > vmax else (-vmax if v_cmd < -vmax else v_cmd)
                drive = kv * (v_cmd - v)
                drive = amax if drive > amax else (-amax if drive < -amax else drive)
                if v == 0.0:
                    if abs(drive) <= fc:
                        continue  # stiction: the drive cannot break the axis loose
                    a = drive - math.copysign(fc, drive)
                    v = a * h
                else:
                    v_new = v + (drive - math.copysign(fc, v)) * h
                    v = (
                        0.0 if v_new * v < 0.0 else v_new
                    )  # through zero: stop; stiction decides next
                pm += v * h
                if pm - leg > half_gap:
                    leg = pm - half_gap
                elif leg - pm > half_gap:
                    leg = pm + half_gap
            self.motor[i], self.velocity[i], self.leg[i] = pm, v, leg
        self.k += 1


@dataclass(frozen=True)
class IdentifiedAxis:
    """What :func:`identify_axis` recovers from a recorded run of one coarse axis.

    Attributes
    ----------
    position_bandwidth_hz, velocity_bandwidth_hz : float
        From a least-squares fit of the cascade in the unsaturated samples.
    velocity_max_m_s, acceleration_max_m_s2 : float
        The largest |velocity| and |acceleration| seen (lower bounds unless ``*_limit_reached``).
    velocity_limit_reached, acceleration_limit_reached : bool
        True when the record holds a plateau at that limit (more than 5 % of the samples within 2 %
        of it).
    coulomb_friction_m_s2 : float
        Friction term of the fit (0 when none is seen).
    samples_used : int
        Samples in the least-squares fit.
    """

    position_bandwidth_hz: float
    velocity_bandwidth_hz: float
    velocity_max_m_s: float
    acceleration_max_m_s2: float
    velocity_limit_reached: bool
    acceleration_limit_reached: bool
    coulomb_friction_m_s2: float
    samples_used: int

    def as_parameters(self, base: CoarseAxisParameters | None = None) -> CoarseAxisParameters:
        """A parameter set with the identified values (the rest from ``base``)."""
        return replace(
            base or CoarseAxisParameters(),
            position_bandwidth_hz=self.position_bandwidth_hz,
            velocity_bandwidth_hz=self.velocity_bandwidth_hz,
            velocity_max_m_s=self.velocity_max_m_s,
            acceleration_max_m_s2=self.acceleration_max_m_s2,
            coulomb_friction_m_s2=max(0.0, self.coulomb_friction_m_s2),
        )


def identify_axis(
    t_s: ArrayLike,
    position_m: ArrayLike,
    velocity_m_s: ArrayLike,
    *,
    cmd_t_s: ArrayLike,
    cmd_position_m: ArrayLike,
    cmd_velocity_m_s: ArrayLike,
) -> IdentifiedAxis:
    """Identify one axis from its recorded state (coarse/state) and set-points
    (coarse/position_cmd).

    Limits: the largest |v| and the 99.5th percentile of |dv/dt| (central differences). Loop gains:
    over the samples that are far from both limits (|v| < 0.8 v_max, |dv/dt| < 0.8 a_max) and
    moving, the velocity-loop equation ``dv/dt = k_v (v_ff + omega_p e - v) - a_c sign(v)`` with
    ``e = p_ref - p`` is linear in ``(k_v, k_v omega_p, a_c)``: least squares on ``[v_ff - v, e,
    -sign(v)]``. The set-point in force at each sample is the last one at or before it (a command
    answers the sample it is stamped for), extrapolated with its feedforward.

    Raises
    ------
    InvalidInputError
        With fewer than 20 usable samples, non-increasing times, or no unsaturated motion to fit.
    """
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(position_m, dtype=float)
    v = np.asarray(velocity_m_s, dtype=float)
    ct = np.asarray(cmd_t_s, dtype=float)
    cp = np.asarray(cmd_position_m, dtype=float)
    cv = np.asarray(cmd_velocity_m_s, dtype=float)
    if t.size < 20 or p.shape != t.shape or v.shape != t.shape:
        raise InvalidInputError(
            f'identify_axis needs at least 20 state samples with position and velocity, got '
            f'{t.size}'
        )
    if ct.size == 0 or cp.shape != ct.shape or cv.shape != ct.shape:
        raise InvalidInputError(
            'identify_axis needs the set-points (times, positions, velocities) of the run'
        )
    if np.any(np.diff(t) <= 0):
        raise InvalidInputError('coarse state times must be strictly increasing')
    # midpoint (trapezoidal) form: dv/dt over each sample interval against the regressors averaged
    # over it
    dt = np.diff(t)
    accel = np.diff(v) / dt
    vmax = float(np.max(np.abs(v)))
    amax = float(np.percentile(np.abs(accel), 99.5))
    idx = np.searchsorted(ct, t + 1e-12, side='right') - 1
    valid = idx >= 0
    idx = np.clip(idx, 0, None)
    p_ref = cp[idx] + cv[idx] * (t - ct[idx])
    v_ff = cv[idx]
    err = p_ref - p

    def mid(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return 0.5 * (x[1:] + x[:-1])

    v_mid = mid(v)
    # a new set-point inside an interval is fine when it continues the previous one (a planned
    # trajectory)
    p_ref_next = cp[idx[:-1]] + cv[idx[:-1]] * (t[1:] - ct[idx[:-1]])
    same_cmd = (
        (np.abs(p_ref_next - p_ref[1:]) <= 1e-12 + 1e-9 * np.abs(p_ref[1:]))
        & valid[1:]
        & valid[:-1]
    )
    moving = (v[1:] != 0.0) & (v[:-1] != 0.0) & (np.sign(v[1:]) == np.sign(v[:-1]))
    use = same_cmd & moving & (np.abs(v_mid) < 0.8 * vmax) & (np.abs(accel) < 0.8 * amax)
    if int(np.sum(use)) < 10:
        raise InvalidInputError(
            'no unsaturated motion in the record to fit the loop gains: record small steps '
            '(tens of micrometres) as well as large ones'
        )
    a_mat = np.column_stack([mid(v_ff - v)[use], mid(err)[use], -np.sign(v_mid[use])])
    theta, *_ = np.linalg.lstsq(a_mat, accel[use], rcond=None)
    k_v, k_v_wp, friction = (float(x) for x in theta)
    if not (k_v > 0 and k_v_wp > 0):
        raise InvalidInputError(
            f'the fit found no stable cascade (k_v = {k_v:.3g}, k_v omega_p = {k_v_wp:.3g}); '
            'is this a coarse axis run with its set-points?'
        )
    near_v = np.abs(np.abs(v) - vmax) <= 0.02 * vmax
    near_a = np.abs(np.abs(accel) - amax) <= 0.02 * amax
    return IdentifiedAxis(
        position_bandwidth_hz=k_v_wp / k_v / (2 * math.pi),
        velocity_bandwidth_hz=k_v / (2 * math.pi),
        velocity_max_m_s=vmax,
        acceleration_max_m_s2=amax,
        velocity_limit_reached=bool(np.mean(near_v) > 0.05),
        acceleration_limit_reached=bool(np.mean(near_a) > 0.05),
        coulomb_friction_m_s2=friction,
        samples_used=int(np.sum(use)),
    )
