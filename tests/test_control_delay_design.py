"""Laws designed for one sample of computation delay (pid_d1, h2_d1, hinf_d1) against independent
references."""

from __future__ import annotations

import control
import numpy as np
import pytest

from micro_platform_control.control import delay_design as dd
from micro_platform_control.control.laws import LAW_REGISTRY, design_laws
from micro_platform_control.control.robustness import (
    discrete_closed_loop_matrix,
    loop_margins,
    spectral_radius,
)
from micro_platform_control.control.table2 import run_law, table2
from micro_platform_control.control.weights import paper_weights
from micro_platform_control.experiments import paper_steps
from micro_platform_control.plant import PlantParameters

P = PlantParameters()
SCHEDULE = paper_steps(hold_s=0.15)


def test_delayed_axis_plant_is_the_zoh_plant_one_sample_later():
    """Impulse response of the augmented plant = that of the ZOH plant shifted by one sample
    (python-control)."""
    sys_d = dd.delayed_axis_plant(P, dt_s=1e-3, delay_samples=1)
    axis = control.c2d(
        control.ss(
            control.tf(
                [P.natural_frequency_rad_s**2],
                [1, 2 * P.damping_ratio * P.natural_frequency_rad_s, P.natural_frequency_rad_s**2],
            )
        ),
        1e-3,
        'zoh',
    )
    _, h_delayed = control.impulse_response(sys_d, T=np.arange(20) * 1e-3)
    _, h = control.impulse_response(axis, T=np.arange(20) * 1e-3)
    np.testing.assert_allclose(np.ravel(h_delayed)[1:], np.ravel(h)[:-1], rtol=1e-9, atol=1e-12)
    assert np.ravel(h_delayed)[:2] == pytest.approx([0.0, 0.0])


@pytest.mark.parametrize('rate', [1000.0, 10000.0])
def test_hinf_d1_is_a_verified_suboptimal_discrete_hinf_controller(rate):
    """The achieved ||N||_inf (python-control's frequency response, independent of our sweep) lies
    between the discrete optimum and the level used, and the loop with the delay is stable."""
    dt = 1.0 / rate
    gp = dd._axis_generalised_plant(
        P, paper_weights(), 0, dt_s=dt, delay_samples=1, drop_feedthrough=False
    )
    g_opt, _ = dd._gamma_opt(gp)
    gamma, k = dd._controller_at(gp, 1.05 * g_opt)
    assert 1.05 * g_opt <= gamma < 1.2 * g_opt
    cl = gp.lft(k)
    omega = np.concatenate([[1e-3], np.logspace(-1, np.log10(0.999 * np.pi / dt), 3000)])
    resp = control.frequency_response(cl, omega)
    peak = max(np.linalg.svd(resp.fresp[:, :, i], compute_uv=False)[0] for i in range(omega.size))
    assert peak <= gamma * (1 + 2e-3)
    assert peak >= g_opt * 0.9  # not far below the optimum: the optimum is a real bound (1 % grid)
    assert np.max(np.abs(np.linalg.eigvals(np.asarray(cl.A)))) < 1.0


def test_h2_d1_is_h2_optimal_within_its_scalings():
    """The central controller at a large gamma minimises the discrete H2 norm: scaling it either
    way raises it (norm from python-control's discrete Gramian, independent of ours)."""
    gp = dd._axis_generalised_plant(
        P, paper_weights(), 0, dt_s=1e-3, delay_samples=1, drop_feedthrough=True
    )
    _, k = dd._controller_at(gp, dd.H2_GAMMA_FACTOR * 1.3)

    def h2(scale: float) -> float:
        cl = gp.lft(k * scale)
        a, b, c, d = (np.asarray(m) for m in (cl.A, cl.B, cl.C, cl.D))
        w = control.dlyap(a, b @ b.T)
        return float(np.sqrt(np.trace(c @ w @ c.T + d @ d.T)))

    assert h2(1.0) == pytest.approx(dd.discrete_h2_norm(gp.lft(k)), rel=1e-9)
    assert h2(0.9) > h2(1.0) and h2(1.1) > h2(1.0)


def test_pid_d1_gains_are_simc_with_the_loop_dead_time():
    """theta = 1.5 T + tau_D/N, tau_c = 1.5 theta, Kc = tau1/(tau_c + theta), tau_I = min(tau1,
    4(tau_c + theta))."""
    law = design_laws(loop_rate_hz=1000.0, names=('pid_d1',))['pid_d1']
    tau0 = 1.0 / P.natural_frequency_rad_s
    theta = 1.5e-3 + tau0 / 10.0
    details = law.info['details']
    assert details['theta_s'] == pytest.approx(theta, rel=1e-12)
    assert details['kc'] == pytest.approx(tau0 / (2.5 * theta), rel=1e-12)
    assert details['tau_i_s'] == pytest.approx(min(tau0, 4 * 2.5 * theta), rel=1e-12)


