"""The 1 kHz ``robust`` law (control/worst_case.py): the feedback as a sequence, the feedforward
program's constraints, the grid Index against a recomputation, the corners, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from micro_platform_control.control.laws import design_laws
from micro_platform_control.control.runtime import RuntimeController
from micro_platform_control.control.uncertainty import perturbation_grid
from micro_platform_control.control.worst_case import (
    ROBUST_1KHZ_FEEDBACK,
    AxisFeedback,
    design_plants,
    feedback_law,
    grid_feedforward,
    grid_responses,
)
from micro_platform_control.errors import SynthesisError
from micro_platform_control.metrics import step_metrics
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import zoh_discretise

DT_S = 1e-3
NOMINAL = PlantParameters()
FB = ROBUST_1KHZ_FEEDBACK


def _registered_law():
    return design_laws(loop_rate_hz=1000.0, params=NOMINAL, names=('robust',))['robust']


def test_law_outputs_the_feedforward_plus_the_feedback_on_the_model_error() -> None:
    """Exact sequence: with a reference step on every axis at sample 1 and an arbitrary measured
    sequence (small: nothing saturates), the runtime controller's volts equal ``bias + G(0)^-1
    (r u_ff[k - 1] + C(z)(y_m - y))`` per axis, computed here with ``scipy.signal.lfilter`` on the
    registered polynomials (an independent realisation of the same equations). 1e-9 V absolute:
    the two differ by floating-point summation order on volts of order 1e-2."""
    law = _registered_law()
    ff = grid_feedforward(NOMINAL, FB, dt_s=DT_S)
    ctrl = RuntimeController({'robust': law}, active='robust')
    steps = np.array([1e-6, -0.5e-6, 2e-5])
    n = 80
    u_ff = np.concatenate([[0.0], ff.inputs, np.ones(n)])[:n]  # u_ff[k - 1]: the step at k = 1
    y_m = np.concatenate([[0.0], ff.model_outputs, np.ones(n)])[:n]
    # a plant that reaches 80 % of the model's response, plus measurement noise
    rng = np.random.default_rng(3)
    measured = 0.8 * np.outer(y_m, steps) + rng.normal(0.0, 2e-9, (n, 3)) * [1.0, 1.0, 20.0]
    measured[0] = 0.0  # at rest at the first sample: the bumpless start leaves the state at zero
    ref = np.zeros((n, 3))
    ref[1:] = steps
    got = np.array([ctrl.step(ref[k], measured[k]).copy() for k in range(n)])
    assert 0.0 < got.min() and got.max() < 10.0  # nothing saturated
    axis = np.empty((n, 3))
    for a in range(3):
        v = steps[a] * y_m - measured[:, a]
        axis[:, a] = steps[a] * u_ff + scipy.signal.lfilter(FB.numerator, FB.denominator, v)
    expected = 5.0 + axis @ np.linalg.inv(NOMINAL.dc_gain).T
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)


def test_feedforward_meets_its_program_on_every_design_plant() -> None:
    """The feedforward program's solution, checked on responses recomputed here by convolution
    with ``grid_responses``: slack <= 0, every design plant's overshoot at most o + s and its
    error inside band + s from sample K on (1e-9: the LP's feasibility tolerance), |u_ff| <=
    u_max, and the nominal model at rest at the target when the free samples end (its output is 1
    from sample M + 1 on: the last model sample and a continued simulation, 1e-12)."""
    ff = grid_feedforward(NOMINAL, FB, dt_s=DT_S)
    assert ff.slack <= 0.0
    plants = design_plants(NOMINAL, points=FB.design_points)
    n = 60
    h = grid_responses(FB, NOMINAL, plants, dt_s=DT_S, samples=n)
    u = np.concatenate([ff.inputs, np.ones(n - ff.inputs.size)])
    for row in h:
        y = np.convolve(row, u)[:n]
        assert (y - 1.0).max() <= FB.overshoot + ff.slack + 1e-9
        assert np.abs(y[FB.settle_samples :] - 1.0).max() <= 0.02 + ff.slack + 1e-9
    assert np.abs(ff.inputs).max() <= FB.max_input + 1e-9
    wn, zeta = NOMINAL.natural_frequency_rad_s, NOMINAL.damping_ratio
    ad, bd = zoh_discretise(
        np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]]), np.array([[0.0], [wn**2]]), DT_S
    )
    x = np.zeros(2)
    outputs = [0.0, 0.0]
    for value in np.concatenate([ff.inputs, np.ones(20)]):
        x = ad @ x + bd[:, 0] * value
        outputs.append(x[0])
    np.testing.assert_allclose(ff.model_outputs, outputs[: ff.model_outputs.size], atol=1e-12)
    np.testing.assert_allclose(outputs[ff.inputs.size + 1 :], 1.0, atol=1e-12)


def test_design_plants_contain_the_18_plant_grid() -> None:
    """The program's 2 x 7 x 7 plants include each of the 18 grid plants (same parameters to
    1e-12 relative), so the grid's Index is bounded by the program."""
    design = design_plants(NOMINAL, points=7)
    assert len(design) == 98

    def key(p: PlantParameters) -> np.ndarray:
        return np.concatenate(
            [[p.natural_frequency_rad_s, p.damping_ratio], np.asarray(p.dc_gain).ravel()]
        )

    keys = np.array([key(p) for p in design])
    for plant in perturbation_grid(NOMINAL):
        assert plant.params is not None
        k = key(plant.params)
        assert np.isclose(keys, k, rtol=1e-12, atol=0).all(axis=1).any(), plant.label


