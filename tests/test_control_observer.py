"""The observer-based law (control/observer.py): pole placement, separation, the state-space form,
integral action, anti-windup and bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.signal

from micro_platform_control.control.closed_loop import simulate
from micro_platform_control.control.observer import (
    ROBUST_1KHZ_POLES,
    ObserverPoles,
    ReferencePoles,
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
from micro_platform_control.simulation import PlantSimulator, zoh_discretise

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


#: The registered poles without their reference model (the one-degree-of-freedom law).
ONE_DOF_POLES = dataclasses.replace(ROBUST_1KHZ_POLES, reference=None)


@pytest.mark.parametrize('poles', [ROBUST_1KHZ_POLES, ONE_DOF_POLES], ids=['2dof', '1dof'])
def test_nominal_closed_loop_has_exactly_the_designed_poles(poles: ObserverPoles) -> None:
    """Separation principle: with one sample of delay on the nominal plant the closed loop's
    eigenvalues are the controller's three poles and the observer's three, per axis, the reference
    model's three if there is one, plus the delay line's z = 0 (atol 1e-8: eigenvalues of a matrix
    of up to 30x30 with entries of order 1e3)."""
    law = observer_law(NOMINAL, poles, dt_s=DT_S)
    eig = np.linalg.eigvals(discrete_closed_loop_matrix(law, NOMINAL, delay_samples=1))
    control_z, observer_z = poles.discrete(DT_S)
    axis_z = [control_z, observer_z]
    if poles.reference is not None:
        axis_z.append(poles.reference.discrete(DT_S))
    expected = np.concatenate([np.tile(np.concatenate(axis_z), 3), np.zeros(3)])
    np.testing.assert_allclose(
        np.sort_complex(np.round(eig, 9)), np.sort_complex(np.round(expected, 9)), atol=1e-8
    )


@pytest.mark.parametrize('poles', [ROBUST_1KHZ_POLES, ONE_DOF_POLES], ids=['2dof', '1dof'])
def test_state_space_form_equals_the_observer_equations(poles: ObserverPoles) -> None:
    """The law's (a, b, b_ref, c, d, d_ref) reproduce, sample by sample, the natural form of the
    module docstring run from its own equations (with the reference model, or without one: then
    ``v = N r - K' m - K_q q``) on a random sequence of references and errors (1e-12 relative;
    1e-10 absolute on the states, which reach about 1e2)."""
    ax = axis_design(NOMINAL, poles, dt_s=DT_S)
    ss = axis_observer_law(NOMINAL, poles, dt_s=DT_S)
    k_x, k_q = ax.k_prime[:, :2], ax.k_q
    a_d, b_d = ax.f[:2, :2], ax.g[:2]
    rng = np.random.default_rng(3)
    r_seq, e_seq = rng.normal(size=40), rng.normal(size=40)
    p, q = np.zeros((3, 1)), 0.0
    xr, qr = np.zeros((2, 1)), 0.0
    x = np.zeros((ss['a'].shape[0], 1))
    for r, e in zip(r_seq, e_seq):
        y = r - e
        m = p + ax.gain_l * (y - (ax.h @ p).item())
        if poles.reference is None:
            v = ax.n_ref * r - (ax.k_prime @ m).item() - k_q * q
        else:
            vr = ax.n_ref * r - (ax.k_ref @ np.vstack([xr, [[qr]]])).item()
            m_x, m_d = m[:2], m[2, 0]
            v = vr - m_d - (k_x @ (m_x - xr)).item() - k_q * (q - qr + m_d)
            xr, qr = a_d @ xr + b_d * qr, vr
        p, q = ax.f @ m + ax.g * q, v
        u = (ss['c'] @ x).item() + ss['d'].item() * e + ss['d_ref'].item() * r
        x = ss['a'] @ x + ss['b'] * e + ss['b_ref'] * r
        assert u == pytest.approx(v, rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(x[:3], p, rtol=1e-12, atol=1e-10)
    assert x[3, 0] == pytest.approx(q, rel=1e-12)
    if poles.reference is not None:
        np.testing.assert_allclose(x[4:6], xr, rtol=1e-12, atol=1e-10)
        assert x[6, 0] == pytest.approx(qr, rel=1e-12)


def test_reference_model_with_the_controller_poles_is_the_one_dof_law() -> None:
    """With reference poles equal to the controller's (``K_r = K``) the seven-state law has the
    input-output behaviour of the four-state one: the same outputs on a random sequence of
    references and errors (1e-9 relative: two realisations of one system)."""
    same = dataclasses.replace(
        ONE_DOF_POLES,
        reference=ReferencePoles(
            ONE_DOF_POLES.control_rad_s,
            ONE_DOF_POLES.control_damping,
            ONE_DOF_POLES.control_real_rad_s,
        ),
    )
    seven = axis_observer_law(NOMINAL, same, dt_s=DT_S)
    four = axis_observer_law(NOMINAL, ONE_DOF_POLES, dt_s=DT_S)
    assert seven['a'].shape == (7, 7) and four['a'].shape == (4, 4)
    rng = np.random.default_rng(5)
    outputs = []
    for ss in (seven, four):
        x = np.zeros((ss['a'].shape[0], 1))
        rng = np.random.default_rng(5)
        out = []
        for r, e in zip(rng.normal(size=60), rng.normal(size=60)):
            out.append((ss['c'] @ x).item() + ss['d'].item() * e + ss['d_ref'].item() * r)
            x = ss['a'] @ x + ss['b'] * e + ss['b_ref'] * r
        outputs.append(np.array(out))
    np.testing.assert_allclose(outputs[0], outputs[1], rtol=1e-9, atol=1e-9)


def test_nominal_plant_follows_the_reference_model_exactly() -> None:
    """On the nominal plant with one sample of delay the output is the reference model's: the step
    response of the delay-augmented nominal axis under the state feedback that scipy's place_poles
    (an independent pole-placement algorithm) computes for the reference poles, with the reference
    gain that makes its DC gain 1, run by scipy.signal.dlsim. Each axis steps alone, through the
    full 3x3 law and plant simulator; tolerance 1e-9 of the step (round-off through G(0) and its
    inverse)."""
    ref = ROBUST_1KHZ_POLES.reference
    assert ref is not None
    wn, zeta = NOMINAL.natural_frequency_rad_s, NOMINAL.damping_ratio
    a_d, b_d = zoh_discretise(
        np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]]), np.array([[0.0], [wn**2]]), DT_S
    )
    a3 = np.block([[a_d, b_d], [np.zeros((1, 3))]])
    b3 = np.array([[0.0], [0.0], [1.0]])
    c3 = np.array([[1.0, 0.0, 0.0]])
    k_r = scipy.signal.place_poles(a3, b3, ref.discrete(DT_S)).gain_matrix
    a_cl = a3 - b3 @ k_r
    n_r = 1.0 / (c3 @ np.linalg.solve(np.eye(3) - a_cl, b3)).item()
    schedule = paper_steps(hold_s=0.05)
    law = observer_law(NOMINAL, dt_s=DT_S)
    result = simulate(
        schedule,
        controller=RuntimeController({'robust': law}, active='robust'),
        simulator=PlantSimulator(dt_s=DT_S, params=NOMINAL),
        dt_s=DT_S,
        extra_delay_samples=1,
    )
    for axis in range(3):
        r = result.reference[:, axis]
        _, y_model, _ = scipy.signal.dlsim((a_cl, b3 * n_r, c3, np.zeros((1, 1)), DT_S), r)
        step = float(np.max(np.abs(r)))
        np.testing.assert_allclose(result.outputs[:, axis], y_model[:, 0], atol=1e-9 * step)


@pytest.mark.parametrize('poles', [ROBUST_1KHZ_POLES, ONE_DOF_POLES], ids=['2dof', '1dof'])
def test_reference_gain_is_the_closed_loop_dc_gain_formula(poles: ObserverPoles) -> None:
    """``n_ref = 1 + K_r1 + K_r3`` (the steady-state target form; ``K_r = K`` without a reference
    model) equals the classical reference gain ``1 / (C (I - A + B K_r)^-1 B)`` of that state
    feedback on the model (1e-12 relative)."""
    ax = axis_design(NOMINAL, poles, dt_s=DT_S)
    a_d, b_d = ax.f[:2, :2], ax.g[:2]
    a3 = np.block([[a_d, b_d], [np.zeros((1, 3))]])
    b3 = np.array([[0.0], [0.0], [1.0]])
    k = ax.k_ref
    if poles.reference is None:
        np.testing.assert_array_equal(k, [[ax.k_prime[0, 0], ax.k_prime[0, 1], ax.k_q]])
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
    n_axis = law.n_states // 3
    for axis in range(3):
        q = n_axis * axis + 3
        np.testing.assert_array_equal(gain[q], g0[axis])
        np.testing.assert_array_equal(gain[n_axis * axis : q], 0.0)
        np.testing.assert_array_equal(gain[q + 1 : n_axis * (axis + 1)], 0.0)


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


@pytest.mark.parametrize(
    'values, needle',
    [
        ((500.0, 0.0, 150.0), '0.0'),
        ((float('inf'), 0.9, 150.0), 'inf'),
        ((500.0, 0.9, -1.0), '-1'),
    ],
)
def test_bad_reference_poles_are_refused_with_the_value(
    values: tuple[float, float, float], needle: str
) -> None:
    """A reference model with a non-finite or non-positive frequency or damping raises
    SynthesisError naming the value."""
    with pytest.raises(SynthesisError, match=needle):
        ReferencePoles(*values)


def _axis_grid_indices(poles: ObserverPoles) -> dict[str, float]:
    """The Index of one axis law on each of the 18 grid plants, recomputed without the runtime
    controller, the plant simulator or the batch: on a grid plant every leg is the same, so the
    decoupled loop is the scalar plant ``k g(s)`` (``k`` the DC-gain ratio, ``g`` the plant's own
    second-order axis model, exact ZOH) in closed loop with the scalar law of
    :func:`axis_observer_law` and one sample of delay, run as one linear recursion on a unit step
    of 60 samples (the window of ``grid_table``), measured by ``step_metrics``; every axis has that
    response, so the Index is ``overshoot / 20 + settling / 0.04``."""
    from micro_platform_control.control.uncertainty import perturbation_grid
    from micro_platform_control.metrics import step_metrics

    ss = axis_observer_law(NOMINAL, poles, dt_s=DT_S)
    n_c = ss['a'].shape[0]
    out = {}
    for plant in perturbation_grid(NOMINAL):
        p = plant.params
        assert p is not None
        ratio = np.asarray(p.dc_gain) @ np.linalg.inv(NOMINAL.dc_gain)
        k = float(ratio[0, 0])
        np.testing.assert_allclose(ratio, k * np.eye(3), atol=1e-12)
        wn, zeta = p.natural_frequency_rad_s, p.damping_ratio
        a_p, b_p = zoh_discretise(
            np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]]),
            np.array([[0.0], [k * wn**2]]),
            DT_S,
        )
        # state [plant (2), law (n_c), delayed output (1)], input r = 1
        n = 3 + n_c
        a_cl, b_cl = np.zeros((n, n)), np.zeros((n, 1))
        c_p = np.array([[1.0, 0.0]])
        a_cl[:2, :2], a_cl[:2, -1:] = a_p, b_p
        a_cl[2:-1, :2], a_cl[2:-1, 2:-1] = -ss['b'] @ c_p, ss['a']
        b_cl[2:-1] = ss['b'] + ss['b_ref']
        a_cl[-1:, :2], a_cl[-1:, 2:-1] = -ss['d'] @ c_p, ss['c']
        b_cl[-1] = ss['d'] + ss['d_ref']
        x, y = np.zeros((n, 1)), []
        for _ in range(60):
            y.append(x[0, 0])
            x = a_cl @ x + b_cl
        m = step_metrics(np.arange(60) * DT_S, np.array(y), t_cmd_s=0.0, initial=0.0, target=1.0)
        assert m.settling_time_s is not None
        out[plant.label] = m.overshoot_pct / 20.0 + m.settling_time_s / 0.04
    return out


def test_registered_law_grid_index_matches_a_recomputation_and_beats_the_one_dof_law() -> None:
    """The 1 kHz ``robust_observer`` row of ``grid_table`` (per-plant loop through the runtime
    controller and the simulator) equals the scalar recomputation of :func:`_axis_grid_indices` on
    18 plants (1e-9 relative: the same samples fall in the band). Its worst Index is below the
    one-DOF law's with the same feedback poles, recomputed the same way (what the reference model
    buys), and its nominal Index is not worse than the one-DOF law's before it (0.650)."""
    from micro_platform_control.control.table2 import grid_table

    (row,) = grid_table(loop_rate_hz=1000.0, names=['robust_observer'])
    indices = row['indices']
    assert isinstance(indices, dict)
    recomputed = _axis_grid_indices(ROBUST_1KHZ_POLES)
    assert indices.keys() == recomputed.keys()
    for label, value in recomputed.items():
        assert indices[label] == pytest.approx(value, rel=1e-9), label
    worst = max(recomputed.values())
    assert row['worst_index'] == pytest.approx(worst, rel=1e-9)
    assert worst < max(_axis_grid_indices(ONE_DOF_POLES).values())
    assert recomputed['wn x1, zeta x1, numerator'] <= 0.650 + 1e-9
    assert row['stable_128_delay_1'] and row['stable_128_delay_2']


