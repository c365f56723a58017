"""Closed loop: simulate() against an independently assembled discrete loop, margins against
python-control, robustness cases."""

from __future__ import annotations

import control
import numpy as np
import pytest

from micro_platform_control.control.closed_loop import simulate
from micro_platform_control.control.laws import design_laws
from micro_platform_control.control.mixsyn import decoupled_axis_plant
from micro_platform_control.control.pid import design_pid
from micro_platform_control.control.robustness import (
    discrete_closed_loop_matrix,
    discrete_plant,
    loop_margins,
    spectral_radius,
)
from micro_platform_control.control.runtime import RuntimeController
from micro_platform_control.control.table2 import robustness_table
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.experiments import paper_steps
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import PlantSimulator

RATE_HZ = 10000.0


@pytest.fixture(scope='module')
def laws():
    return design_laws(loop_rate_hz=RATE_HZ)


def _python_control_loop(law, params, delay_samples=0):
    """The same sampled loop built by python-control's interconnection (independent of our
    assembly)."""
    ad, bd, cp = discrete_plant(params, law.dt_s)
    plant = control.ss(ad, bd, cp, np.zeros((3, 3)), law.dt_s)
    if delay_samples:
        z_inv = control.ss(np.zeros((3, 3)), np.eye(3), np.eye(3), np.zeros((3, 3)), law.dt_s)
        for _ in range(delay_samples):
            plant = plant * z_inv
    return control.feedback(plant * law.as_statespace(), np.eye(3))


@pytest.mark.parametrize('name', ['pid', 'h2', 'hinf', 'hinf_mimo'])
@pytest.mark.parametrize('delay', [0, 1])
def test_simulation_equals_forced_response_of_the_loop(laws, name, delay):
    """simulate() (controller object + plant simulator) equals control.forced_response of
    feedback(Gd K)."""
    law = laws[name]
    schedule = paper_steps(hold_s=0.03)
    ctl = RuntimeController(laws, active=name)
    sim = PlantSimulator(dt_s=law.dt_s)
    ours = simulate(
        schedule, controller=ctl, simulator=sim, dt_s=law.dt_s, extra_delay_samples=delay
    )
    assert ours.saturation_count == 0
    loop = _python_control_loop(law, PlantParameters(), delay)
    ref = control.forced_response(loop, T=ours.times_s, U=ours.reference.T).outputs.T
    scale = np.max(np.abs(ref), axis=0)
    np.testing.assert_allclose(ours.outputs, ref, rtol=0, atol=1e-7 * scale.max())


@pytest.mark.parametrize('name', ['pid', 'h2', 'hinf', 'h2_mimo', 'hinf_mimo'])
def test_discrete_closed_loop_poles_against_python_control(laws, name):
    """Eigenvalues of our hand-assembled sampled loop equal the poles of python-control's feedback
    loop."""
    for delay in (0, 1):
        ours = np.sort_complex(
            np.linalg.eigvals(
                discrete_closed_loop_matrix(laws[name], PlantParameters(), delay_samples=delay)
            )
        )
        theirs = np.sort_complex(
            _python_control_loop(laws[name], PlantParameters(), delay).poles()
        )
        assert ours.shape == theirs.shape
        # both have eigenvalues clustered near 0 and repeated ones: compare the characteristic
        # spectra by radius
        assert spectral_radius(np.diag(ours)) == pytest.approx(
            float(np.max(np.abs(theirs))), rel=1e-9
        )
        np.testing.assert_allclose(np.sort(np.abs(ours)), np.sort(np.abs(theirs)), atol=1e-6)
        assert spectral_radius(np.diag(ours)) < 1.0


@pytest.mark.filterwarnings('ignore:stability_margins')
def test_pid_margins_against_python_control():
    """The PID loop is K(z) Pd(z) I, so loop-at-a-time = SISO: compare with stability_margins,
    disk_margins."""
    law = design_laws(loop_rate_hz=RATE_HZ, names=('pid',))['pid']
    ours = loop_margins(law, n_points=20000)
    dt = law.dt_s
    pd = control.c2d(decoupled_axis_plant(PlantParameters()), dt, 'zoh')
    kd = control.c2d(design_pid().axis_controller, dt, 'zoh')
    loop = kd * pd
    gm, pm, _sm, _w_phase, wc = control.stability_margins(loop)[:5]  # wc: gain crossover
    assert ours.gain_margin_db == pytest.approx(20 * np.log10(gm), abs=0.01)
    assert ours.phase_margin_deg == pytest.approx(pm, abs=0.05)
    assert ours.crossover_rad_s == pytest.approx(wc, rel=1e-3)
    omega = np.logspace(-1, np.log10(0.999 * np.pi / dt), 20000)
    dm, dgm, dpm = control.disk_margins(loop, omega)
    assert ours.disk_margin == pytest.approx(dm, rel=1e-6)
    assert ours.disk_gain_margin_db == pytest.approx(
        dgm, rel=1e-6
    )  # python-control returns it in dB
    assert ours.disk_phase_margin_deg == pytest.approx(dpm, rel=1e-6)


def test_paper_pid_is_unstable_at_1khz_and_stable_at_10khz():
    """tau_c = 0.6 ms needs a loop well above 1 kHz: at 1 kHz the sampled loop has spectral radius
    > 1."""
    slow = design_laws(loop_rate_hz=1000.0, names=('pid',))['pid']
    fast = design_laws(loop_rate_hz=RATE_HZ, names=('pid',))['pid']
    assert spectral_radius(discrete_closed_loop_matrix(slow, PlantParameters())) > 1.0
    assert spectral_radius(discrete_closed_loop_matrix(fast, PlantParameters())) < 1.0


def test_robustness_cases_for_hinf():
    """+/-30 % wn and zeta and one extra sample: every case of the per-axis H-infinity law stays
    stable."""
    table = robustness_table(names=['hinf'])
    entry = table[0]
    assert set(entry['cases']) == {
        'nominal',
        'wn x1.3',
        'wn x0.7',
        'zeta x1.3',
        'zeta x0.7',
        '+1 sample delay',
    }
    for case in entry['cases'].values():
        assert case['stable'] and case['spectral_radius'] < 1.0 and case['index'] is not None
    assert entry['margins']['phase_margin_deg'] > 45.0


def test_simulate_rejects_mismatched_rates(laws):
    """dt_s must match the controller and the simulator."""
    ctl = RuntimeController(laws, active='pid')
    with pytest.raises(InvalidInputError, match='dt_s'):
        simulate(paper_steps(), controller=ctl, simulator=PlantSimulator(dt_s=1e-3), dt_s=1e-3)
    with pytest.raises(InvalidInputError, match='extra_delay'):
        simulate(
            paper_steps(),
            controller=ctl,
            simulator=PlantSimulator(dt_s=1e-4),
            dt_s=1e-4,
            extra_delay_samples=-1,
        )