def _recomputed_grid_indices() -> dict[str, float]:
    """The Index on each grid plant without the runtime controller, the simulator or the batch: on
    a grid plant every leg is the same, so each axis is the scalar loop of the module docstring,
    ``y = T_P u_ff`` with ``T_P = z^-1 P (1 + C z^-1 P_0) / (1 + C z^-1 P)`` built here from the
    plant's own ZOH model (``k wn^2 / (s^2 + 2 zeta wn s + wn^2)``, k its DC-gain ratio); a unit
    step of 60 samples (the window of ``grid_table``) measured by ``step_metrics``. Every axis has
    that response, so the Index is ``overshoot / 20 + settling / 0.04``."""
    ff = grid_feedforward(NOMINAL, FB, dt_s=DT_S)
    n = 60

    def axis(p: PlantParameters) -> tuple[np.ndarray, np.ndarray]:
        ratio = np.asarray(p.dc_gain) @ np.linalg.inv(NOMINAL.dc_gain)
        k = float(ratio[0, 0])
        np.testing.assert_allclose(ratio, k * np.eye(3), atol=1e-12)
        wn, zeta = p.natural_frequency_rad_s, p.damping_ratio
        num, den = scipy.signal.cont2discrete(
            ([k * wn**2], [1.0, 2.0 * zeta * wn, wn**2]), DT_S, method='zoh'
        )[:2]
        return np.trim_zeros(np.squeeze(num), 'f'), np.asarray(den)

    n0, d0 = axis(NOMINAL)
    nc, dc = np.asarray(FB.numerator), np.asarray(FB.denominator)
    z = np.array([1.0, 0.0])
    u = np.concatenate([ff.inputs, np.ones(n - ff.inputs.size)])
    out = {}
    for plant in perturbation_grid(NOMINAL):
        assert plant.params is not None
        n_p, d_p = axis(plant.params)
        # T_P = n_p (dc z d0 + nc n0) / (z d0 (dc z d_p + nc n_p))
        num = np.polymul(n_p, np.polyadd(np.polymul(np.polymul(dc, z), d0), np.polymul(nc, n0)))
        den = np.polymul(
            np.polymul(z, d0), np.polyadd(np.polymul(np.polymul(dc, z), d_p), np.polymul(nc, n_p))
        )
        num = np.concatenate([np.zeros(den.size - num.size), num])
        y = scipy.signal.lfilter(num, den, u)
        m = step_metrics(np.arange(n) * DT_S, y, t_cmd_s=0.0, initial=0.0, target=1.0)
        assert m.settling_time_s is not None
        out[plant.label] = m.overshoot_pct / 20.0 + m.settling_time_s / 0.04
    return out


def test_grid_index_matches_a_recomputation_and_meets_0_6() -> None:
    """The 1 kHz ``robust`` row of ``grid_table`` (per-plant loop through the runtime controller
    and the simulator, one sample of delay) equals the scalar recomputation on each of the 18
    plants (1e-9 relative: the same samples fall in the band); its worst Index is at most 0.6 and
    it is stable on the 128 corners with one and two samples of delay."""
    from micro_platform_control.control.table2 import grid_table

    (row,) = grid_table(loop_rate_hz=1000.0, names=['robust'])
    indices = row['indices']
    assert isinstance(indices, dict)
    recomputed = _recomputed_grid_indices()
    assert indices.keys() == recomputed.keys()
    for label, value in recomputed.items():
        assert indices[label] == pytest.approx(value, rel=1e-9), label
    assert row['worst_index'] == pytest.approx(max(recomputed.values()), rel=1e-9)
    assert max(recomputed.values()) <= 0.6
    assert row['stable_128_delay_1'] and row['stable_128_delay_2']


def test_largest_corner_radius_is_on_a_corner_whose_legs_are_alike() -> None:
    """The feedback is one scalar law per axis through ``G(0)^-1`` and the legs are independent,
    so in leg coordinates a corner's loop is three scalar loops, one per leg: the largest spectral
    radius over the 128 corners is the largest over the 8 whose three legs share their factors
    (the reduction ``bench/tune_robust.py`` searches with), and below the tuner's 0.995 with one
    and two samples of delay. Equal to 1e-12: the same eigenvalues from matrices of different
    size."""
    from micro_platform_control.control.uncertainty import closed_loop_radius, per_leg_corners

    law = feedback_law(NOMINAL, FB, dt_s=DT_S)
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
        assert every < 0.995


@pytest.mark.parametrize(
    ('kwargs', 'needle'),
    [
        ({'numerator': (1.0, np.nan), 'denominator': (1.0, -1.0)}, 'finite'),
        ({'numerator': (1.0,), 'denominator': (1.0, -1.0)}, 'equal length'),
        ({'numerator': (1.0, 0.5), 'denominator': (1.0, -0.9)}, 'z = 1'),
        ({'numerator': (1.0, 0.5), 'denominator': (2.0, -2.0)}, 'monic'),
        ({'numerator': (1.0, 0.5), 'denominator': (1.0, -1.0), 'design_points': 4}, 'odd'),
        ({'numerator': (1.0, 0.5), 'denominator': (1.0, -1.0), 'max_input': 0.5}, 'max_input'),
    ],
)
def test_bad_feedback_is_rejected_naming_the_problem(kwargs: dict, needle: str) -> None:
    """A feedback that is not finite, not proper with a direct term, has no integrator, or
    feedforward targets out of range raises SynthesisError saying which."""
    with pytest.raises(SynthesisError, match=needle):
        AxisFeedback(**kwargs)
