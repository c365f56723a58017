"""Agreement of two move tables (analysis.move_agreement), without ROS, on small synthetic tables
with hand-computed expected output.

Numbers are chosen exactly representable where it matters (binary fractions of nm are not, so the
differences are compared to 1e-24 m / 1e-15 s: float rounding of the subtraction, far below any
figure).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from micro_platform_control.analysis.move_agreement import (
    AgreementTolerance,
    MoveRow,
    compare_move_tables,
    emulator_tolerance,
    move_table_from_run,
    saturated_samples,
)
from micro_platform_control.analysis.run import RunData
from micro_platform_control.errors import InvalidInputError

NM = 1e-9
UR = 1e-6


def _row(t, e, settle, peak, sat=0) -> MoveRow:  # noqa: ANN001
    return MoveRow(
        target=tuple(t),
        final_error=tuple(e),
        settle_time_s=settle,
        fine_stroke_peak=peak,
        saturated_samples=sat,
    )


TARGETS = [(1e-3, 0.0, 0.1), (0.0, -1e-3, 0.0), (2e-3, 2e-3, -0.5), (0.0, 0.0, 0.0), (-1e-3, 0, 0)]


def _tables() -> tuple[list[MoveRow], list[MoveRow]]:
    """a - b per move: x 0, 1, 2, 3, 4 nm; y -4 .. 0 nm; alpha 0.1 urad each; settle 0, +1, -1,
    +2, 0 ms; stroke +0.002 .. ; no saturation."""
    b = [_row(t, (0.0, 0.0, 0.0), 1.0, 0.1) for t in TARGETS]
    a = [
        _row(
            t,
            (i * NM, (i - 4) * NM, 0.1 * UR),
            1.0 + (0.0, 0.001, -0.001, 0.002, 0.0)[i],
            0.1 + 0.002 * i,
        )
        for i, t in enumerate(TARGETS)
    ]
    return a, b


def test_distributions_and_agreement_of_synthetic_tables() -> None:
    a, b = _tables()
    got = compare_move_tables(a, b, labels=('hil', 'sim'))
    assert got.ok, got.failures
    d = got.distribution
    # x: 0..4 nm -> median 2, p95 = 3 + 0.8 * (4 - 3) = 3.8 (linear interpolation at 0.95 * 4)
    assert d['final_error_x'] == pytest.approx(
        {'min': 0.0, 'median': 2 * NM, 'p95': 3.8 * NM, 'max': 4 * NM}, abs=1e-24
    )
    assert d['final_error_y'] == pytest.approx(
        {'min': -4 * NM, 'median': -2 * NM, 'p95': -0.2 * NM, 'max': 0.0}, abs=1e-24
    )
    assert d['final_error_alpha'] == pytest.approx(
        {'min': 0.1 * UR, 'median': 0.1 * UR, 'p95': 0.1 * UR, 'max': 0.1 * UR}, abs=1e-21
    )
    # settle: sorted -1, 0, 0, 1, 2 ms
    assert d['settle_time'] == pytest.approx(
        {'min': -0.001, 'median': 0.0, 'p95': 0.0018, 'max': 0.002}, abs=1e-15
    )
    assert d['saturated_samples'] == {'min': 0.0, 'median': 0.0, 'p95': 0.0, 'max': 0.0}
    assert d['fine_stroke_peak'] == pytest.approx(
        {'min': 0.0, 'median': 0.004, 'p95': 0.0076, 'max': 0.008}, abs=1e-15
    )
    assert [m.index for m in got.moves] == [0, 1, 2, 3, 4]
    assert got.moves[3].settle_time_s == pytest.approx(0.002, abs=1e-15)
    text = '\n'.join(got.format())
    assert 'hil - sim over 5 moves' in text
    assert 'final_error_x      +0.000 / +2.000 / +3.800 / +4.000 nm (<= 5 nm)' in text
    assert 'settle_time        -1.000 / +0.000 / +1.800 / +2.000 ms (<= 5 ms)' in text
    assert 'agree: 5 of 5 moves' in text


def test_each_figure_beyond_its_tolerance_is_named_per_move() -> None:
    a, b = _tables()
    a[1] = _row(TARGETS[1], (6 * NM, 0.0, 0.0), 1.006, 0.1)  # x 6 nm, settle +6 ms
    a[2] = _row(TARGETS[2], (0.0, 0.0, 0.4 * UR), 1.0, 0.1, sat=3)  # alpha 0.4 urad, saturation
    a[3] = _row(TARGETS[3], (0.0, 0.0, 0.0), None, 0.2)  # never settles; stroke +0.1
    a[4] = _row(TARGETS[4], (0.0, -5 * NM, 0.0), 1.0, None)  # y exactly one count: agrees
    got = compare_move_tables(a, b, labels=('hil', 'sim'))
    assert not got.ok
    assert got.failures == [
        'move 2: final error x differs by +6.000 nm (tolerance 5 nm)',
        'move 2: settle time differs by +6.000 ms (tolerance 5 ms)',
        'move 3: final error alpha differs by +0.400 urad (tolerance 0.324 urad)',
        'move 3: saturated samples differ: hil 3, sim 0',
        'move 4: hil does not settle',
        'move 4: fine stroke peak differs by +0.1000 (tolerance 0.01)',
        'move 5: hil has no fine stroke peak (no voltages)',
    ]
    assert math.isnan(got.moves[3].settle_time_s) and math.isnan(got.moves[4].fine_stroke_peak)
    # NaN entries are left out of the distributions: settle over moves 1, 2, 3, 5 = 0, 6, 0, 0 ms
    assert got.distribution['settle_time']['max'] == pytest.approx(0.006, abs=1e-15)
    assert got.distribution['settle_time']['median'] == 0.0
    assert got.distribution['saturated_samples']['max'] == 3.0
    assert 'agree: 1 of 5 moves' in '\n'.join(got.format())


def test_default_tolerance_is_one_emulator_scale_count() -> None:
    from micro_platform_control.kinematics import ScaleGeometry

    tol = emulator_tolerance()
    r = ScaleGeometry().radius_m
    assert tol.final_error == (5e-9, 5e-9, 1e-8 / r)
    assert tol.final_error[2] == pytest.approx(0.3237e-6, abs=0.0001e-6)  # R1 = 30.9 mm
    assert (tol.settle_time_s, tol.saturated_samples, tol.fine_stroke_peak) == (0.005, 0, 0.01)
    with pytest.raises(InvalidInputError, match='finite and >= 0'):
        AgreementTolerance(final_error=(math.nan, 0.0, 0.0))
    with pytest.raises(InvalidInputError, match='>= 0'):
        AgreementTolerance(final_error=(0.0, 0.0, 0.0), saturated_samples=-1)


def test_tables_of_different_schedules_are_rejected() -> None:
    a, b = _tables()
    with pytest.raises(InvalidInputError, match=r'hil 4, sim 5 moves'):
        compare_move_tables(a[:4], b, labels=('hil', 'sim'))
    with pytest.raises(InvalidInputError, match='non-empty'):
        compare_move_tables([], [])
    a[2] = _row((2e-3, 2e-3, -0.4), (0, 0, 0), 1.0, 0.1)
    with pytest.raises(InvalidInputError, match='move 3: targets differ .*not the same schedule'):
        compare_move_tables(a, b)


def test_rows_from_analyze_json_entries() -> None:
    entry = {
        'bag': 'b',
        't_cmd_s': 0.05,
        'target': [1e-3, 0.0, 0.1],
        'distance': [1e-3, 0.0, 0.1],
        'final_error': [1e-10, -2e-10, 3e-9],
        'settle_time_s': None,
        'fine_stroke_peak': 0.25,
    }
    row = MoveRow.from_dict(entry, saturated_samples=2)
    assert row == MoveRow((1e-3, 0.0, 0.1), (1e-10, -2e-10, 3e-9), None, 0.25, 2)
    with pytest.raises(InvalidInputError, match='without final_error'):
        MoveRow.from_dict({'target': [0, 0, 0], 'settle_time_s': 1.0})
    with pytest.raises(InvalidInputError, match='final_error must be finite'):
        MoveRow.from_dict({**entry, 'final_error': [0.0, math.inf, 0.0]})
    with pytest.raises(InvalidInputError, match='target must be three numbers'):
        MoveRow.from_dict({**entry, 'target': [0.0, 1.0]})


def test_saturated_samples_count_the_commands_at_the_limits() -> None:
    t = np.arange(6) * 0.001
    v = np.full((6, 3), 5.0)
    v[1, 0] = 10.0  # at the upper limit
    v[3, 2] = 0.0  # at the lower limit
    v[4] = [9.999, 0.001, 5.0]  # inside
    v[5, 1] = 10.0  # outside the window below
    assert saturated_samples(t, v, t_start_s=0.0, t_end_s=0.0045) == 2
    assert saturated_samples(t, v, t_start_s=0.002, t_end_s=1.0) == 2
    assert saturated_samples(t, v, t_start_s=0.0, t_end_s=1.0, voltage_max=9.999) == 4
    with pytest.raises(InvalidInputError, match='5 voltage stamps for 6 voltage samples'):
        saturated_samples(t[:5], v, t_start_s=0.0, t_end_s=1.0)


def test_move_table_of_a_run_uses_the_analyze_windows() -> None:
    """Two moves at t = 0 and 0.1 s on a 1 ms pose record; the first one saturates once (at
    0.05 s), the second one twice, one of them at its own command sample (0.1 s: the window of
    move 2 starts there, that of move 1 ends just before)."""
    t = np.arange(200) * 0.001
    targets = np.array([[1e-6, 0.0, 0.0], [1e-6, 2e-6, 0.0]])
    pose = np.where((t < 0.1)[:, None], targets[0], targets[1])
    volts = np.full((200, 3), 5.0)
    volts[50, 0] = 10.0
    volts[100, 1] = 0.0
    volts[150, 2] = 10.0
    run = RunData(
        bag='synthetic',
        path=Path('synthetic.mcap'),
        controller=None,
        namespace='/platform',
        t0_ns=0,
        pose_t_s=t,
        pose=pose,
        cmd_t_s=np.zeros(0),
        cmd=np.zeros((0, 3)),
        volts_t_s=t,
        volts=volts,
        move_t_s=np.array([0.0, 0.1]),
        move=targets,
    )
    rows, warnings = move_table_from_run(run)
    assert warnings == []
    assert [r.saturated_samples for r in rows] == [1, 2]
    assert [r.settle_time_s for r in rows] == [0.0, 0.0]
    assert [r.fine_stroke_peak for r in rows] == [1.0, 1.0]
    assert rows[1].target == (1e-6, 2e-6, 0.0)
    np.testing.assert_allclose(rows[1].final_error, 0.0, rtol=0, atol=1e-20)  # mean of 10
    bare = RunData(**{**run.__dict__, 'volts_t_s': np.zeros(0), 'volts': np.zeros((0, 3))})
    with pytest.raises(InvalidInputError, match='synthetic: no fine/voltage_cmd samples'):
        move_table_from_run(bare)
