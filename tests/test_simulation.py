"""The simulation core: exact ZOH against independent references, and each optional
non-ideality."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.signal

from micro_platform_control.errors import InvalidInputError, ModelError
from micro_platform_control.plant import PlantParameters, state_space_model
from micro_platform_control.simulation import (
    BoucWenHysteresis,
    NonIdealities,
    PlantSimulator,
    zoh_discretise,
)

DT = 1e-3
BIAS = 5.0


def random_volts(n: int, seed: int = 3) -> np.ndarray:
    return BIAS + np.random.default_rng(seed).normal(0.0, 0.5, (n, 3))


def continuous_zoh_reference(
    params: PlantParameters, volts: np.ndarray, dt_s: float
) -> np.ndarray:
    """Continuous plant under a piecewise-constant input, by superposition of continuous step
    responses.

    ``control.forced_response`` of the *continuous* system with a constant input is exact (its
    interpolation of the input is irrelevant for a constant), so y[n] = sum_k S(t_n - t_k) (u_k -
    u_{k-1}).
    """
    sys = state_space_model(params)
    n = volts.shape[0]
    t = np.arange(n) * dt_s
    step = np.empty((n, 3, 3))  # step[j, out, in]
    for i in range(3):
        resp = control.forced_response(sys, T=t, U=np.outer(np.eye(3)[i], np.ones(n)))
        step[:, :, i] = np.asarray(resp.outputs).T
    du = np.diff(np.vstack([np.zeros(3), volts - BIAS]), axis=0)
    y = np.zeros((n, 3))
    for k in range(n):
        y[k:] += step[: n - k] @ du[k]
    return y


def test_zoh_simulation_matches_continuous_forced_response() -> None:
    volts = random_volts(300)
    sim = PlantSimulator(dt_s=DT)
    y = sim.run_open_loop(volts)
    ref = continuous_zoh_reference(sim.params, volts, DT)
    # tolerance 1e-9 relative to the signal's peak (the requirement); measured ~1e-13
    assert np.max(np.abs(y - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_zoh_matrices_match_scipy_cont2discrete() -> None:
    sys = state_space_model()
    ad, bd = zoh_discretise(np.asarray(sys.A), np.asarray(sys.B), 1e-4)
    ad_s, bd_s, *_ = scipy.signal.cont2discrete(
        (np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D)),
        1e-4,
        method='zoh',
    )
    np.testing.assert_allclose(ad, ad_s, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(bd, bd_s, rtol=1e-12, atol=1e-18)


def test_dc_steady_state_equals_the_dc_gain() -> None:
    sim = PlantSimulator(dt_s=DT)
    dv = np.array([0.04, -0.04, 0.0])
    y = sim.run_open_loop(np.tile(BIAS + dv, (400, 1)))
    np.testing.assert_allclose(y[-1], sim.params.dc_gain @ dv, rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(y[-1][0], 1e-6, rtol=1e-3)  # the paper's 1 um x step takes +/-40 mV


def test_operating_point_offset() -> None:
    sim = PlantSimulator(dt_s=DT, pose_offset=np.array([1e-3, -1e-3, 0.1]))
    np.testing.assert_allclose(sim.output(), [1e-3, -1e-3, 0.1])


def test_saturation_equals_simulating_the_clipped_input() -> None:
    volts = BIAS + np.random.default_rng(1).normal(0, 6.0, (100, 3))
    sat = PlantSimulator(dt_s=DT, nonideal=NonIdealities(saturate=True)).run_open_loop(volts)
    ref = PlantSimulator(dt_s=DT).run_open_loop(np.clip(volts, 0.0, 10.0))
    np.testing.assert_array_equal(sat, ref)


def test_input_delay_shifts_the_response_by_whole_samples() -> None:
    volts = random_volts(120)
    base = PlantSimulator(dt_s=DT).run_open_loop(volts)
    delayed = PlantSimulator(dt_s=DT, nonideal=NonIdealities(input_delay_samples=3)).run_open_loop(
        volts
    )
    np.testing.assert_allclose(delayed[3:], base[:-3], rtol=0, atol=1e-20)
    np.testing.assert_array_equal(delayed[:4], np.zeros((4, 3)))


def test_noise_is_seeded_and_has_the_requested_spread() -> None:
    ni = NonIdealities(noise_std=(5e-9, 5e-9, 1e-7), seed=42)
    volts = np.full((4000, 3), BIAS)
    a = PlantSimulator(dt_s=DT, nonideal=ni).run_open_loop(volts)
    b = PlantSimulator(dt_s=DT, nonideal=ni).run_open_loop(volts)
    np.testing.assert_array_equal(a, b)
    # sample std of 4000 normals is within 5 % of the true value with > 99.9 % probability
    np.testing.assert_allclose(a.std(axis=0), [5e-9, 5e-9, 1e-7], rtol=0.05)


def test_quantisation_rounds_to_the_scale_resolution() -> None:
    q = 5e-9
    ni = NonIdealities(quantisation=(q, q, 0.0))
    y = PlantSimulator(dt_s=DT, nonideal=ni).run_open_loop(random_volts(50))
    np.testing.assert_allclose(y[:, :2] / q, np.round(y[:, :2] / q), atol=1e-6)


def test_hysteresis_opens_a_loop_and_is_absent_when_off() -> None:
    up = np.linspace(0.0, 10.0, 400)
    sweep = np.concatenate([up, up[::-1]])
    volts = np.column_stack([sweep, np.full_like(sweep, BIAS), np.full_like(sweep, BIAS)])
    slow = PlantParameters()
    # quasi-static: hold each voltage 60 ms (the transient decays as e^(-203 t)); compare at equal
    # V up and down

    def final_outputs(nonideal: NonIdealities) -> np.ndarray:
        sim = PlantSimulator(dt_s=DT, params=slow, nonideal=nonideal)
        out = []
        for v in volts:
            for _ in range(60):
                sim.advance(v)
            out.append(sim.output()[0])
        return np.array(out)

    plain = final_outputs(NonIdealities())
    hyst = final_outputs(NonIdealities(hysteresis=BoucWenHysteresis()))
    n = up.size
    gap_plain = np.max(np.abs(plain[:n] - plain[n:][::-1]))
    gap_hyst = np.max(np.abs(hyst[:n] - hyst[n:][::-1]))
    assert gap_plain < 1e-4 * np.ptp(plain)  # what is left of the transient after 60 ms (e^-12)
    assert gap_hyst > 0.05 * np.ptp(hyst)  # a visible loop: > 5 % of the stroke


def test_non_finite_volts_are_rejected_and_the_state_is_unchanged() -> None:
    sim = PlantSimulator(dt_s=DT)
    sim.advance([5.1, 5.0, 5.0])
    before = sim.state.copy()
    with pytest.raises(InvalidInputError, match='finite'):
        sim.advance([np.nan, 5.0, 5.0])
    np.testing.assert_array_equal(sim.state, before)
    assert sim.k == 1


def test_bad_settings_are_rejected() -> None:
    with pytest.raises(ModelError, match='dt_s'):
        PlantSimulator(dt_s=0.0)
    with pytest.raises(ModelError, match='input_delay_samples'):
        NonIdealities(input_delay_samples=-1)
