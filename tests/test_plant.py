"""The plant model: eq. (9) as identified, eq. (8) from m, c, k and the output matrix, Table I's
inconsistency."""

from __future__ import annotations

import numpy as np
import pytest

from micro_platform_control.errors import ModelError
from micro_platform_control.kinematics import Geometry, fine_jacobian
from micro_platform_control.plant import (
    PAPER_NUMERATORS,
    PlantParameters,
    identified_dc_gain,
    identified_transfer_matrix,
    state_space_model,
)

DEN = np.array([1.0, 406.1, 49750.0])


def eq9_by_hand(s: complex) -> np.ndarray:
    """Eq. (9) evaluated with plain complex arithmetic (independent of python-control), SI
    outputs."""
    n_si = PAPER_NUMERATORS * np.array([[1e-3], [1e-3], [1.0]])
    return n_si / (s * s + 406.1 * s + 49750.0)


def test_poles_of_eq8_are_the_roots_of_the_eq9_denominator() -> None:
    poles = np.sort_complex(np.linalg.eigvals(np.asarray(state_space_model().A)))
    roots = np.sort_complex(np.roots(DEN))
    # each leg contributes the same pair: three copies, to round-off of a 2x2 eigenproblem (1e-12
    # relative)
    np.testing.assert_allclose(poles, np.repeat(roots, 3), rtol=1e-12)
    np.testing.assert_allclose(roots, [-203.05 - 92.3076j, -203.05 + 92.3076j], rtol=1e-6)


def test_natural_frequency_and_damping_closed_form() -> None:
    p = PlantParameters()
    assert p.natural_frequency_rad_s == pytest.approx(
        np.sqrt(49750.0), rel=1e-12
    )  # 223.05 rad/s = 35.5 Hz
    assert p.damping_ratio == pytest.approx(406.1 / (2 * np.sqrt(49750.0)), rel=1e-12)  # 0.9103
    assert p.natural_frequency_rad_s / (2 * np.pi) == pytest.approx(35.50, abs=0.01)


def test_dc_gains_of_eq8_equal_eq9_and_entry_23_is_a_transfer_function() -> None:
    dc8 = np.asarray(state_space_model().dcgain())
    dc9 = identified_dc_gain()
    np.testing.assert_allclose(dc8, dc9, rtol=1e-12, atol=1e-18)
    # the consequence of reading the bare "161.7" as 161.7/(s^2+406.1s+49750): 3.25 um/V at DC,
    # 0.32 x the y/V1 gain
    assert dc9[1, 2] == pytest.approx(161.7e-3 / 49750.0, rel=1e-12)
    assert dc9[1, 2] / dc9[1, 0] == pytest.approx(161.7 / 510.4, rel=1e-12)
    # the decoupling matrix exists (entry 2,3 != 0 does not make G(0) singular)
    assert abs(np.linalg.det(dc9)) > 0
    # and the x/V3 entry is zero by the paper's own assumption
    assert dc9[0, 2] == 0.0


