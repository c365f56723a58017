"""Discrete runtime controller: agreement with control.forced_response, anti-windup and bumpless
switching as exact sequences, bad input, reset, no allocation in step()."""

from __future__ import annotations

import math
import tracemalloc

import control
import numpy as np
import pytest

from micro_platform_control.control.laws import design_laws
from micro_platform_control.control.runtime import (
    DiscreteLaw,
    RuntimeController,
    default_antiwindup_gain,
)
from micro_platform_control.errors import ControllerError, InvalidInputError


@pytest.fixture(scope='module')
def laws():
    return design_laws(loop_rate_hz=1000.0)


def _integrator_law(name='pi', gain=None) -> DiscreteLaw:
    """x[k+1] = x + e, u = x + e per channel, with exactly representable numbers."""
    eye = np.eye(3)
    return DiscreteLaw(
        name=name,
        a=eye,
        b=eye,
        c=eye,
        d=eye,
        dt_s=1e-3,
        antiwindup_gain=None if gain is None else gain * eye,
    )


@pytest.mark.parametrize('name', ['pid', 'h2', 'hinf', 'hinf_mimo'])
def test_step_equals_forced_response_of_the_same_discrete_law(laws, name):
    """Unsaturated, step() is exactly x[k+1] = a x + b e, u = c x + d e (+ bias):
    control.forced_response."""
    law = laws[name]
    rng = np.random.default_rng(3)
    n = 300
    errors = rng.normal(0.0, 2e-8, (n, 3))  # small enough to stay inside 0..10 V
    ctl = RuntimeController(laws, active=name)
    ours = np.array([ctl.step(errors[k], np.zeros(3)).copy() for k in range(n)])
    assert ctl.saturation_count == 0
    ref = (
        control.forced_response(
            law.as_statespace(), T=np.arange(n) * law.dt_s, U=errors.T
        ).outputs.T
        + 5.0
    )
    scale = np.max(np.abs(ref - 5.0))
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-9 * scale)


def test_antiwindup_back_calculation_exact_sequence():
    """Integrator law, bias 5, limits 0..10, L = 0.5: hand-computed states and outputs (halves:
    exact in binary)."""
    ctl = RuntimeController({'pi': _integrator_law(gain=0.5)}, active='pi')
    # e = 3: u = x + 3; x+ = x + 3 + 0.5 (v_sat - v)
    expected_out = [8.0, 10.0, 10.0, 10.0]
    expected_state = [3.0, 5.5, 6.75, 7.375]
    for out, state in zip(expected_out, expected_state):
        v = ctl.step([3.0, 3.0, 3.0], [0.0, 0.0, 0.0])
        assert v.tolist() == [out] * 3
        assert ctl.state.tolist() == [state] * 3
    assert ctl.saturation_count == 3
    # the error reverses: with anti-windup the output leaves the limit at once (7.375 - 1 + 5 =
    # 11.375 > 10 still saturated, then x = 7.375 - 1 + 0.5 (10 - 11.375) = 5.6875 -> v = 9.6875)
    assert ctl.step([-1.0] * 3, [0.0] * 3).tolist() == [10.0] * 3
    assert ctl.state.tolist() == [5.6875] * 3
    assert ctl.step([-1.0] * 3, [0.0] * 3).tolist() == [9.6875] * 3


def test_without_antiwindup_the_same_law_winds_up():
    """L = 0: the state integrates 3, 6, 9, 12 while the output sits at 10 V (the reference for the
    test above)."""
    ctl = RuntimeController({'pi': _integrator_law(gain=0.0)}, active='pi')
    states = []
    for _ in range(4):
        ctl.step([3.0] * 3, [0.0] * 3)
        states.append(ctl.state[0])
    assert states == [3.0, 6.0, 9.0, 12.0]


