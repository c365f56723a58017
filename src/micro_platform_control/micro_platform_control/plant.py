"""Plant model of the fine actuation system (paper Sec. III.C, eqs. 7-9, Table I).

Two descriptions of the same plant live here:

* the **identified transfer matrix** of eq. (9), ``G(s) = N / (s^2 + 406.1 s + 49750)``, inputs the
  three piezo voltages (V), outputs (x, y, alpha) of the end effector;
* the **physics-based state-space model** of eq. (8), three independent mass-spring-damper legs
  (eq. 7) driven by forces ``F_i = kappa * V_i`` and observed through a 3x3 output matrix (the fine
  Jacobian).

Units (decided in docs/modelling.md): eq. (9) as printed gives x and y in **mm** and alpha in
**rad** per volt. That is the only reading for which the numerators imply a plausible geometry
(platform radius R1 = 30.9 mm) and plausible voltages for the paper's steps (80 mV for 1 um, 35 mV
for 0.002 deg). Everything returned by this module with ``units='si'`` (the default) has x, y in
metres and alpha in radians.

Entry (2, 3) of eq. (9) is printed as a bare ``161.7``; a constant of that size would be a static
y/V3 gain 13 000 times the others. We read it as ``161.7 / (s^2 + 406.1 s + 49750)`` (the fraction
bar was lost in typesetting), see :data:`PAPER_NUMERATORS`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import control
import numpy as np
from numpy.typing import NDArray

from micro_platform_control.errors import ModelError

__all__ = [
    'PAPER_DENOMINATOR',
    'PAPER_NUMERATORS',
    'PAPER_TABLE1',
    'MM_RAD_TO_SI',
    'PlantParameters',
    'identified_numerators',
    'identified_transfer_matrix',
    'identified_dc_gain',
    'state_space_model',
    'legs_state_space',
    'nominal_plant',
]

Units = Literal['si', 'paper']

#: Common denominator of every entry of eq. (9): s^2 + 406.1 s + 49750 (1/s^2, 1/s, 1).
PAPER_DENOMINATOR: tuple[float, float, float] = (1.0, 406.1, 49750.0)

#: Numerators of eq. (9) in the paper's units: rows (x [mm], y [mm], alpha [rad]), columns (V1, V2,
#: V3). Entry (2, 3) is printed as a bare 161.7 (typo: the denominator is missing, see module
#: docstring). Entry (1, 3) is zero by the paper's own assumption ("relatively much lower than
#: other transfer functions").
PAPER_NUMERATORS: NDArray[np.float64] = np.array(
    [
        [621.9, -621.9, 0.0],
        [510.4, 510.4, 161.7],
        [-16.52, -16.52, 50.05],
    ]
)

#: Output scaling from the paper's units (mm, mm, rad) to SI (m, m, rad).
MM_RAD_TO_SI: NDArray[np.float64] = np.diag([1e-3, 1e-3, 1.0])

#: Table I exactly as printed, converted to SI: c = 0.00816 N/(um s), k = 1.00 N/um.
PAPER_TABLE1: dict[str, float] = {
    'mass_kg': 0.804,
    'damping_n_s_per_m': 0.00816e6,
    'stiffness_n_per_m': 1.00e6,
}


def identified_numerators(*, units: Units = 'si') -> NDArray[np.float64]:
    """Numerator matrix N of eq. (9), so that G(s) = N / (s^2 + 406.1 s + 49750).

    Parameters
    ----------
    units : {'si', 'paper'}, keyword-only
        ``'si'``: rows in m/(V s^2), m/(V s^2), rad/(V s^2); ``'paper'``: mm, mm, rad as printed.

    Returns
    -------
    ndarray, shape (3, 3)
    """
    if units == 'paper':
        return PAPER_NUMERATORS.copy()
    if units == 'si':
        return MM_RAD_TO_SI @ PAPER_NUMERATORS
    raise ModelError(f"units must be 'si' or 'paper', got {units!r}")


def identified_transfer_matrix(*, units: Units = 'si') -> control.TransferFunction:
    """The identified 3x3 transfer matrix of eq. (9) as a python-control MIMO transfer function.

    .. math:: G_{ij}(s) = \\frac{N_{ij}}{s^2 + 406.1 s + 49750}

    Parameters
    ----------
    units : {'si', 'paper'}, keyword-only
        Output units, see :func:`identified_numerators`. Inputs are always volts.

    Returns
    -------
    control.TransferFunction
        3 inputs (V1, V2, V3), 3 outputs (x, y, alpha).
    """
    numerators = identified_numerators(units=units)
    den = list(PAPER_DENOMINATOR)
    num = [[[float(numerators[i, j])] for j in range(3)] for i in range(3)]
    dens = [[den for _ in range(3)] for _ in range(3)]
    return control.tf(num, dens, inputs=['V1', 'V2', 'V3'], outputs=['x', 'y', 'alpha'])


def identified_dc_gain(*, units: Units = 'si') -> NDArray[np.float64]:
    """DC gain matrix G(0) = N / 49750 of eq. (9) (output units per volt)."""
    return identified_numerators(units=units) / PAPER_DENOMINATOR[2]


def _identified_output_matrix(
    mass_kg: float, force_per_volt_n_per_v: float
) -> NDArray[np.float64]:
    """Output matrix C (SI) for which eq. (8) reproduces the numerators of eq. (9): C = N m /
    kappa."""
    return identified_numerators(units='si') * mass_kg / force_per_volt_n_per_v


@dataclass(frozen=True)
class PlantParameters:
    """Physical parameters of eq. (7)/(8), identical for the three legs (paper's assumption), in
    SI.

    The defaults are chosen so that eq. (8) reproduces the denominator of eq. (9) exactly: ``k/m =
    49750 1/s^2`` and ``c/m = 406.1 1/s`` with Table I's mass. Table I itself is not consistent
    with eq. (9): its ``c/k = 8.16 ms`` matches ``406.1/49750 = 8.163 ms``, but its ``k/m = 1.244e6
    1/s^2`` is 25.0 times the 49750 of eq. (9) (natural frequency 1115 rad/s instead of 223.0
    rad/s). See :meth:`from_table1` and docs/modelling.md.

    Attributes
    ----------
    mass_kg : float
        Moving mass of one fine actuation part, m_i.
    damping_n_s_per_m : float
        Damping coefficient c_i.
    stiffness_n_per_m : float
        Stiffness k_i.
    force_per_volt_n_per_v : float
        Actuator force constant kappa, F_i = kappa V_i. With kappa = 1 N/V and the geometric x-row
        Jacobian (1/2, -1/2) the x numerator is 0.5/0.804 m/(V s^2) = 621.9 mm/(V s^2), exactly eq.
        (9).
    output_matrix : ndarray, shape (3, 3)
        C such that (x, y, alpha) = C (X_f1, X_f2, X_f3) in m, m, rad per m. Default: the
        identified matrix implied by eq. (9) (see docs/modelling.md for how it differs from the
        geometric Jacobian).
    """

    mass_kg: float = 0.804
    damping_n_s_per_m: float = 406.1 * 0.804
    stiffness_n_per_m: float = 49750.0 * 0.804
    force_per_volt_n_per_v: float = 1.0
    output_matrix: NDArray[np.float64] = field(
        default_factory=lambda: _identified_output_matrix(0.804, 1.0)
    )

    def __post_init__(self) -> None:
        """Validate the parameters: finite, positive, and a finite 3x3 output matrix."""
        for name in (
            'mass_kg',
            'damping_n_s_per_m',
            'stiffness_n_per_m',
            'force_per_volt_n_per_v',
        ):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ModelError(f'{name} must be finite and > 0, got {value!r}')
        matrix = np.asarray(self.output_matrix, dtype=float)
        if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
            raise ModelError(
                f'output_matrix must be a finite 3x3 matrix, got shape {matrix.shape}'
            )
        object.__setattr__(self, 'output_matrix', matrix)

    @classmethod
    def from_table1(cls) -> PlantParameters:
        """Table I exactly as printed (k = 1.00 N/um, c = 0.00816 N s/um); does NOT reproduce eq.
        (9)."""
        return cls(
            mass_kg=PAPER_TABLE1['mass_kg'],
            damping_n_s_per_m=PAPER_TABLE1['damping_n_s_per_m'],
            stiffness_n_per_m=PAPER_TABLE1['stiffness_n_per_m'],
            output_matrix=_identified_output_matrix(PAPER_TABLE1['mass_kg'], 1.0),
        )

    @classmethod
    def from_modal(
        cls,
        *,
        natural_frequency_rad_s: float,
        damping_ratio: float,
        dc_gain: NDArray[np.float64],
        mass_kg: float = 0.804,
        force_per_volt_n_per_v: float = 1.0,
    ) -> PlantParameters:
        """Build parameters from a natural frequency, damping ratio and DC gain matrix (output per
        volt).

        ``k = m wn^2``, ``c = 2 zeta wn m`` and ``C = dc_gain k / kappa`` so that G(0) = dc_gain.
        """
        if not (np.isfinite(natural_frequency_rad_s) and natural_frequency_rad_s > 0):
            raise ModelError(
                f'natural_frequency_rad_s must be > 0, got {natural_frequency_rad_s!r}'
            )
        if not (np.isfinite(damping_ratio) and damping_ratio > 0):
            raise ModelError(f'damping_ratio must be > 0, got {damping_ratio!r}')
        stiffness = mass_kg * natural_frequency_rad_s**2
        return cls(
            mass_kg=mass_kg,
            damping_n_s_per_m=2.0 * damping_ratio * natural_frequency_rad_s * mass_kg,
            stiffness_n_per_m=stiffness,
            force_per_volt_n_per_v=force_per_volt_n_per_v,
            output_matrix=np.asarray(dc_gain, dtype=float) * stiffness / force_per_volt_n_per_v,
        )

    @property
    def natural_frequency_rad_s(self) -> float:
        """wn = sqrt(k/m)."""
        return float(np.sqrt(self.stiffness_n_per_m / self.mass_kg))

    @property
    def damping_ratio(self) -> float:
        """zeta = c / (2 sqrt(k m))."""
        return float(
            self.damping_n_s_per_m / (2.0 * np.sqrt(self.stiffness_n_per_m * self.mass_kg))
        )

    @property
    def dc_gain(self) -> NDArray[np.float64]:
        """G(0) = C kappa / k (output units per volt)."""
        return self.output_matrix * self.force_per_volt_n_per_v / self.stiffness_n_per_m

    def scaled(
        self,
        *,
        frequency_factor: float = 1.0,
        damping_factor: float = 1.0,
        keep: Literal['numerator', 'dc_gain'] = 'numerator',
    ) -> PlantParameters:
        """A perturbed copy: wn scaled by ``frequency_factor``, zeta by ``damping_factor``.

        ``keep='numerator'`` keeps C kappa/m (the numerator of eq. 9), so the DC gain changes with
        1/wn^2; ``keep='dc_gain'`` keeps G(0).
        """
        wn = self.natural_frequency_rad_s * frequency_factor
        zeta = self.damping_ratio * damping_factor
        stiffness = self.mass_kg * wn**2
        if keep == 'numerator':
            output = self.output_matrix
        elif keep == 'dc_gain':
            output = self.output_matrix * stiffness / self.stiffness_n_per_m
        else:
            raise ModelError(f"keep must be 'numerator' or 'dc_gain', got {keep!r}")
        return PlantParameters(
            mass_kg=self.mass_kg,
            damping_n_s_per_m=2.0 * zeta * wn * self.mass_kg,
            stiffness_n_per_m=stiffness,
            force_per_volt_n_per_v=self.force_per_volt_n_per_v,
            output_matrix=output,
        )


def state_space_model(params: PlantParameters | None = None) -> control.StateSpace:
    """The physics-based state-space model of eq. (8), in SI.

    State ``x = [X_f1, dX_f1, X_f2, dX_f2, X_f3, dX_f3]`` (m, m/s), input ``u = [V1, V2, V3]`` (V),
    output ``y = [x, y, alpha]`` (m, m, rad). Per leg (eq. 7) ``m X'' = kappa V - k X - c X'``:

    .. math::
        A = \\mathrm{blkdiag}\\begin{bmatrix} 0 & 1 \\\\ -k/m & -c/m \\end{bmatrix},\\quad
        B = \\mathrm{blkdiag}\\begin{bmatrix} 0 \\\\ \\kappa/m \\end{bmatrix},\\quad
        C_{i, 2j} = J_{ij}

    The paper prints ``B = [...1/m...] x 10^-3`` with no force constant; we make the force constant
    explicit (kappa) and express everything in SI, which reproduces eq. (9) exactly
    (docs/modelling.md).

    Parameters
    ----------
    params : PlantParameters, optional
        Defaults to :class:`PlantParameters` ``()`` (the eq.-9-consistent nominal plant).

    Returns
    -------
    control.StateSpace
    """
    p = params if params is not None else PlantParameters()
    return legs_state_space(
        stiffness_n_per_m=np.full(3, p.stiffness_n_per_m),
        damping_n_s_per_m=np.full(3, p.damping_n_s_per_m),
        force_per_volt_n_per_v=np.full(3, p.force_per_volt_n_per_v),
        mass_kg=p.mass_kg,
        output_matrix=p.output_matrix,
    )


def legs_state_space(
    *,
    stiffness_n_per_m: NDArray[np.float64],
    damping_n_s_per_m: NDArray[np.float64],
    force_per_volt_n_per_v: NDArray[np.float64],
    mass_kg: float,
    output_matrix: NDArray[np.float64],
) -> control.StateSpace:
    """Eq. (8) with per-leg k_i, c_i, kappa_i (the paper assumes them equal; perturbation studies
    do not).

    Same states, inputs and outputs as :func:`state_space_model`.
    """
    a = np.zeros((6, 6))
    b = np.zeros((6, 3))
    c = np.zeros((3, 6))
    for leg in range(3):
        i = 2 * leg
        a[i, i + 1] = 1.0
        a[i + 1, i] = -stiffness_n_per_m[leg] / mass_kg
        a[i + 1, i + 1] = -damping_n_s_per_m[leg] / mass_kg
        b[i + 1, leg] = force_per_volt_n_per_v[leg] / mass_kg
        c[:, i] = output_matrix[:, leg]
    return control.ss(
        a,
        b,
        c,
        np.zeros((3, 3)),
        inputs=['V1', 'V2', 'V3'],
        outputs=['x', 'y', 'alpha'],
        states=['Xf1', 'dXf1', 'Xf2', 'dXf2', 'Xf3', 'dXf3'],
    )


def nominal_plant() -> control.StateSpace:
    """Shorthand for ``state_space_model(PlantParameters())``: the plant used for design and
    simulation."""
    return state_space_model(PlantParameters())
