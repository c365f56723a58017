"""PID-based law (paper Sec. IV.A, eq. 10): SIMC gains from the plant's own numbers, decoupler,
realisation."""

from __future__ import annotations

import control
import numpy as np
import pytest

from micro_platform_control.control.pid import design_pid, simc_series_pid
from micro_platform_control.errors import SynthesisError
from micro_platform_control.plant import PlantParameters, identified_transfer_matrix


def test_gains_reproduce_eq10_from_plant_numbers():
    """Kc = 7.47, tau_I = tau_D = 4.48e-3 (paper, 3 significant digits) from wn of eq. (9) and
    tau_c = 0.6 ms."""
    design = design_pid()
    # paper prints 3 significant digits: half a unit in the last digit
    assert design.gains.kc == pytest.approx(7.47, abs=0.005)
    assert design.gains.tau_i_s == pytest.approx(4.48e-3, abs=0.005e-3)
    assert design.gains.tau_d_s == pytest.approx(4.48e-3, abs=0.005e-3)
    # and exactly the closed forms tau0 = 1/sqrt(49750), Kc = tau0 / tau_c
    tau0 = 1.0 / np.sqrt(49750.0)
    assert design.gains.tau_i_s == pytest.approx(tau0, rel=1e-12)
    assert design.gains.kc == pytest.approx(tau0 / 0.6e-3, rel=1e-12)


def test_simc_integral_clip_differs_from_paper():
    """SIMC's tau_I = min(tau1, 4 tau_c) would give 2.4 ms, not the paper's 4.48 ms."""
    tau0 = 1.0 / np.sqrt(49750.0)
    clipped = simc_series_pid(
        gain=1.0, tau1_s=tau0, tau2_s=tau0, tau_c_s=0.6e-3, integral_rule='simc'
    )
    assert clipped.tau_i_s == pytest.approx(2.4e-3, rel=1e-12)
    with_delay = simc_series_pid(gain=2.0, tau1_s=0.01, tau2_s=0.001, tau_c_s=0.002, theta_s=0.001)
    assert with_delay.kc == pytest.approx(0.01 / (2.0 * 0.003), rel=1e-12)


def test_decoupled_plant_is_diagonal_with_unit_dc_gain():
    """G(s) G(0)^-1 = wn^2/(s^2 + 406.1 s + 49750) I at several frequencies (eq. 9 evaluated
    independently)."""
    design = design_pid()
    g = identified_transfer_matrix(units='si')
    for w in (0.0, 10.0, 223.0, 3000.0):
        s = 1j * w
        gs = np.array([[complex(g[i, j](s)) for j in range(3)] for i in range(3)])
        expected = 49750.0 / (s * s + 406.1 * s + 49750.0)
        np.testing.assert_allclose(
            gs @ design.decoupler, expected * np.eye(3), atol=1e-9 * abs(expected)
        )


def test_axis_realisation_matches_eq10_with_filter():
    """The 2-state realisation equals Kc (tI s+1)/(tI s) (tD s+1)/(tF s+1) built with
    control.tf."""
    design = design_pid(derivative_filter_n=8.0)
    g = design.gains
    s = control.tf('s')
    reference = (
        g.kc
        * (g.tau_i_s * s + 1)
        / (g.tau_i_s * s)
        * (g.tau_d_s * s + 1)
        / (design.tau_f_s * s + 1)
    )
    assert design.tau_f_s == pytest.approx(g.tau_d_s / 8.0)
    for w in (1.0, 100.0, 1e3, 1e4, 1e5):
        ours = complex(design.axis_controller(1j * w))
        theirs = complex(reference(1j * w))
        assert abs(ours - theirs) <= 1e-10 * abs(theirs)
    # 3x3 law: u = G(0)^-1 D(s) e
    full = design.controller
    w = 300.0
    expected = design.decoupler * complex(reference(1j * w))
    np.testing.assert_allclose(np.asarray(full(1j * w)), expected, rtol=1e-10, atol=1e-6)


def test_gains_follow_the_plant():
    """A 30 % stiffer plant gives tau0 / 1.3 (nothing hard-coded)."""
    base = PlantParameters()
    faster = base.scaled(frequency_factor=1.3)
    assert design_pid(params=faster).gains.tau_i_s == pytest.approx(
        design_pid(params=base).gains.tau_i_s / 1.3
    )


@pytest.mark.parametrize(
    'kwargs',
    [
        {'tau_c_s': 0.0},
        {'tau_c_s': float('nan')},
        {'derivative_filter_n': 1.0},
        {'integral_rule': 'bogus'},
    ],
)
def test_bad_tuning_inputs_raise(kwargs):
    """Non-positive or non-finite tuning inputs are rejected with SynthesisError."""
    with pytest.raises(SynthesisError):
        design_pid(**kwargs)