def test_largest_corner_radius_is_on_a_corner_whose_legs_are_alike() -> None:
    """The law is one scalar law per axis through ``G(0)^-1`` and the legs are independent, so in
    leg coordinates a corner's loop is three scalar loops, one per leg: the largest spectral radius
    over the 128 corners is the largest over the 8 whose three legs share their factors (the
    reduction ``bench/tune_robust.py`` searches with). Equal to 1e-12: the same eigenvalues from
    matrices of different size."""
    from micro_platform_control.control.uncertainty import closed_loop_radius, per_leg_corners

    law = observer_law(NOMINAL, dt_s=DT_S)
    corners = per_leg_corners(NOMINAL)
    alike = [
        c
        for c in corners
        if all(len(set(part.split(')')[0].split(', '))) == 1 for part in c.label.split('x(')[1:])
    ]
    assert len(alike) == 8
    for delay in (1, 2):
        every = max(closed_loop_radius(law, c, delay_samples=delay) for c in corners)
        few = max(closed_loop_radius(law, c, delay_samples=delay) for c in alike)
        assert every == pytest.approx(few, abs=1e-12)


def test_registered_feedback_keeps_a_disk_margin_of_0_8_with_its_delay() -> None:
    """The tuner asks the feedback for a balanced disk margin of at least 0.8 on the nominal plant
    with one sample of delay (``--min-disk-margin 0.8``, 200 frequencies); at table2's 800 it still
    holds (the one-DOF law before it had 0.810)."""
    from micro_platform_control.control.robustness import loop_margins

    law = observer_law(NOMINAL, ONE_DOF_POLES, dt_s=DT_S)
    assert loop_margins(law, NOMINAL, delay_samples=1, n_points=800).disk_margin >= 0.8
