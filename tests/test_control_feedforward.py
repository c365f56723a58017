"""The time-optimal step feedforward: checked by simulating it through the plant on a finer
grid."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from micro_platform_control.control.feedforward import design_step_feedforward
from micro_platform_control.errors import SynthesisError
from micro_platform_control.experiments import PAPER_STEP_SIZES
from micro_platform_control.simulation import PlantSimulator

DT = 1e-3
SUB = 4


@pytest.fixture(scope='module')
def ff():
    return design_step_feedforward(dt_s=DT, substeps=SUB)


def test_every_sign_combination_of_the_paper_steps_settles_between_samples_too(ff) -> None:
    for signs in itertools.product([-1.0, 0.0, 1.0], repeat=3):
        if not any(signs):
            continue
        step = np.array(signs) * PAPER_STEP_SIZES
        volts = 5.0 + ff.volts_per_unit @ step  # (H, 3)
        volts = np.vstack([volts, np.tile(5.0 + ff.steady_volts_per_unit @ step, (200, 1))])
        assert np.all((volts >= 0.5) & (volts <= 9.5))  # inside the 4.5 V budget
        fine = PlantSimulator(dt_s=DT / SUB).run_open_loop(np.repeat(volts, SUB, axis=0))
        after = fine[ff.settle_samples * SUB :]
        for axis in range(3):
            tol = 0.02 * PAPER_STEP_SIZES[axis] * (1 + 1e-6)
            assert np.all(np.abs(after[:, axis] - step[axis]) <= tol), (signs, axis)
            if step[axis] != 0:  # no overshoot at any instant, in the direction of the step
                assert np.max(np.sign(step[axis]) * (fine[:, axis] - step[axis])) <= tol * 0.5


def test_settling_at_1khz_with_one_sample_delay_is_three_samples(ff) -> None:
    # one sample of computation delay, then two samples of input: the earliest sample-accurate
    # settling without ringing between samples (a 2-sample solution exists only for the sampled
    # outputs)
    assert ff.settle_samples == 3
    np.testing.assert_array_equal(ff.volts_per_unit[0], 0.0)  # the delayed sample
    np.testing.assert_allclose(ff.outputs_per_unit[-1], np.eye(3), atol=1e-9)


def test_inconsistent_band_shares_are_rejected() -> None:
    with pytest.raises(SynthesisError, match='share_own'):
        design_step_feedforward(dt_s=DT, share_own=0.8, share_cross=0.2)
