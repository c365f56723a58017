"""Kinematics of the 3-DOF micro parallel mechanism (paper Sec. III.A-B, eqs. 1-6) and the scale
model.

Coordinates (SI): x along the rotation axis (horizontal), y vertical (the coarse actuators'
direction), z completes the right-handed frame; alpha is the rotation of the end effector about x.
Pose ``p = (x, y, alpha)``, fine inputs ``q = (X_f1, X_f2, X_f3)`` (horizontal piezo
displacements), coarse inputs ``c = (Y_c1, Y_c2, Y_c3)`` (vertical).

Joints (from the constraint equations): ``P1 = (x - R1, y, 0)``, ``P2 = (x + R1, y, 0)``, ``P3 =
(x, y + R1 sin(alpha), R1 cos(alpha))``; ``B1 = (-R3 + X_f1, Y_c1, 0)``, ``B2 = (R3 - X_f2, Y_c2,
0)``, ``B3 = (0, Y_c3, R3 - X_f3)``. Every fine actuator pushes its base joint inwards for positive
X_f. The link constraint ``||P_i - B_i|| = L`` (eq. 1) then reads

.. math::
    f_1 &= (x - R_1 + R_3 - X_{f1})^2 + (y - Y_{c1})^2 - L^2 = 0 \\quad (2)\\\\
    f_2 &= (x + R_1 - R_3 + X_{f2})^2 + (y - Y_{c2})^2 - L^2 = 0 \\quad (3,\\ corrected)\\\\
    f_3 &= (-R_1\\cos\\alpha + R_3 - X_{f3})^2 + x^2 + (R_1 \\sin\\alpha + y - Y_{c3})^2 - L^2 = 0 \\quad (4)

**Typo resolved:** the paper prints eq. (3) with ``- X_f2`` but its J_q has ``+ X_f2`` in entry (2,
2). Only ``+ X_f2`` (leg 2 mirrored, pushing inwards like leg 1) gives the sign pattern of eq. (9),
x ~ V1 - V2 and y ~ V1 + V2 with equal gains for identical legs; with ``- X_f2`` x would follow V1
+ V2. We use ``+ X_f2``.

**Second typo:** the printed J_p is a copy of J_q. Differentiating f(p, q) = 0 gives ``(df/dp) dp +
(df/dq) dq = 0``, so with ``J_p = df/dp`` (full 3x3) and ``J_q = -df/dq`` (diagonal) eq. (5) ``J_p
dp = J_q dq`` and eq. (6) ``J_f = J_p^-1 J_q`` hold (the common factor 2 cancels).

The geometry is not given in the paper; defaults (docs/modelling.md) are chosen so that R1 and the
link inclination reproduce the identified x, y and alpha-(V1, V2) gains of eq. (9), and that the
whole stated workspace (5 mm x 5 mm, +/-50 deg) is reachable.
"""  # noqa: E501

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control.errors import ConvergenceError, KinematicsError, UnreachablePoseError

__all__ = [
    'Geometry',
    'ScaleGeometry',
    'WORKSPACE',
    'constraints',
    'inverse_fine',
    'inverse_coarse',
    'forward',
    'forward_closed_form',
    'coarse_jacobian',
    'jacobians',
    'fine_jacobian',
    'pose_from_scales',
    'scales_from_pose',
]

#: Stated workspace of the paper (Sec. II.A): x, y in +/-2.5 mm, alpha in +/-50 deg (SI).
WORKSPACE: dict[str, tuple[float, float]] = {
    'x': (-2.5e-3, 2.5e-3),
    'y': (-2.5e-3, 2.5e-3),
    'alpha': (-np.deg2rad(50.0), np.deg2rad(50.0)),
}

