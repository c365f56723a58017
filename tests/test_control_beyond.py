"""Issue 7: the fast and robust two-degree-of-freedom laws, checked on the numbers the issue asks
for."""

from __future__ import annotations

import numpy as np
import pytest

from micro_platform_control.control.closed_loop import simulate
from micro_platform_control.control.laws import design_laws
from micro_platform_control.control.robustness import loop_margins
from micro_platform_control.control.runtime import RuntimeController
from micro_platform_control.control.table2 import grid_table, run_law
from micro_platform_control.experiments import paper_steps
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import PlantSimulator

NOMINAL = PlantParameters()


@pytest.fixture(scope='module')
def laws_10k():
    return design_laws(loop_rate_hz=10000.0)


@pytest.fixture(scope='module')
def laws_1k():
    return design_laws(loop_rate_hz=1000.0)


@pytest.mark.parametrize('simultaneous', [False, True])
def test_fast_law_at_10khz_meets_the_index_target(laws_10k, simultaneous: bool) -> None:
    run = run_law(
        'fast',
        laws_10k,
        schedule=paper_steps(simultaneous=simultaneous),
        params=NOMINAL,
        extra_delay_samples=1,
    )
    assert run.index <= 0.035  # issue 7; measured 0.0325 (1.3 ms per axis, no overshoot)
    volts = run.result.volts
    assert np.all((volts > 0.0) & (volts < 10.0)) and run.result.saturation_count == 0


@pytest.mark.parametrize('simultaneous', [False, True])
def test_fast_law_at_1khz_is_at_the_intersample_limit(laws_1k, simultaneous: bool) -> None:
    """3 samples after the command, no overshoot: Index 0.075. The issue's 0.07 needs 2 samples,
    which with a one-sample computation delay only an input that rings between samples can do
    (docs/beyond_the_paper.md)."""
    run = run_law(
        'fast',
        laws_1k,
        schedule=paper_steps(simultaneous=simultaneous),
        params=NOMINAL,
        extra_delay_samples=1,
    )
    assert run.index == pytest.approx(0.075, abs=1e-9)
    assert all(m.overshoot_pct < 1e-6 for m in run.metrics.values())


@pytest.mark.parametrize('rate', [1000.0, 10000.0])
def test_fast_law_disk_margin_with_one_sample_of_delay(rate: float, laws_1k, laws_10k) -> None:
    law = (laws_1k if rate == 1000.0 else laws_10k)['fast']
    margins = loop_margins(law, NOMINAL, delay_samples=1)
    assert margins.disk_margin >= 0.67  # about +/-6 dB and +/-37 deg on every loop


def test_on_the_nominal_plant_the_feedback_sees_nothing(laws_10k) -> None:
    """Two-DOF on its own model: the response is the feedforward's, so the feedback states stay at
    zero."""
    law = laws_10k['fast']
    ctl = RuntimeController({'fast': law}, active='fast')
    sim = PlantSimulator(dt_s=law.dt_s)
    res = simulate(
        paper_steps(simultaneous=True),
        controller=ctl,
        simulator=sim,
        dt_s=law.dt_s,
        extra_delay_samples=1,
    )
    n_fb = law.info['details']['feedback_order']
    assert np.max(np.abs(ctl.state[-n_fb:])) < 1e-12
    k0 = 100  # the command at 0.01 s
    k_settle = law.info['feedforward_settle_samples']
    steps = np.array(paper_steps(simultaneous=True).commands[0].pose)
    # from the feedforward's settling sample on, every axis inside 0.9 of its 2 % band (the
    # design's own share)
    assert np.all(
        np.abs(res.outputs[k0 + k_settle :] - steps) <= 0.9 * 0.02 * np.abs(steps) * (1 + 1e-6)
    )  # LP tolerance
    assert not np.all(np.abs(res.outputs[k0 + k_settle - 1] - steps) <= 0.02 * np.abs(steps))


def test_switching_into_a_two_dof_law_is_bumpless(laws_1k) -> None:
    ctl = RuntimeController(laws_1k, active='hinf')
    sim = PlantSimulator(dt_s=1e-3)
    ref = np.array([1e-6, 0.0, 0.0])
    for _ in range(50):
        y = sim.output()
        sim.advance(ctl.step(ref, y).copy())
    last = ctl.last_output
    ctl.switch('fast')
    first = ctl.step(ref, sim.output()).copy()
    np.testing.assert_allclose(first, last, rtol=0, atol=1e-12)


def test_robust_law_worst_case_and_robust_stability() -> None:
    rows = {
        r['controller']: r
        for r in grid_table(loop_rate_hz=10000.0, names=['robust', 'pid', 'h2', 'hinf'])
    }
    robust = rows['robust']
    assert robust['worst_index'] is not None and robust['worst_index'] <= 0.5
    assert robust['stable_128_delay_1'] and robust['stable_128_delay_2']
    # the paper's laws on the same grid are far worse (or do not settle on some plant)
    for name in ('pid', 'h2', 'hinf'):
        worst = rows[name]['worst_index']
        assert worst is None or worst > 2 * robust['worst_index']


def test_robust_law_is_offered_only_at_its_tuning_rates() -> None:
    """Tuned at 10 kHz (PIDF) and 1 kHz (worst-case feedback); the 10 kHz gains are unstable at
    1 kHz (spectral radius 3.3 on the corners), so at any other rate it is not built, and asking
    fails with the command that re-tunes it."""
    from micro_platform_control.control.laws import available_laws
    from micro_platform_control.errors import SynthesisError

    assert 'robust' in available_laws(10000.0) and 'robust' in available_laws(1000.0)
    assert 'robust' not in available_laws(2000.0)
    assert 'worst-case order-6' in str(
        design_laws(loop_rate_hz=1000.0, names=('robust',))['robust'].info['variant']
    )
    with pytest.raises(
        SynthesisError, match="'robust' is tuned for 10000, 1000 Hz only.*tune_robust"
    ):
        design_laws(loop_rate_hz=2000.0, names=('robust',))


def test_1khz_robust_law_settles_on_every_grid_plant_and_is_stable_on_the_corners() -> None:
    """At 1 kHz with one sample of delay the worst-case law has a worst Index of at most 0.6 on the
    18 grid plants (60 ms windows) and is stable on the 128 per-leg corners with one and two
    samples of delay (the project's targets). Every other 1 kHz law either leaves a grid plant
    unsettled or has a worst Index above 2.5 times the robust law's."""
    rows = {
        r['controller']: r
        for r in grid_table(
            loop_rate_hz=1000.0, names=['robust', 'pid_d1', 'h2_d1', 'hinf_d1', 'fast']
        )
    }
    robust = rows['robust']
    assert robust['worst_index'] is not None and robust['worst_index'] <= 0.6
    assert robust['stable_128_delay_1'] and robust['stable_128_delay_2']
    for name in ('pid_d1', 'h2_d1', 'hinf_d1', 'fast'):
        worst = rows[name]['worst_index']
        assert worst is None or worst > 2.5 * robust['worst_index'], (name, worst)


def test_sampled_only_design_still_needs_three_samples_at_1khz() -> None:
    """Even constraining only the loop samples (ff_substeps=1), the shared voltage budget that
    keeps the paper's steps in any combination inside 0..10 V leaves 3 samples: the issue's 0.07 is
    out of reach at 1 kHz."""
    laws = design_laws(loop_rate_hz=1000.0, names=('fast',), ff_substeps=1)
    assert laws['fast'].info['feedforward_settle_samples'] == 3
