"""Step metrics (SPEC section 5) against closed forms, and the paper's Index (Sec. V, eq. 12)."""

from __future__ import annotations

import numpy as np
import pytest

from micro_platform_control.errors import InvalidInputError
from micro_platform_control.metrics import paper_index, step_metrics

#: Table II of the paper: overshoot (%) and settling time (s) per axis, and the printed Index.
TABLE2 = {
    'pid': ([20.27, 19.30, 15.27], [0.016, 0.016, 0.014], 1.289),
    'h2': ([0.785, 1.167, 1.915], [0.022, 0.026, 0.048], 0.852),
    'hinf': ([3.859, 2.354, 5.600], [0.015, 0.018, 0.011], 0.555),
}


def second_order_step(t: np.ndarray, zeta: float, wn: float) -> np.ndarray:
    """Unit step response of wn^2/(s^2 + 2 zeta wn s + wn^2), underdamped, closed form."""
    wd = wn * np.sqrt(1 - zeta**2)
    phi = np.arccos(zeta)
    return 1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / np.sqrt(1 - zeta**2)


@pytest.mark.parametrize('direction', [1.0, -1.0])
@pytest.mark.parametrize('zeta', [0.3, 0.6])
def test_overshoot_of_a_second_order_step_matches_the_closed_form(
    zeta: float, direction: float
) -> None:
    wn = 300.0
    t = np.arange(0, 0.2, 1e-6)
    step = 2e-6 * direction
    y = 1e-6 + step * second_order_step(t, zeta, wn)
    m = step_metrics(t + 0.01, y, t_cmd_s=0.01, initial=1e-6, target=1e-6 + step)
    expected = 100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2))
    # the peak is sampled at 1 us; the error is second order in the sampling offset (< 1e-4 %
    # absolute)
    assert m.overshoot_pct == pytest.approx(expected, abs=1e-4)
    assert m.step_size == pytest.approx(step)


def test_settling_time_is_the_last_entry_into_the_band() -> None:
    t = np.arange(0, 1.0, 0.001)
    y = np.zeros_like(t)
    y[t >= 0.1] = 1.0
    y[(t >= 0.3) & (t < 0.35)] = 1.05  # leaves the 2 % band, re-enters at t = 0.35
    m = step_metrics(t, y, t_cmd_s=0.1, initial=0.0, target=1.0)
    assert m.settling_time_s == pytest.approx(0.25, abs=1e-12)
    assert m.overshoot_pct == pytest.approx(5.0)
    wide = step_metrics(t, y, t_cmd_s=0.1, initial=0.0, target=1.0, band=0.06)
    assert wide.settling_time_s == pytest.approx(0.0, abs=1e-12)


def test_never_settling_gives_none_and_an_infinite_index() -> None:
    t = np.arange(0, 0.1, 0.001)
    y = np.where(t > 0.01, 0.5, 0.0)
    m = step_metrics(t, y, t_cmd_s=0.0, initial=0.0, target=1.0)
    assert m.settling_time_s is None
    assert m.steady_state_error == pytest.approx(0.5)
    assert paper_index([0, 0, 0], [0.01, None, 0.01]) == float('inf')


def test_rise_time_of_a_first_order_step_is_tau_ln9() -> None:
    tau = 0.01
    t = np.arange(0, 0.2, 1e-6)
    y = 1 - np.exp(-t / tau)
    m = step_metrics(t, y, t_cmd_s=0.0, initial=0.0, target=1.0)
    assert m.rise_time_s == pytest.approx(tau * np.log(9.0), rel=1e-6)
    assert m.overshoot_pct == 0.0


def test_index_formula_and_the_papers_rounding() -> None:
    """eq. (12) on the printed Table II values gives 1.297/0.864/0.564, not the printed
    1.289/0.852/0.555.

    The gaps (0.008, 0.012, 0.009) are all below what rounding the settling times to the printed 1
    ms can cause (3 axes x 0.5 ms / 0.02 / 6 = 0.0125), so the paper most likely computed the Index
    from unrounded values. We report eq. (12) on our own numbers and quote the paper's beside them.
    """
    ours = {k: paper_index(os, st) for k, (os, st, _) in TABLE2.items()}
    assert ours['pid'] == pytest.approx(
        (20.27 + 19.30 + 15.27) / 60 + (0.016 + 0.016 + 0.014) / 0.12
    )
    assert ours == pytest.approx({'pid': 1.2973, 'h2': 0.86445, 'hinf': 0.56355}, abs=1e-4)
    for key, (_, _, printed) in TABLE2.items():
        assert 0.0 < ours[key] - printed <= 3 * 0.0005 / 0.02 / 6 + 1e-12
    # the ranking is the paper's either way
    assert ours['hinf'] < ours['h2'] < ours['pid']


def test_index_accepts_mappings_and_rejects_wrong_sizes() -> None:
    assert paper_index(
        {'x': 10, 'y': 10, 'alpha': 10}, {'x': 0.02, 'y': 0.02, 'alpha': 0.02}
    ) == pytest.approx(1.0)
    with pytest.raises(InvalidInputError, match='one step per axis'):
        paper_index([1, 2], [0.1, 0.1])


def test_invalid_steps_are_rejected() -> None:
    t = np.arange(10.0)
    with pytest.raises(InvalidInputError, match='non-zero'):
        step_metrics(t, t, t_cmd_s=0, initial=1.0, target=1.0)
    with pytest.raises(InvalidInputError, match='band'):
        step_metrics(t, t, t_cmd_s=0, initial=0.0, target=1.0, band=0.0)
    with pytest.raises(InvalidInputError, match='no finite samples'):
        step_metrics(t, t, t_cmd_s=20.0, initial=0.0, target=1.0)