# The identified gains of eq. (9) fix two ratios of the geometry (docs/modelling.md):
#   y row / x row  = (R3 - R1)/(y - Y_c)        = 510.4 / 621.9
#   alpha(V1) / x  = -(R3 - R1)/((y - Y_c) R1)  = -16.52 / 621.9 (per mm)
_TAN_LINK = 510.4 / 621.9  # horizontal / vertical extent of legs 1 and 2 at the nominal pose
_R1_M = (510.4 / 16.52) * 1e-3  # 30.90 mm


@dataclass(frozen=True)
class Geometry:
    """Mechanism geometry (SI). Defaults: docs/modelling.md.

    Attributes
    ----------
    r1_m : float
        Radius of the moving platform, |O'P_i| (default 30.90 mm, from the alpha row of eq. 9).
    link_length_m : float
        Link length L (default 26 mm).
    r3_m : float or None
        Radius of the base, |O b_i|. Default: R1 - L sin(theta) with tan(theta) = 510.4/621.9, the
        link inclination implied by eq. (9) (14.40 mm).

    Notes
    -----
    The platform hangs below the coarse joints (y - Y_c < 0) and the base joints sit inside the
    platform joints (R3 < R1). This is the assembly for which the whole workspace is reachable
    *and* free of singularities: with the platform above the joints (y - Y_c > 0, R3 > R1) the link
    inclination of eq. (9) puts a parallel singularity of leg 3 (J_p[2, 2] = 0) inside alpha in
    [-50, 0] deg (docs/modelling.md).
    """

    r1_m: float = _R1_M
    link_length_m: float = 26e-3
    r3_m: float | None = None

    def __post_init__(self) -> None:
        """Fill the default R3 and validate."""
        if self.r3_m is None:
            sin_theta = _TAN_LINK / np.hypot(1.0, _TAN_LINK)
            object.__setattr__(self, 'r3_m', self.r1_m - self.link_length_m * sin_theta)
        for name in ('r1_m', 'link_length_m', 'r3_m'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise KinematicsError(f'{name} must be finite and > 0, got {value!r}')

    @property
    def r3(self) -> float:
        """R3 as a float (always set after construction)."""
        assert self.r3_m is not None  # __post_init__ sets it
        return float(self.r3_m)

    def nominal_coarse(self) -> NDArray[np.float64]:
        """Coarse positions that put the platform at pose (0, 0, 0) with X_f = 0: Y_ci = sqrt(L^2 -
        (R3-R1)^2)."""
        return inverse_coarse(np.zeros(3), np.zeros(3), self)


def _as3(value: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise KinematicsError(f'{name} must be 3 finite numbers, got {np.asarray(value).tolist()}')
    return arr


def _leg_terms(
    pose: NDArray[np.float64],
    fine: NDArray[np.float64],
    coarse: NDArray[np.float64],
    geo: Geometry,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Components (horizontal u, out-of-plane o, vertical w) of P_i - B_i for the three legs."""
    x, y, alpha = pose
    r1, r3 = geo.r1_m, geo.r3
    u = np.array(
        [x - r1 + r3 - fine[0], x + r1 - r3 + fine[1], -r1 * np.cos(alpha) + r3 - fine[2]]
    )
    o = np.array([0.0, 0.0, x])
    w = np.array([y - coarse[0], y - coarse[1], r1 * np.sin(alpha) + y - coarse[2]])
    return u, o, w


def constraints(
    pose: ArrayLike, fine: ArrayLike, coarse: ArrayLike, geo: Geometry | None = None
) -> NDArray[np.float64]:
    """Residuals f_i = ||P_i - B_i||^2 - L^2 of eqs. (2), (3) corrected, (4) (m^2)."""
    g = geo if geo is not None else Geometry()
    u, o, w = _leg_terms(_as3(pose, 'pose'), _as3(fine, 'fine'), _as3(coarse, 'coarse'), g)
    return u**2 + o**2 + w**2 - g.link_length_m**2


def _pose_text(pose: NDArray[np.float64]) -> str:
    return (
        f'(x={pose[0] * 1e3:.4f} mm, y={pose[1] * 1e3:.4f} mm, '
        f'alpha={np.rad2deg(pose[2]):.4f} deg)'
    )


def inverse_fine(
    pose: ArrayLike, coarse: ArrayLike, geo: Geometry | None = None
) -> NDArray[np.float64]:
    """Fine inputs X_f that realise ``pose`` for the given coarse positions: closed form per leg.

    From eqs. (2)-(4), on the assembly branch of the nominal pose (horizontal components of legs 1
    and 3 negative, of leg 2 positive, as R3 < R1)::

        X_f1 = x - R1 + R3 + sqrt(L^2 - (y - Y_c1)^2)
        X_f2 = -x - R1 + R3 + sqrt(L^2 - (y - Y_c2)^2)
        X_f3 = R3 - R1 cos(alpha) + sqrt(L^2 - x^2 - (R1 sin(alpha) + y - Y_c3)^2)

    Raises
    ------
    UnreachablePoseError
        If a leg cannot close (negative radicand); the message names the pose and the leg.
    """
    g = geo if geo is not None else Geometry()
    p, c = _as3(pose, 'pose'), _as3(coarse, 'coarse')
    x, y, alpha = p
    r1, r3, length = g.r1_m, g.r3, g.link_length_m
    rad = np.array(
        [
            length**2 - (y - c[0]) ** 2,
            length**2 - (y - c[1]) ** 2,
            length**2 - x**2 - (r1 * np.sin(alpha) + y - c[2]) ** 2,
        ]
    )
    bad = np.flatnonzero(rad < 0)
    if bad.size:
        raise UnreachablePoseError(
            f'pose {_pose_text(p)} is unreachable: leg {int(bad[0]) + 1} cannot close '
            f'for coarse positions {(c * 1e3).round(4).tolist()} mm'
        )
    root = np.sqrt(rad)
    return np.array(
        [x - r1 + r3 + root[0], -x - r1 + r3 + root[1], r3 - r1 * np.cos(alpha) + root[2]]
    )


def inverse_coarse(
    pose: ArrayLike, fine: ArrayLike, geo: Geometry | None = None
) -> NDArray[np.float64]:
    """Coarse positions Y_c that realise ``pose`` for given fine inputs: closed form per leg (y -
    Y_c < 0).

    Raises
    ------
    UnreachablePoseError
        If a leg's horizontal extent exceeds the link length; the message names the pose and the
        leg.
    """
    g = geo if geo is not None else Geometry()
    p, q = _as3(pose, 'pose'), _as3(fine, 'fine')
    zeros = np.zeros(3)
    u, o, _ = _leg_terms(p, q, zeros, g)
    rad = g.link_length_m**2 - u**2 - o**2
    bad = np.flatnonzero(rad < 0)
    if bad.size:
        raise UnreachablePoseError(
            f'pose {_pose_text(p)} is unreachable: leg {int(bad[0]) + 1} is '
            f'{np.sqrt(u[bad[0]] ** 2 + o[bad[0]] ** 2) * 1e3:.3f} mm wide, longer '
            f'than the link ({g.link_length_m * 1e3:.3f} mm)'
        )
    x, y, alpha = p
    root = np.sqrt(rad)
    return np.array([y + root[0], y + root[1], g.r1_m * np.sin(alpha) + y + root[2]])


def jacobians(
    pose: ArrayLike, fine: ArrayLike, coarse: ArrayLike, geo: Geometry | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """J_p = df/dp (3x3) and J_q = -df/dq (diagonal) at a configuration (eq. 5, factor 2 dropped).

    With u_i, w_i the horizontal and vertical components of P_i - B_i (see :func:`constraints`)::

        J_p = [[ u1, w1, 0 ],
               [ u2, w2, 0 ],
               [ x,  w3, R1 (u3 sin(alpha) + w3 cos(alpha)) ]]
        J_q = diag(u1, -u2, u3)
    """
    g = geo if geo is not None else Geometry()
    p = _as3(pose, 'pose')
    u, _, w = _leg_terms(p, _as3(fine, 'fine'), _as3(coarse, 'coarse'), g)
    x, _, alpha = p
    jp = np.array(
        [
            [u[0], w[0], 0.0],
            [u[1], w[1], 0.0],
            [x, w[2], g.r1_m * (u[2] * np.sin(alpha) + w[2] * np.cos(alpha))],
        ]
    )
    jq = np.diag([u[0], -u[1], u[2]])
    return jp, jq


def fine_jacobian(
    pose: ArrayLike, fine: ArrayLike, coarse: ArrayLike, geo: Geometry | None = None
) -> NDArray[np.float64]:
    """J_f = J_p^-1 J_q (eq. 6): dp = J_f dq at fixed coarse positions.

    Raises
    ------
    KinematicsError
        At a singular configuration (J_p not invertible).
    """
    jp, jq = jacobians(pose, fine, coarse, geo)
    if abs(np.linalg.det(jp)) < 1e-18 * max(1.0, np.max(np.abs(jp))) ** 3:
        raise KinematicsError(f'singular configuration at pose {_pose_text(_as3(pose, "pose"))}')
    return np.asarray(np.linalg.solve(jp, jq), dtype=np.float64)


def _newton(
    pose0: NDArray[np.float64],
    fine: NDArray[np.float64],
    coarse: NDArray[np.float64],
    geo: Geometry,
    tol_m: float,
    max_iter: int,
) -> NDArray[np.float64]:
    """Damped Newton on eqs. (2)-(4) for the pose; raises ConvergenceError if it fails."""
    p = pose0.copy()
    scale = 2.0 * geo.link_length_m
    f = constraints(p, fine, coarse, geo)
    for _ in range(max_iter):
        if np.max(np.abs(f)) / scale < tol_m:
            return p
        jp, _ = jacobians(p, fine, coarse, geo)
        try:
            dp = np.linalg.solve(jp, -0.5 * f)
        except np.linalg.LinAlgError:
            raise ConvergenceError(
                f'forward kinematics hit a singular configuration at {_pose_text(p)}'
            ) from None
        norm0 = np.linalg.norm(f)
        step = 1.0
        while True:
            trial = p + step * dp
            f_trial = constraints(trial, fine, coarse, geo)
            if np.linalg.norm(f_trial) < norm0 or step < 1e-6:
                break
            step *= 0.5
        p, f = trial, f_trial
    if np.max(np.abs(f)) / scale < tol_m:
        return p
    raise ConvergenceError(
        f'forward kinematics did not converge in {max_iter} iterations '
        f'(residual {np.max(np.abs(f)) / scale:.3e} m) for fine {fine.tolist()} m, '
        f'coarse {coarse.tolist()} m'
    )


def forward(
    fine: ArrayLike,
    coarse: ArrayLike,
    geo: Geometry | None = None,
    *,
    guess: ArrayLike | None = None,
    tol_m: float = 1e-13,
    max_iter: int = 50,
    continuation_steps: int = 16,
) -> NDArray[np.float64]:
    """Pose from fine and coarse inputs by Newton's method on eqs. (2)-(4).

    Each Newton iteration solves ``J_p dp = -f / 2`` and halves the step until the residual norm
    decreases (backtracking). Converged when the scaled residual ``max|f_i| / (2 L)`` (a length) is
    below ``tol_m``.

    Eq. (4) has several solutions in alpha for the same inputs (assembly modes), so "the" forward
    kinematics is the solution connected to the nominal assembly. Without a ``guess`` it is found
    by continuation: the inputs move from the nominal configuration (pose 0, X_f = 0, nominal Y_c)
    to the requested ones in ``continuation_steps`` equal steps, each solved by Newton from the
    previous pose. With a ``guess`` (e.g. the last measured pose) a single Newton solve starts
    there. In both cases the result must be a fixed point of :func:`inverse_fine` (same leg
    branches); anything else is an error, never a silently wrong pose.

    Parameters
    ----------
    fine, coarse : array_like, shape (3,)
        X_f (m) and Y_c (m).
    geo : Geometry, optional
    guess : array_like, optional, keyword-only
        Starting pose for a single Newton solve.
    tol_m : float, keyword-only
        Residual tolerance (m).
    max_iter : int, keyword-only
        Newton iterations per solve.
    continuation_steps : int, keyword-only
        Steps of the continuation when no guess is given.

    Raises
    ------
    ConvergenceError
        If Newton does not converge or lands on another assembly branch.
    """
    g = geo if geo is not None else Geometry()
    q, c = _as3(fine, 'fine'), _as3(coarse, 'coarse')
    if guess is not None:
        p = _newton(_as3(guess, 'guess'), q, c, g, tol_m, max_iter)
    else:
        c_nom = g.nominal_coarse()
        p = np.zeros(3)
        for s in np.linspace(0.0, 1.0, max(1, continuation_steps) + 1)[1:]:
            p = _newton(p, s * q, c_nom + s * (c - c_nom), g, tol_m, max_iter)
    try:
        branch = inverse_fine(p, c, g)
    except UnreachablePoseError:
        branch = np.full(3, np.inf)
    if np.max(np.abs(branch - q)) > 1e-9:
        raise ConvergenceError(
            f'forward kinematics converged to another assembly branch at {_pose_text(p)}'
        )
    return p


def forward_closed_form(
    fine: ArrayLike, coarse: ArrayLike, geo: Geometry | None = None
) -> NDArray[np.float64]:
    """Pose from fine and coarse inputs in closed form (no iteration): the per-sample forward
    kinematics.

    Legs 1 and 2 (eqs. 2, 3) do not involve alpha: the point (x, y) lies on two circles of radius L
    centred at ``A = (R1 - R3 + X_f1, Y_c1)`` and ``B = -(R1 - R3 + X_f2), Y_c2)``. With ``m = (A +
    B)/2``, ``h = |B - A|/2`` and ``n`` the unit vector of ``B - A`` turned by +90 deg, the nominal
    assembly (platform below the joints) is ``(x, y) = m + sqrt(L^2 - h^2) n``. Eq. (4) is then ``a
    cos(alpha) + b sin(alpha) = k`` with ``a = -2 R1 (R3 - X_f3)``, ``b = 2 R1 (y - Y_c3)``, ``k =
    L^2 - R1^2 - (R3 - X_f3)^2 - x^2 - (y - Y_c3)^2``: ``alpha = atan2(b, a) -/+ acos(k / hypot(a,
    b))``, the root on the nominal branch (leg 3's horizontal and vertical components both
    negative; the smaller |alpha| if both are). Agrees with :func:`forward` (Newton) to 1e-12 m
    over the workspace (tests).

    Raises
    ------
    UnreachablePoseError
        If legs 1 and 2 cannot meet (circles apart) or leg 3 cannot close.
    """
    g = geo if geo is not None else Geometry()
    q, c = _as3(fine, 'fine'), _as3(coarse, 'coarse')
    r1, r3, length = g.r1_m, g.r3, g.link_length_m
    ax, ay = r1 - r3 + q[0], c[0]
    bx, by = -(r1 - r3 + q[1]), c[1]
    dx, dy = bx - ax, by - ay
    dist = math.hypot(dx, dy)
    half = 0.5 * dist
    if not (0.0 < half < length):
        raise UnreachablePoseError(
            f'legs 1 and 2 cannot meet for fine {q.tolist()} m, coarse {c.tolist()} m'
        )
    s = math.sqrt(length * length - half * half)
    x = 0.5 * (ax + bx) - s * dy / dist
    y = 0.5 * (ay + by) + s * dx / dist
    e = r3 - q[2]
    w0 = y - c[2]
    a, b = -2.0 * r1 * e, 2.0 * r1 * w0
    k = length * length - r1 * r1 - e * e - x * x - w0 * w0
    rho = math.hypot(a, b)
    if rho == 0.0 or abs(k) > rho:
        raise UnreachablePoseError(
            f'leg 3 cannot close for fine {q.tolist()} m, coarse {c.tolist()} m'
        )
    phi, spread = math.atan2(b, a), math.acos(k / rho)
    best = None
    for alpha in (phi - spread, phi + spread):
        alpha = math.remainder(alpha, 2.0 * math.pi)
        if -r1 * math.cos(alpha) + e < 0.0 and r1 * math.sin(alpha) + w0 < 0.0:
            if best is None or abs(alpha) < abs(best):
                best = alpha
    if best is None:
        raise UnreachablePoseError(
            f'leg 3 has no solution on the nominal assembly branch for fine {q.tolist()} m, '
            f'coarse {c.tolist()} m'
        )
    return np.array([x, y, best])


def coarse_jacobian(
    pose: ArrayLike, fine: ArrayLike, coarse: ArrayLike, geo: Geometry | None = None
) -> NDArray[np.float64]:
    """J_c = J_p^-1 diag(w): dp = J_c dc at fixed fine inputs (from eq. 5 with df_i/dY_ci = -2
    w_i).

    With the fine Jacobian ``J_f = J_p^-1 J_q`` this gives the coarse motion that replaces a fine
    one leg by leg: ``dc_i = (J_q)_ii / w_i dX_fi`` (no coupling between legs).
    """
    g = geo if geo is not None else Geometry()
    p = _as3(pose, 'pose')
    jp, _ = jacobians(p, fine, coarse, g)
    _, _, w = _leg_terms(p, _as3(fine, 'fine'), _as3(coarse, 'coarse'), g)
    return np.asarray(np.linalg.solve(jp, np.diag(w)), dtype=np.float64)


@dataclass(frozen=True)
class ScaleGeometry:
    """Where the three linear scales read the end effector (our definition; the paper shows only a
    photo).

    ``scale_1`` reads x; ``scale_2`` reads y at the rotation axis; ``scale_3`` reads the vertical
    displacement of a point at ``radius_m`` from the axis: ``s3 = y + radius_m sin(alpha)``.
    Readings are relative to the nominal pose (0, 0, 0) (m).
    """

    radius_m: float = _R1_M

    def __post_init__(self) -> None:
        """Validate the radius."""
        if not (np.isfinite(self.radius_m) and self.radius_m > 0):
            raise KinematicsError(f'radius_m must be > 0, got {self.radius_m!r}')


def scales_from_pose(pose: ArrayLike, scales: ScaleGeometry | None = None) -> NDArray[np.float64]:
    """Scale readings (m) for a pose: (x, y, y + r sin(alpha))."""
    s = scales if scales is not None else ScaleGeometry()
    x, y, alpha = _as3(pose, 'pose')
    return np.array([x, y, y + s.radius_m * np.sin(alpha)])


def pose_from_scales(
    readings: ArrayLike, scales: ScaleGeometry | None = None
) -> NDArray[np.float64]:
    """Pose (m, m, rad) from scale readings: x = s1, y = s2, alpha = asin((s3 - s2)/r).

    Raises
    ------
    KinematicsError
        If the readings are not finite or imply |sin(alpha)| > 1.
    """
    s = scales if scales is not None else ScaleGeometry()
    r = _as3(readings, 'scale readings')
    ratio = (r[2] - r[1]) / s.radius_m
    if abs(ratio) > 1.0:
        raise KinematicsError(
            f'scale readings {r.tolist()} m imply |sin(alpha)| = {abs(ratio):.3f} > 1'
        )
    return np.array([r[0], r[1], float(np.arcsin(ratio))])