def test_default_antiwindup_gain_is_back_calculation_on_the_slow_modes(laws):
    """c L = (dt/T_t) I and a - L c stable, for every law."""
    for law in laws.values():
        gain = default_antiwindup_gain(law.a, law.c, dt_s=law.dt_s, tracking_time_s=4.48e-3)
        np.testing.assert_allclose(law.c @ gain, (1e-3 / 4.48e-3) * np.eye(3), atol=1e-9)
        assert np.max(np.abs(np.linalg.eigvals(law.a - gain @ law.c))) < 1.0


def test_bumpless_switch_exact_on_hand_made_laws():
    """Switch from an integrator law to a pure gain-plus-integrator law: first output = last
    applied voltage."""
    eye = np.eye(3)
    other = DiscreteLaw(name='other', a=0.5 * eye, b=eye, c=2.0 * eye, d=0.25 * eye, dt_s=1e-3)
    ctl = RuntimeController({'pi': _integrator_law(gain=0.5), 'other': other}, active='pi')
    ctl.step([1.0] * 3, [0.0] * 3)  # v = 6, x = 1
    last = ctl.step([1.0] * 3, [0.0] * 3)  # v = 7, x = 2
    assert last.tolist() == [7.0] * 3
    ctl.switch('other')
    assert ctl.active == 'other'
    # first step of 'other' with e = 1: x = (7 - 5 - 0.25 * 1) / 2 = 0.875, v = 5 + 2 * 0.875 +
    # 0.25 = 7
    assert ctl.step([1.0] * 3, [0.0] * 3).tolist() == [7.0] * 3
    # then x = 0.5 * 0.875 + 1 = 1.4375 -> v = 5 + 2.875 + 0.25 = 8.125
    assert ctl.step([1.0] * 3, [0.0] * 3).tolist() == [8.125] * 3


@pytest.mark.parametrize(
    'pair', [('pid', 'hinf'), ('hinf', 'h2'), ('h2', 'pid'), ('hinf', 'hinf_mimo')]
)
def test_bumpless_switch_between_designed_laws(laws, pair):
    """After a switch the first output equals the last applied voltage to 1e-9 V."""
    first, second = pair
    ctl = RuntimeController(laws, active=first)
    rng = np.random.default_rng(1)
    for _ in range(50):
        ctl.step(rng.normal(0, 1e-7, 3), np.zeros(3))
    last = ctl.last_output
    ctl.switch(second)
    np.testing.assert_allclose(
        ctl.step(rng.normal(0, 1e-7, 3), np.zeros(3)), last, atol=1e-9, rtol=0
    )


def test_unknown_law_and_bad_configuration(laws):
    """Unknown names raise ControllerError and leave the active law; bad limits are rejected."""
    ctl = RuntimeController(laws, active='pid')
    with pytest.raises(ControllerError, match='lqg'):
        ctl.switch('lqg')
    assert ctl.active == 'pid'
    with pytest.raises(ControllerError, match='unknown'):
        RuntimeController(laws, active='nope')
    with pytest.raises(ControllerError):
        RuntimeController(laws, active='pid', voltage_min=5.0, voltage_max=4.0)
    with pytest.raises(ControllerError):
        RuntimeController(laws, active='pid', voltage_bias=float('nan'))
    with pytest.raises(ControllerError):
        RuntimeController({}, active='pid')
    with pytest.raises(ControllerError, match='shape'):
        DiscreteLaw(
            name='bad',
            a=np.eye(2),
            b=np.ones((2, 2)),
            c=np.ones((3, 2)),
            d=np.zeros((3, 3)),
            dt_s=1e-3,
        )
    with pytest.raises(ControllerError, match='non-finite'):
        DiscreteLaw(
            name='bad', a=np.eye(3) * np.nan, b=np.eye(3), c=np.eye(3), d=np.eye(3), dt_s=1e-3
        )


