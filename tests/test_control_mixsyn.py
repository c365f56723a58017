"""Mixed-sensitivity H2 / H-infinity (Sec. IV.B): orders, gamma, H2 norm, closed-loop poles vs
independent computations."""

from __future__ import annotations

import control
import numpy as np
import pytest

from micro_platform_control.control.mixsyn import (
    decoupled_axis_plant,
    generalised_plant,
    synthesise,
)
from micro_platform_control.control.weights import paper_weights
from micro_platform_control.errors import SynthesisError
from micro_platform_control.plant import PlantParameters, state_space_model


def _hinf_norm(sys: control.StateSpace, omega: np.ndarray) -> float:
    """max over a grid of the largest singular value (independent of SLICOT)."""
    a, b, c, d = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    n = a.shape[0]
    return max(
        np.linalg.svd(c @ np.linalg.solve(1j * w * np.eye(n) - a, b) + d, compute_uv=False)[0]
        for w in omega
    )


def _match_poles(ours: np.ndarray, theirs: np.ndarray, rel: float) -> None:
    ours = np.asarray(ours)
    theirs = list(np.asarray(theirs))
    assert len(ours) == len(theirs)
    for p in ours:
        j = int(np.argmin([abs(p - q) for q in theirs]))
        assert abs(p - theirs[j]) <= rel * max(1.0, abs(p)), (p, theirs[j])
        theirs.pop(j)


@pytest.mark.parametrize('norm', ['hinf', 'h2'])
def test_per_axis_controllers_are_fourth_order_and_mimo_twelfth(norm):
    """Per axis: 2 plant + 1 W_p + 1 W_T = 4 states (the paper's '4th-order'); full 3x3: 6 + 3 + 3
    = 12."""
    per_axis = synthesise(norm, structure='per-axis')
    assert per_axis.order == 4
    assert all(k.nstates == 4 for k in per_axis.axis_controllers)
    assert per_axis.controller.nstates == 12
    assert synthesise(norm, structure='mimo').order == 12


def test_hinf_gamma_against_python_control_mixsyn_and_frequency_sweep():
    """gamma_opt per axis equals control.mixsyn (augw assembly) and bounds the swept ||N||_inf."""
    w = paper_weights()
    plant = decoupled_axis_plant(PlantParameters())
    ours = synthesise('hinf', structure='per-axis', gamma_factor=1.0)
    for axis in (
        2,
    ):  # alpha: its own W_p; x/y share theirs (one mixsyn call is ~5 s, it starts at 1e100)
        _k, _cl, info = control.mixsyn(
            plant,
            w1=control.ss(w.performance[axis].tf()),
            w2=control.ss(control.tf(w.control_effort[axis], 1)),
            w3=control.ss(w.complementary[axis].tf()),
        )
        # both run SB10AD's bisection to sqrt(eps); the assemblies differ in row order only
        assert ours.axis_norms[axis] == pytest.approx(info[0], rel=1e-3)
    assert ours.gamma == pytest.approx(1.414, abs=0.01)
    # the suboptimal controller of the default design achieves gamma_opt <= ||N||_inf <= 1.05
    # gamma_opt
    design = synthesise('hinf', structure='per-axis')
    gp = generalised_plant(
        plant, (w.performance[0],), (w.complementary[0],), (w.control_effort[0],)
    )
    achieved = _hinf_norm(gp.lft(design.axis_controllers[0]), np.logspace(-4, 7, 3000))
    gamma_opt = ours.axis_norms[0]
    assert gamma_opt * (1 - 1e-3) <= achieved <= design.axis_norms[0] * (1 + 1e-6)
    assert design.axis_norms[0] == pytest.approx(1.05 * gamma_opt, rel=1e-12)


def test_h2_norm_against_python_control_norm_and_optimality():
    """H2 norm (Gramian) equals control.norm(., 2); scaling the controller by 0.9 or 1.1 only makes
    it worse."""
    w = paper_weights()
    plant = decoupled_axis_plant(PlantParameters())
    design = synthesise('h2', structure='per-axis')
    gp = generalised_plant(
        plant,
        (w.performance[0],),
        (w.complementary[0],),
        (w.control_effort[0],),
        drop_performance_feedthrough=True,
    )
    k = design.axis_controllers[0]
    cl = gp.lft(k)
    assert np.allclose(
        np.asarray(cl.D), 0.0
    )  # D11 dropped, strictly proper controller: N is strictly proper
    ref = control.norm(cl, p=2)
    assert design.axis_norms[0] == pytest.approx(ref, rel=1e-6)
    for factor in (0.9, 1.1):
        worse = control.norm(gp.lft(control.ss(k.A, k.B, factor * np.asarray(k.C), k.D)), p=2)
        assert worse > design.axis_norms[0]


def test_h2_problem_with_feedthrough_is_ill_posed():
    """With W_p(inf) = 0.667 kept, N has a feedthrough no strictly proper K can remove: infinite H2
    norm."""
    w = paper_weights()
    plant = decoupled_axis_plant(PlantParameters())
    gp = generalised_plant(
        plant, (w.performance[0],), (w.complementary[0],), (w.control_effort[0],)
    )
    assert np.asarray(gp.D)[2, 0] == pytest.approx(0.667)
    k = synthesise('h2').axis_controllers[0]
    assert np.asarray(gp.lft(k).D)[2, 0] == pytest.approx(0.667)


@pytest.mark.parametrize('norm', ['hinf', 'h2'])
@pytest.mark.parametrize('structure', ['per-axis', 'mimo'])
def test_closed_loop_poles_against_python_control_feedback(norm, structure):
    """Our hand-assembled loop poles equal those of control.feedback(G K) on the physical plant,
    all stable."""
    design = synthesise(norm, structure=structure)
    plant = state_space_model(PlantParameters())
    loop = control.feedback(plant * design.controller, np.eye(3))
    theirs = np.linalg.eigvals(np.asarray(loop.A))
    if structure == 'mimo':
        _match_poles(design.closed_loop_poles, theirs, rel=1e-6)
    else:
        # per-axis poles were computed on the decoupled scalar loops; G K = P(s) diag(K_i) similar
        # by G(0)
        slow = np.sort_complex(theirs[np.abs(theirs) < 1e5])
        ours = np.sort_complex(design.closed_loop_poles[np.abs(design.closed_loop_poles) < 1e5])
        _match_poles(ours, slow, rel=1e-5)
    assert np.max(theirs.real) < 0


def test_wp_pole_is_kept_in_the_controllers():
    """The W_p pole at s = -0.01 stays where eq. (13) puts it and reappears in every controller."""
    assert paper_weights().performance[0].pole == -0.01
    for norm in ('hinf', 'h2'):
        poles = synthesise(norm).axis_controllers[0].poles()
        assert np.min(np.abs(poles + 0.01)) < 1e-6


def test_bad_synthesis_requests_raise():
    """Unknown norm, structure or gamma factor < 1: SynthesisError naming the value."""
    with pytest.raises(SynthesisError, match='norm'):
        synthesise('h3')  # type: ignore[arg-type]
    with pytest.raises(SynthesisError, match='structure'):
        synthesise('hinf', structure='diagonal')  # type: ignore[arg-type]
    with pytest.raises(SynthesisError, match='gamma_factor'):
        synthesise('hinf', gamma_factor=0.5)
