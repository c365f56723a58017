"""Step schedules: the paper's sequence and the "in force when k dt >= t_s" rule."""

from __future__ import annotations

import numpy as np
import pytest

from micro_platform_control.errors import InvalidInputError
from micro_platform_control.experiments import (
    PAPER_STEP_SIZES,
    PoseCommand,
    StepSchedule,
    paper_steps,
)


def test_paper_steps_single_axis_sequence() -> None:
    sched = paper_steps()
    assert [c.t_s for c in sched.commands] == pytest.approx([0.01, 0.16, 0.31])
    np.testing.assert_allclose(sched.commands[-1].pose, PAPER_STEP_SIZES)
    assert PAPER_STEP_SIZES[2] == pytest.approx(0.002 * np.pi / 180)
    ref = sched.reference_at_samples(1e-3)
    assert ref.shape == (460, 3)
    # sample 10 (t = 0.010 s) is the first with the x step in force
    np.testing.assert_array_equal(ref[9], [0, 0, 0])
    np.testing.assert_allclose(ref[10], [1e-6, 0, 0])
    np.testing.assert_allclose(ref[160], [1e-6, 1e-6, 0])


def test_simultaneous_steps() -> None:
    sched = paper_steps(simultaneous=True)
    assert len(sched.commands) == 1
    np.testing.assert_allclose(sched.commands[0].pose, PAPER_STEP_SIZES)


def test_bad_commands_name_the_field() -> None:
    with pytest.raises(InvalidInputError, match='field alpha'):
        PoseCommand(0.0, (0.0, 0.0, float('nan')))
    with pytest.raises(InvalidInputError, match='t_s'):
        PoseCommand(float('inf'), (0.0, 0.0, 0.0))
    with pytest.raises(InvalidInputError, match='increasing time'):
        StepSchedule.from_rows([(0.2, 0, 0, 0), (0.1, 0, 0, 0)], duration_s=1.0)
