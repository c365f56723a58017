"""The offline proof of the dual stage: 50 seeded random moves over the whole workspace, in
lockstep with the fine non-idealities (saturation, Bouc-Wen hysteresis, scale noise and resolution)
and the coarse ones (1 um encoder, backlash, Coulomb friction) on. Also: the fine laws at three
other poses, scheduled vs not."""

from __future__ import annotations

import json

import numpy as np
import pytest

from micro_platform_control.analysis.moves import DEFAULT_MOVE_BAND
from micro_platform_control.dual_stage_sim import random_moves, run_moves
from micro_platform_control.dual_stage_study import STUDY_POSES, index_at_poses


@pytest.mark.slow
def test_fifty_random_moves_settle_within_20_nm_and_1_urad_without_saturating() -> None:
    run = run_moves(random_moves(50, seed=0), law='hinf', loop_rate_hz=1000.0, seed=0)
    summary = run.summary()
    print('\n50 random moves (min, median, max):\n' + json.dumps(summary, indent=1))
    assert len(run.moves) == 50 and not run.abort_reason
    for i, move in enumerate(run.moves):
        err = np.abs(np.asarray(move.true_final_error))
        measured = np.abs(np.asarray(move.metrics.final_error))
        assert np.all(err <= DEFAULT_MOVE_BAND), f'move {i}: true final error {err.tolist()}'
        assert np.all(measured <= DEFAULT_MOVE_BAND), (
            f'move {i}: measured final error {measured.tolist()}'
        )
        assert move.saturated_samples == 0, f'move {i}: {move.saturated_samples} saturated samples'
        assert (
            move.metrics.settle_time_s is not None and move.metrics.settle_time_s <= move.bound_s
        ), (
            f'move {i}: settle {move.metrics.settle_time_s} s > 1.2 x '
            f'({move.coarse_min_time_s:.3f} s coarse '
            f'minimum + {run.fine_settle_s:.3f} s fine settling)'
        )
        assert move.metrics.fine_stroke_peak is not None and move.metrics.fine_stroke_peak < 1.0
    distances = np.abs(np.array([m.metrics.distance for m in run.moves]))
    assert distances[:, :2].max() > 4.9e-3 and distances[:, 2].max() > np.deg2rad(99.0)
    assert summary['saturated_samples'] == 0 and summary['within_band'] == 50


@pytest.mark.slow
def test_scheduling_keeps_the_fine_laws_at_other_poses() -> None:
    """At three poses across the workspace the per-axis H-infinity, H2 and robust laws keep their
    nominal Index exactly when scheduled (the law sees the nominal plant; 1e-9 allows for round-off
    in the inverse map), and lose without it (the decoupler of the nominal pose leaves the axes
    coupled and the gains off)."""
    rows = index_at_poses(STUDY_POSES, names=('h2', 'hinf', 'robust'))
    print('\n' + json.dumps(rows, indent=1))
    for row in rows:
        assert row['index_scheduled'] == pytest.approx(row['index_nominal_pose'], rel=1e-9)
        assert row['index_unscheduled'] > row['index_nominal_pose']
        assert row['saturated_scheduled'] == 0
