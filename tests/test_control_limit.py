"""The minimum-time limit (issue 7): LP solutions checked by simulating them through the plant."""

from __future__ import annotations

import numpy as np
import pytest

from micro_platform_control.control.limit import minimum_time_step, settling_limit
from micro_platform_control.errors import SynthesisError
from micro_platform_control.experiments import PAPER_STEP_SIZES
from micro_platform_control.simulation import PlantSimulator


def simulate_volts(volts: np.ndarray, dt_s: float, axis: int, extra: int = 400) -> np.ndarray:
    """Run the LP's voltages, then its steady-state input for ``extra`` samples, through the ZOH
    simulator."""
    sim = PlantSimulator(dt_s=dt_s)
    target = np.zeros(3)
    target[axis] = PAPER_STEP_SIZES[axis]
    u_ss = 5.0 + np.linalg.solve(sim.params.dc_gain, target)
    seq = np.vstack([volts, np.tile(u_ss, (extra, 1))])
    return sim.run_open_loop(seq)


@pytest.mark.parametrize('axis', [0, 1, 2])
def test_limit_at_1khz_with_one_sample_delay_settles_when_it_says_and_stays(axis: int) -> None:
    lim = minimum_time_step(axis, dt_s=1e-3, delay_samples=1, minimise_index=True)
    y = simulate_volts(lim.volts, 1e-3, axis)
    size = PAPER_STEP_SIZES[axis]
    k = int(round(lim.settling_time_s / 1e-3))
    inside = np.abs(y[:, axis] - size) <= 0.02 * abs(size) * (1 + 1e-6)
    assert inside[k:].all() and not inside[k - 1]
    # y_0 is at rest and the delayed first input acts from sample 1, so the earliest possible is
    # sample 2
    assert k == 2
    assert np.all((lim.volts >= 0.0) & (lim.volts <= 10.0))
    assert lim.overshoot_pct < 1e-6  # the index-minimising solution has no overshoot at 1 kHz


def test_continuous_limit_is_below_the_sampled_ones() -> None:
    fine = settling_limit(dt_s=1e-4, max_settle_s=0.005)
    coarse = settling_limit(dt_s=1e-3, delay_samples=1)
    assert all(f < c for f, c in zip(fine.settling_time_s, coarse.settling_time_s))
    assert fine.index_lower_bound < coarse.index_lower_bound
    # at 0.1 ms the bound is about 0.7 ms per axis and uses the whole voltage range
    assert max(fine.settling_time_s) < 1.0e-3
    assert np.isclose(max(np.max(np.abs(a.volts - 5.0)) for a in fine.axes), 5.0)


def test_impossible_request_is_reported() -> None:
    with pytest.raises(SynthesisError, match='settles the x step'):
        minimum_time_step(
            0, dt_s=1e-3, step_size=1e-3, max_settle_s=0.005
        )  # 1 mm is beyond the stroke