@pytest.mark.parametrize('w_rad_s', [0.1, 10.0, 100.0, 223.05, 1000.0, 1e4])
def test_frequency_response_eq8_matches_eq9(w_rad_s: float) -> None:
    s = 1j * w_rad_s
    g8 = np.asarray(state_space_model()(s))
    g9_ct = np.asarray(identified_transfer_matrix()(s))
    g9 = eq9_by_hand(s)
    scale = np.max(np.abs(g9))
    # (8) is a state-space realisation of (9): equal to round-off, 1e-10 of the largest entry
    np.testing.assert_allclose(g8, g9, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(g9_ct, g9, rtol=0, atol=1e-12 * scale)


def test_paper_units_are_mm_and_rad() -> None:
    g_paper = identified_dc_gain(units='paper')
    g_si = identified_dc_gain()
    np.testing.assert_allclose(g_si[:2], g_paper[:2] * 1e-3)
    np.testing.assert_allclose(g_si[2], g_paper[2])


def test_paper_steps_need_plausible_voltages() -> None:
    """The units decision: the paper's steps need tens of millivolts, far inside the 0..10 V
    range."""
    g0 = identified_dc_gain()
    steps = {'x': [1e-6, 0, 0], 'y': [0, 1e-6, 0], 'alpha': [0, 0, np.deg2rad(0.002)]}
    dv = {k: np.linalg.solve(g0, v) for k, v in steps.items()}
    # x: V1 - V2 = 1 um / (621.9e-3/49750 m/V) = 0.080 V, split +/-0.040 V
    np.testing.assert_allclose(dv['x'], [0.04, -0.04, 0.0], atol=1e-4)
    for v in dv.values():
        assert np.max(np.abs(v)) < 0.1
    # had (9) been in um and degrees, the 1 um step alone would need 80 V: outside the amplifier
    # range
    assert 1.0 / (621.9 / 49750.0) / 2 > 10.0


def test_table1_as_printed_does_not_reproduce_eq9() -> None:
    t1 = PlantParameters.from_table1()
    nominal = PlantParameters()
    # c/k agrees (8.16 ms vs 406.1/49750 = 8.163 ms, within the 3 printed digits)
    assert t1.damping_n_s_per_m / t1.stiffness_n_per_m == pytest.approx(406.1 / 49750.0, rel=1e-3)
    # k/m does not: 1.244e6 vs 49750, a factor of 25.0 (wn 1115 rad/s instead of 223 rad/s)
    assert (t1.stiffness_n_per_m / t1.mass_kg) / 49750.0 == pytest.approx(25.0, rel=2e-3)
    # the defaults keep Table I's mass and c/k and move k so that k/m matches eq. (9)
    assert nominal.mass_kg == t1.mass_kg
    assert nominal.stiffness_n_per_m / nominal.mass_kg == pytest.approx(49750.0, rel=1e-12)


def test_identified_output_matrix_versus_geometric_jacobian() -> None:
    """Both kept: they agree on six entries and disagree on (2,3) and (3,3) (docs/modelling.md)."""
    c_id = PlantParameters().output_matrix
    geo = Geometry()
    c_geo = fine_jacobian(np.zeros(3), np.zeros(3), geo.nominal_coarse(), geo)
    same = [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]
    for i, j in same:
        assert c_geo[i, j] == pytest.approx(c_id[i, j], rel=1e-4), (i, j)
    assert c_geo[0, 2] == 0.0 and c_id[0, 2] == 0.0
    assert c_geo[1, 2] == pytest.approx(0.0, abs=1e-15)  # geometry: y does not depend on X_f3
    assert c_id[1, 2] == pytest.approx(0.1300, rel=1e-3)  # identified cross-coupling
    # alpha/X_f3 over alpha/X_f1: -2 for any single geometry at the nominal pose, -3.03 in eq. (9)
    assert c_geo[2, 2] / c_geo[2, 0] == pytest.approx(-2.0, rel=1e-9)
    assert c_id[2, 2] / c_id[2, 0] == pytest.approx(-50.05 / 16.52, rel=1e-9)


def test_force_constant_of_one_newton_per_volt_gives_the_x_numerator() -> None:
    # x = (X_f1 - X_f2)/2 geometrically; 0.5 * kappa/m = 0.5/0.804 m/(V s^2) = 621.9 mm/(V s^2)
    assert 0.5 * 1.0 / 0.804 * 1e3 == pytest.approx(621.9, rel=1e-4)


@pytest.mark.parametrize(
    'field', ['mass_kg', 'damping_n_s_per_m', 'stiffness_n_per_m', 'force_per_volt_n_per_v']
)
@pytest.mark.parametrize('bad', [0.0, -1.0, float('nan'), float('inf')])
def test_non_physical_parameters_are_rejected_by_name(field: str, bad: float) -> None:
    with pytest.raises(ModelError, match=field):
        PlantParameters(**{field: bad})


def test_scaled_parameters_keep_numerator_or_dc_gain() -> None:
    p = PlantParameters()
    fast = p.scaled(frequency_factor=1.3, damping_factor=0.7, keep='numerator')
    assert fast.natural_frequency_rad_s == pytest.approx(1.3 * p.natural_frequency_rad_s)
    assert fast.damping_ratio == pytest.approx(0.7 * p.damping_ratio)
    np.testing.assert_allclose(fast.dc_gain, p.dc_gain / 1.3**2)
    same_dc = p.scaled(frequency_factor=0.7, keep='dc_gain')
    np.testing.assert_allclose(same_dc.dc_gain, p.dc_gain)
    modal = PlantParameters.from_modal(
        natural_frequency_rad_s=p.natural_frequency_rad_s,
        damping_ratio=p.damping_ratio,
        dc_gain=p.dc_gain,
    )
    np.testing.assert_allclose(modal.output_matrix, p.output_matrix, rtol=1e-12)