@pytest.mark.parametrize('bad', [float('nan'), float('inf'), -float('inf')])
def test_non_finite_input_holds_and_counts(laws, bad):
    """A non-finite reference or measurement returns the last applied volts, state unchanged,
    counted."""
    ctl = RuntimeController(laws, active='hinf')
    for _ in range(5):
        ctl.step([1e-6, 0, 0], [0, 0, 0])
    state, last = ctl.state, ctl.last_output
    out = ctl.step([1e-6, bad, 0], [0, 0, 0])
    assert np.all(np.isfinite(out)) and out.tolist() == last.tolist()
    out = ctl.step([1e-6, 0, 0], [bad, 0, 0])
    assert out.tolist() == last.tolist()
    np.testing.assert_array_equal(ctl.state, state)
    assert ctl.rejected_count == 2
    with pytest.raises(InvalidInputError):
        ctl.step([0.0, 0.0], [0.0, 0.0, 0.0])


def test_output_always_inside_limits_and_reset(laws):
    """Huge errors saturate to exactly 0 or 10 V; reset returns to the bias with zero state."""
    ctl = RuntimeController(laws, active='pid')
    for k in range(100):
        out = ctl.step([(-1) ** (k // 10) * 1e-3, 0, 0], [0, 0, 0])
        assert np.all(out >= 0.0) and np.all(out <= 10.0) and all(math.isfinite(v) for v in out)
    assert ctl.saturation_count > 0
    ctl.reset()
    assert ctl.last_output.tolist() == [5.0] * 3 and not ctl.state.any()
    assert ctl.hold().tolist() == [5.0] * 3


def test_step_allocates_no_arrays(laws):
    """Nothing is retained by step() and the transient peak is only the element reads' scalar
    objects.

    Reading ``reference[i]`` of an ndarray creates a numpy scalar (32 B) and ``float()`` a Python
    float; a few of them alive at once make the ~180 B peak. A new state vector (12 floats) alone
    would add 208 B, a copy of every matrix product several kB, so the bound below catches any
    array allocation per step.
    """
    ctl = RuntimeController(laws, active='hinf_mimo')
    ref = np.array([1e-9, 0.0, 0.0])
    y = np.array([1e-9, 0.0, 0.0])  # zero error: no integration, no saturation
    for _ in range(10):
        ctl.step(ref, y)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        for _ in range(1000):
            ctl.step(ref, y)
        after, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert after - before < 100  # nothing retained per step (1000 steps)
    assert peak - before < 400


def test_design_laws_registry_cache_and_options():
    """At least pid/h2/hinf, cached by inputs, unknown options and bad rates rejected with
    SynthesisError."""
    from micro_platform_control.errors import SynthesisError

    first = design_laws(loop_rate_hz=2000.0)
    assert {'pid', 'h2', 'hinf'} <= set(first)
    assert design_laws(loop_rate_hz=2000.0)['hinf'] is first['hinf']
    assert all(law.dt_s == 5e-4 for law in first.values())
    assert first['hinf'].info['order'] == 4 and first['hinf'].info['discretisation'] == 'zoh'
    other = design_laws(loop_rate_hz=2000.0, tau_c_s=2e-3, names=('pid',))
    assert other['pid'].info['details']['kc'] == pytest.approx(
        first['pid'].info['details']['kc'] * 0.3
    )
    with pytest.raises(SynthesisError, match='antiwindup_rho'):
        design_laws(antiwindup_rho=1.0)
    with pytest.raises(SynthesisError, match='loop_rate_hz'):
        design_laws(loop_rate_hz=0.0)
    with pytest.raises(SynthesisError, match='unknown control law'):
        design_laws(names=('lqg',))


def test_hold_does_not_integrate(laws):
    """hold() while inputs are stale: same volts, same state, however often it is called."""
    ctl = RuntimeController(laws, active='pid')
    for _ in range(3):
        ctl.step([1e-7, 0, 0], [0, 0, 0])
    state, last = ctl.state, ctl.last_output
    for _ in range(100):
        assert ctl.hold().tolist() == last.tolist()
    np.testing.assert_array_equal(ctl.state, state)
