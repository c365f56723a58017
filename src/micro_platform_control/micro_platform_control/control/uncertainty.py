"""Plant uncertainty sets (+/- 30 % perturbations) and robust stability/performance over them.

Two sets, both about the nominal eq.-(9) plant:

* **the 18-plant grid** (:func:`perturbation_grid`): natural frequency x {0.7, 1, 1.3} times
  damping ratio x {0.7, 1, 1.3}, each (a) with the numerators of eq. (9) fixed (so the DC gain
  moves as 1/wn^2: up to x2.04 at wn x 0.7) and (b) with the DC gain fixed. Common to all three
  legs, so it is a :class:`PlantParameters` and runs through the ordinary simulator;
* **the 128 per-leg corners** (:func:`per_leg_corners`): every leg's stiffness k_i and damping c_i
  independently at x0.7 or x1.3 (2^6 = 64 combinations), each with the numerator fixed (force
  constant unchanged) and with the leg's DC gain fixed (force constant scaled with k_i): 128
  plants. Legs then differ, so the decoupler no longer diagonalises the plant; only stability is
  asked of them.

Beyond the grid, :func:`sampled_plants` draws any number of plants from the same box (for a worst
case over many plants, evaluated at once by :func:`.batch.batch_index`).

Stability of a sampled loop with ``delay`` whole samples between controller output and plant input
is the spectral radius of the closed-loop state matrix (:func:`closed_loop_radius`), states
``[x_plant, x_law, q_1..q_delay]``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.control.robustness import closed_loop_matrix, spectral_radius
from micro_platform_control.control.runtime import DiscreteLaw
from micro_platform_control.plant import PlantParameters, legs_state_space
from micro_platform_control.simulation import zoh_discretise

__all__ = [
    'GridPlant',
    'perturbation_grid',
    'per_leg_corners',
    'sampled_plants',
    'closed_loop_radius',
    'FACTORS',
]

#: The perturbation factors (+/- 30 %).
FACTORS: tuple[float, float, float] = (0.7, 1.0, 1.3)


@dataclass(frozen=True)
class GridPlant:
    """One perturbed plant: a label and its matrices (continuous A, B, C in SI) or parameters."""

    label: str
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    c: NDArray[np.float64]
    params: PlantParameters | None = None


def _legs_model(
    stiffness: NDArray[np.float64],
    damping: NDArray[np.float64],
    force: NDArray[np.float64],
    mass: float,
    output: NDArray[np.float64],
) -> tuple[NDArray, NDArray, NDArray]:
    """Eq. (8) with per-leg k_i, c_i, kappa_i as plain (A, B, C)."""
    sys = legs_state_space(
        stiffness_n_per_m=stiffness,
        damping_n_s_per_m=damping,
        force_per_volt_n_per_v=force,
        mass_kg=mass,
        output_matrix=output,
    )
    return np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C)


def perturbation_grid(params: PlantParameters | None = None) -> list[GridPlant]:
    """The 18 perturbed plants (module docstring), labelled e.g. ``'wn x0.7, zeta x1.3,
    numerator'``."""
    p = params if params is not None else PlantParameters()
    plants = []
    for keep in ('numerator', 'dc_gain'):
        for fw, fz in itertools.product(FACTORS, FACTORS):
            q = p.scaled(frequency_factor=fw, damping_factor=fz, keep=keep)
            n = 3
            a, b, c = _legs_model(
                np.full(n, q.stiffness_n_per_m),
                np.full(n, q.damping_n_s_per_m),
                np.full(n, q.force_per_volt_n_per_v),
                q.mass_kg,
                q.output_matrix,
            )
            plants.append(GridPlant(f'wn x{fw:g}, zeta x{fz:g}, {keep}', a, b, c, q))
    return plants


def per_leg_corners(
    params: PlantParameters | None = None, *, factor: float = 0.3
) -> list[GridPlant]:
    """The 128 per-leg corner plants (module docstring)."""
    p = params if params is not None else PlantParameters()
    plants = []
    lo, hi = 1.0 - factor, 1.0 + factor
    for keep in ('numerator', 'dc_gain'):
        for combo in itertools.product((lo, hi), repeat=6):
            fk, fc = np.array(combo[:3]), np.array(combo[3:])
            k = p.stiffness_n_per_m * fk
            force = np.full(3, p.force_per_volt_n_per_v) * (fk if keep == 'dc_gain' else 1.0)
            a, b, c = _legs_model(k, p.damping_n_s_per_m * fc, force, p.mass_kg, p.output_matrix)
            label = f'k x{tuple(float(v) for v in fk)}, c x{tuple(float(v) for v in fc)}, {keep}'
            plants.append(GridPlant(label, a, b, c))
    return plants


def sampled_plants(
    count: int, *, seed: int = 0, factor: float = 0.3, params: PlantParameters | None = None
) -> list[PlantParameters]:
    """``count`` plants drawn uniformly from the box of the 18-plant grid: wn and zeta each scaled
    by a factor uniform in [1 - factor, 1 + factor], and the numerator or the DC gain kept, with
    equal probability (seeded: the same seed gives the same plants).

    Raises
    ------
    InvalidInputError
        ``count`` < 1 or ``factor`` outside [0, 1).
    """
    from micro_platform_control.errors import InvalidInputError

    if count < 1 or not 0.0 <= factor < 1.0:
        raise InvalidInputError(f'count must be >= 1 and factor in [0, 1), got {count}, {factor}')
    p = params if params is not None else PlantParameters()
    rng = np.random.default_rng(seed)
    fw = rng.uniform(1.0 - factor, 1.0 + factor, count)
    fz = rng.uniform(1.0 - factor, 1.0 + factor, count)
    keep = rng.integers(0, 2, count)
    return [
        p.scaled(
            frequency_factor=float(a),
            damping_factor=float(b),
            keep=('numerator', 'dc_gain')[int(k)],
        )
        for a, b, k in zip(fw, fz, keep)
    ]


def closed_loop_radius(law: DiscreteLaw, plant: GridPlant, *, delay_samples: int = 0) -> float:
    """Spectral radius of the sampled loop of ``law`` (its feedback part) on ``plant``, input
    delayed by ``delay_samples`` samples (:func:`.robustness.closed_loop_matrix`); < 1 means
    stable."""
    ad, bd = zoh_discretise(plant.a, plant.b, law.dt_s)
    return spectral_radius(closed_loop_matrix(law, ad, bd, plant.c, delay_samples=delay_samples))