@pytest.mark.parametrize('rate', [1000.0, 10000.0])
def test_delay_designed_laws_are_stable_with_margins_and_beat_the_paper_laws_in_real_time(rate):
    names = ('pid', 'h2', 'hinf', 'pid_d1', 'h2_d1', 'hinf_d1')
    laws = design_laws(loop_rate_hz=rate, names=names)
    result = {}
    for name in names:
        radius = spectral_radius(discrete_closed_loop_matrix(laws[name], P, delay_samples=1))
        run = run_law(name, laws, schedule=SCHEDULE, params=P, extra_delay_samples=1)
        disk = (
            loop_margins(laws[name], P, delay_samples=1, n_points=800).disk_margin
            if radius < 1
            else 0.0
        )
        result[name] = (radius, run.index, disk)
    for name in ('pid_d1', 'h2_d1', 'hinf_d1'):
        assert result[name][0] < 1.0
        assert result[name][2] >= 0.6, (name, result[name])
        assert LAW_REGISTRY[name].design_delay_samples({}) == 1
    # with the delay it was designed for, hinf_d1 keeps a larger disk margin than the paper's hinf
    # at both rates
    assert result['hinf_d1'][2] > result['hinf'][2]
    if rate == 1000.0:
        # ... and at 1 kHz, where one sample matters, a much better Index (at 10 kHz it is slower:
        # 0.39 vs 0.29)
        assert result['hinf_d1'][1] < 0.5 * result['hinf'][1]
        assert (
            result['pid'][0] > 1.0
        )  # the paper's PID: unstable at 1 kHz with or without the delay
        assert result['hinf_d1'][1] == pytest.approx(0.433, abs=0.01)  # docs/controllers.md


def test_table2_rows_carry_delay_and_disk_margin_and_the_override():
    table, runs = table2(loop_rate_hz=1000.0, names=('hinf', 'hinf_d1'), with_limit=False)
    ours = {r['variant'].split(':')[0]: r for r in table['rows'] if r['source'] == 'ours'}
    assert ours['hinf']['delay_samples'] == 0 and ours['hinf_d1']['delay_samples'] == 1
    assert ours['hinf_d1']['disk_margin'] == pytest.approx(
        loop_margins(
            design_laws(loop_rate_hz=1000.0, names=('hinf_d1',))['hinf_d1'],
            P,
            delay_samples=1,
            n_points=800,
        ).disk_margin
    )
    table1, runs1 = table2(loop_rate_hz=1000.0, names=('hinf',), with_limit=False, delay_samples=1)
    row = [r for r in table1['rows'] if r['source'] == 'ours'][0]
    assert row['delay_samples'] == 1
    assert row['index'] == pytest.approx(runs1['hinf'].index)
    assert (
        row['index'] > 3.0
    )  # the paper's hinf with real time's one sample: 3.27 (docs/controllers.md)


def test_margins_of_a_two_dof_law_are_those_of_its_feedback_states():
    """table2's disk margin of a two-DOF law uses only its feedback states: the same margins as the
    whole law."""
    from micro_platform_control.control.table2 import feedback_part

    law = design_laws(loop_rate_hz=1000.0, names=('fast',))['fast']
    small = feedback_part(law)
    assert small.n_states < law.n_states
    full = loop_margins(law, P, delay_samples=1, n_points=400)
    part = loop_margins(small, P, delay_samples=1, n_points=400)
    assert part.disk_margin == pytest.approx(full.disk_margin, rel=1e-9)
    assert part.phase_margin_deg == pytest.approx(full.phase_margin_deg, rel=1e-9)


def test_delay_mismatch_names_the_laws_the_inner_loop_should_not_run_and_their_variant():
    """The paper's zero-delay laws are flagged where the loop gives one sample of delay, with their
    delay-designed variant; the delay-designed laws are not; fast follows its ff_delay_samples."""
    from micro_platform_control.control.laws import delay_mismatch

    assert delay_mismatch('hinf', {}, delay_samples=1) == (
        'law hinf is designed for 0 sample(s) of computation delay and this loop gives it 1: '
        'use hinf_d1'
    )
    assert delay_mismatch('h2_mimo', {}, delay_samples=1).endswith('gives it 1')  # no variant
    for name in ('pid_d1', 'h2_d1', 'hinf_d1', 'robust', 'fast'):
        assert delay_mismatch(name, {}, delay_samples=1) is None, name
    assert delay_mismatch('hinf', {}, delay_samples=0) is None
    assert 'designed for 0' in delay_mismatch('fast', {'ff_delay_samples': 0}, delay_samples=1)
    assert delay_mismatch('from_a_gains_file', {}, delay_samples=1) is None


def test_the_inner_loop_controller_defaults_design_what_micro_platform_run_designs_in_real_time():
    """A simulator or bridge started on its own with the inner loop (``ros2 run``) builds the same
    laws as ``micro-platform run`` and the launch files in real time (``design_for_clock``): the
    in-process fine_controller's design defaults are the real-time ones (fast's feedforward
    inside the bridge's slew limit, one sample of delay)."""
    from micro_platform_bringup.graph import design_for_clock
    from micro_platform_control.params.tables import (
        INNER_LOOP_CONTROLLER_PARAMETERS,
        INNER_LOOP_CONTROLLER_PREFIX,
    )

    inner = {
        spec.name[len(INNER_LOOP_CONTROLLER_PREFIX + 'design.') :]: spec.default
        for spec in INNER_LOOP_CONTROLLER_PARAMETERS
        if spec.name.startswith(INNER_LOOP_CONTROLLER_PREFIX + 'design.')
    }
    for field, value in design_for_clock(None, clock_mode='realtime').items():
        assert inner[field] == value, field
    assert inner['ff_slew_v_per_s'] > 0  # unlimited (0) is what lockstep designs
