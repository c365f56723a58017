"""The observer-based law (control/observer.py): pole placement, separation, the state-space form,
integral action, anti-windup and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from micro_platform_control.control.closed_loop import simulate
from micro_platform_control.control.observer import (
    ROBUST_1KHZ_POLES,
    ObserverPoles,
    ackermann_gain,
    axis_design,
    axis_observer_law,
    observer_law,
)
from micro_platform_control.control.robustness import discrete_closed_loop_matrix
from micro_platform_control.control.runtime import RuntimeController
from micro_platform_control.errors import SynthesisError
from micro_platform_control.experiments import paper_steps
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import PlantSimulator

DT_S = 1e-3
NOMINAL = PlantParameters()


def test_ackermann_matches_scipy_place_poles() -> None:
    """Ackermann's formula gives the gain of scipy's place_poles (an independent algorithm) for
    distinct poles.

    Tolerance 1e-9 relative: both solve the same well-conditioned 3x3 problem in double
    precision."""
    a = np.array([[0.9, 0.05, 0.01], [-2.0, 0.7, 0.2], [0.0, 0.0, 0.0]])
    b = np.array([[0.0], [0.1], [1.0]])
    poles = np.array([0.3, 0.5 + 0.2j, 0.5 - 0.2j])
    k = ackermann_gain(a, b, poles)
    k_ref = scipy.signal.place_poles(a, b, poles).gain_matrix
    np.testing.assert_allclose(k, k_ref, rtol=1e-9)
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(a - b @ k)), np.sort_complex(poles), atol=1e-12
    )


def test_nominal_closed_loop_has_exactly_the_designed_poles() -> None:
    """Separation principle: with one sample of delay on the nominal plant the closed loop's
    eigenvalues are the controller's three poles and the observer's three, per axis, plus the delay
    line's z = 0 (atol 1e-9: eigenvalues of a 21x21 matrix with entries of order 1e3)."""
    law = observer_law(NOMINAL, dt_s=DT_S)
    eig = np.linalg.eigvals(discrete_closed_loop_matrix(law, NOMINAL, delay_samples=1))
    control_z, observer_z = ROBUST_1KHZ_POLES.discrete(DT_S)
    expected = np.concatenate([np.tile(np.concatenate([control_z, observer_z]), 3), np.zeros(3)])
    np.testing.assert_allclose(
        np.sort_complex(np.round(eig, 9)), np.sort_complex(np.round(expected, 9)), atol=1e-8
    )


def test_state_space_form_equals_the_observer_equations() -> None:
    """The law's (a, b, b_ref, c, d, d_ref) reproduce, sample by sample, the natural form of the
    module docstring run from its own equations on a random sequence of references and errors
    (1e-12 relative)."""
    ax = axis_design(NOMINAL, ROBUST_1KHZ_POLES, dt_s=DT_S)
    ss = axis_observer_law(NOMINAL, ROBUST_1KHZ_POLES, dt_s=DT_S)
    rng = np.random.default_rng(3)
    r_seq, e_seq = rng.normal(size=40), rng.normal(size=40)
    p, q = np.zeros((3, 1)), 0.0
    x = np.zeros((4, 1))
    for r, e in zip(r_seq, e_seq):
        y = r - e
        m = p + ax.gain_l * (y - (ax.h @ p).item())
        v = ax.n_ref * r - (ax.k_prime @ m).item() - ax.k_q * q
        p, q = ax.f @ m + ax.g * q, v
        u = (ss['c'] @ x).item() + ss['d'].item() * e + ss['d_ref'].item() * r
        x = ss['a'] @ x + ss['b'] * e + ss['b_ref'] * r
        assert u == pytest.approx(v, rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(x[:3], p, rtol=1e-12, atol=1e-12)
    assert x[3, 0] == pytest.approx(q, rel=1e-12)


def test_reference_gain_is_the_closed_loop_dc_gain_formula() -> None:
    """``n_ref = 1 + K_x1 + K_q`` (the steady-state target form) equals the classical reference
    gain ``1 / (C (I - A + B K)^-1 B)`` of the state-feedback loop on the model (1e-12
    relative)."""
    ax = axis_design(NOMINAL, ROBUST_1KHZ_POLES, dt_s=DT_S)
    a_d, b_d = ax.f[:2, :2], ax.g[:2]
    a3 = np.block([[a_d, b_d], [np.zeros((1, 3))]])
    b3 = np.array([[0.0], [0.0], [1.0]])
    k = np.array([[ax.k_prime[0, 0], ax.k_prime[0, 1], ax.k_q]])
    classical = (
        1.0 / (np.array([[1.0, 0.0, 0.0]]) @ np.linalg.solve(np.eye(3) - a3 + b3 @ k, b3)).item()
    )
    assert ax.n_ref == pytest.approx(classical, rel=1e-12)


def test_integral_action_removes_a_doubled_dc_gain() -> None:
    """On the grid plant with wn x0.7 and the numerators fixed (DC gain x2.04) a step settles to
    the reference: the disturbance estimate absorbs the gain error (final error below 1e-6 of the
    step after 0.4 s: a residue of order 1 decaying at least as fast as the slowest designed pole,
    exp(-131 t), is 1.6e-23 by then, so the bound only fails if the integral action is missing)."""
    plant = NOMINAL.scaled(frequency_factor=0.7, keep='numerator')
    law = observer_law(NOMINAL, dt_s=DT_S)
    controller = RuntimeController({'robust': law}, active='robust')
    schedule = paper_steps(hold_s=0.4)
    result = simulate(
        schedule,
        controller=controller,
        simulator=PlantSimulator(dt_s=DT_S, params=plant),
        dt_s=DT_S,
        extra_delay_samples=1,
    )
    for axis in range(3):
        final_ref = result.reference[-1, axis]
        if final_ref != 0.0:
            assert abs(result.outputs[-1, axis] - final_ref) < 1e-6 * abs(final_ref)


def test_antiwindup_sets_the_delay_state_to_the_applied_input() -> None:
    """The back-calculation gain has the rows of G(0) at each axis' q state and zeros elsewhere, so
    ``x += L (u_sat - u)`` makes q hold the decoupled input actually applied."""
    law = observer_law(NOMINAL, dt_s=DT_S)
    gain = np.asarray(law.antiwindup_gain)
    g0 = np.asarray(NOMINAL.dc_gain)
    for axis in range(3):
        np.testing.assert_array_equal(gain[4 * axis + 3], g0[axis])
        np.testing.assert_array_equal(gain[4 * axis : 4 * axis + 3], 0.0)


@pytest.mark.parametrize(
    'kwargs, needle',
    [
        ({'control_damping': 1.0}, 'control_damping'),
        ({'control_rad_s': float('nan')}, 'nan'),
        ({'observer_rad_s': (100.0, -5.0, 300.0)}, '-5.0'),
    ],
)
def test_bad_poles_are_refused_with_the_value(kwargs: dict, needle: str) -> None:
    """Bad pole data raise SynthesisError naming the value."""
    values = {
        'control_rad_s': 1000.0,
        'control_damping': 0.5,
        'control_real_rad_s': 150.0,
        'observer_rad_s': (500.0, 700.0, 900.0),
    } | kwargs
    with pytest.raises(SynthesisError, match=needle):
        ObserverPoles(**values)
