"""Agreement of two runs of the same move schedule, move by move (HIL against the simulator).

A **move table** is one row per move (:class:`MoveRow`): the target, the final error (m, m, rad),
the move-and-settle time (s), the fine stroke peak (fraction) and the saturated samples of the
move's window. It comes from a bag (:func:`move_table_from_run`: ``analysis.moves.measure_moves``
plus :func:`saturated_samples` over the same windows), from ``analyze --json``
(:meth:`MoveRow.from_dict`) or from the offline experiment (:meth:`MoveRow.from_record`).

:func:`compare_move_tables` pairs two tables of the same schedule (row i with row i; the targets
must be equal) and takes the differences ``a - b`` per move:

* final error ``e_a - e_b`` per axis (signed, m and rad),
* settle time ``t_a - t_b`` (s),
* saturated samples ``n_a - n_b``,
* fine stroke peak ``p_a - p_b`` (fraction of the stroke),

then their distribution (min, median, 95th percentile, max; numpy's linear percentile) over the
moves, and lists every move whose difference exceeds the tolerance (:class:`AgreementTolerance`,
``|d| <= tol``) or that has no settle time or no stroke figure in one of the runs.

The default tolerance is that of the emulator's scales against an unquantised simulator
(docs/dual_stage.md section 8): the emulator reports the scales in counts of 5 nm, the simulator
exactly, so a pose that the loop holds at the target reads within one count of it and the final
error (mean of the last 10 ms) of the two runs differs by at most one count, 5 nm for x and y;
alpha comes from ``s3 - s2`` over the scale radius (``kinematics.ScaleGeometry``), one count on
each, so ``2 * 5 nm / radius`` (0.32 urad). The 20 nm band is four counts wide: where the pose
crosses its edge slowly, one count moves the last entry by a few samples, hence 5 ms for the
settle time. A saturated sample is a failure of both runs' requirement, so the difference must be
0. The stroke peak: see :data:`STROKE_PEAK_TOL`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from micro_platform_control.analysis.moves import DEFAULT_MOVE_BAND, measure_moves
from micro_platform_control.errors import InvalidInputError

if TYPE_CHECKING:
    from micro_platform_control.analysis.run import RunData
    from micro_platform_control.dual_stage_sim import MoveRecord

__all__ = [
    'AgreementTolerance',
    'MoveAgreement',
    'MoveDifference',
    'MoveRow',
    'SCALE_COUNT_M',
    'STROKE_PEAK_TOL',
    'compare_move_tables',
    'emulator_tolerance',
    'move_table_from_run',
    'saturated_samples',
]

#: One count of the emulator's linear scales (m; micro_platform_hw ``ScaleCodec.resolution_m``).
SCALE_COUNT_M = 5e-9
#: Stroke peak tolerance (fraction of the 5 V half range): 0.01 = 50 mV. The peak is reached
#: during the coarse motion, where the fine stage takes the coarse tracking error (micrometres);
#: the scale quantisation adds at most half a count (2.5 nm) to what the law sees, which through
#: the fine law's high-frequency gain moves its output by millivolts, not tens of them.
STROKE_PEAK_TOL = 0.01
#: Target equality when two tables are paired (m, rad): the same schedule to float precision.
TARGET_ATOL = 1e-12


@dataclass(frozen=True)
class MoveRow:
    """One move of a run (module docstring); SI units."""

    target: tuple[float, float, float]
    final_error: tuple[float, float, float]
    settle_time_s: float | None
    fine_stroke_peak: float | None
    saturated_samples: int = 0

    @classmethod
    def from_dict(cls, move: Mapping[str, Any], *, saturated_samples: int = 0) -> MoveRow:
        """A row from one entry of ``analyze --json``'s ``moves`` (SPEC section 5 keys).

        Raises
        ------
        InvalidInputError
            If a key is missing or a triple does not have three finite numbers.
        """
        missing = [k for k in ('target', 'final_error', 'settle_time_s') if k not in move]
        if missing:
            raise InvalidInputError(f'move entry without {", ".join(missing)}: {dict(move)!r}')
        settle = move['settle_time_s']
        peak = move.get('fine_stroke_peak')
        return cls(
            target=_triple(move['target'], 'target'),
            final_error=_triple(move['final_error'], 'final_error'),
            settle_time_s=None if settle is None else float(settle),
            fine_stroke_peak=None if peak is None else float(peak),
            saturated_samples=int(saturated_samples),
        )

    @classmethod
    def from_record(cls, record: MoveRecord) -> MoveRow:
        """A row from the offline experiment (:class:`dual_stage_sim.MoveRecord`): the measured
        (not the true) final error, as a bag has it."""
        m = record.metrics
        return cls(
            target=m.target,
            final_error=m.final_error,
            settle_time_s=m.settle_time_s,
            fine_stroke_peak=m.fine_stroke_peak,
            saturated_samples=int(record.saturated_samples),
        )


@dataclass(frozen=True)
class AgreementTolerance:
    """Largest accepted ``|a - b|`` per figure (module docstring for the defaults' reasons)."""

    final_error: tuple[float, float, float]
    settle_time_s: float = 0.005
    saturated_samples: int = 0
    fine_stroke_peak: float = STROKE_PEAK_TOL

    def __post_init__(self) -> None:
        """Validate: finite, >= 0."""
        values = [*self.final_error, self.settle_time_s, self.fine_stroke_peak]
        if len(self.final_error) != 3 or not all(math.isfinite(v) and v >= 0 for v in values):
            raise InvalidInputError(f'agreement tolerances must be finite and >= 0, got {self!r}')
        if self.saturated_samples < 0:
            raise InvalidInputError(
                f'saturated_samples tolerance must be >= 0, got {self.saturated_samples}'
            )


def emulator_tolerance(*, scale_count_m: float = SCALE_COUNT_M) -> AgreementTolerance:
    """The tolerance of a run on the emulator's scales against an unquantised one: one count
    (x, y), ``2 * count / radius`` (alpha), 5 ms, 0 saturated samples, 0.01 of the stroke."""
    from micro_platform_control.kinematics import ScaleGeometry

    alpha = 2.0 * scale_count_m / ScaleGeometry().radius_m
    return AgreementTolerance(final_error=(scale_count_m, scale_count_m, alpha))


@dataclass(frozen=True)
class MoveDifference:
    """``a - b`` for one move (index from 0); NaN where a figure is missing in a run."""

    index: int
    final_error: tuple[float, float, float]
    settle_time_s: float
    saturated_samples: int
    fine_stroke_peak: float
    failures: tuple[str, ...]


#: Figures of a distribution, in order.
DIST_KEYS = ('min', 'median', 'p95', 'max')


@dataclass(frozen=True)
class MoveAgreement:
    """The per-move differences of two runs, their distributions and the failures."""

    labels: tuple[str, str]
    tolerance: AgreementTolerance
    moves: tuple[MoveDifference, ...]
    distribution: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def failures(self) -> list[str]:
        """Every failure, ``move N: ...`` (N from 1)."""
        return [f'move {d.index + 1}: {f}' for d in self.moves for f in d.failures]

    @property
    def ok(self) -> bool:
        """True if every move agrees within the tolerance."""
        return not self.failures

    def format(self) -> list[str]:
        """Text report: the distribution of each difference in display units, the failures."""
        a, b = self.labels
        tol = self.tolerance
        units = {
            'final_error_x': ('nm', 1e9, tol.final_error[0]),
            'final_error_y': ('nm', 1e9, tol.final_error[1]),
            'final_error_alpha': ('urad', 1e6, tol.final_error[2]),
            'settle_time': ('ms', 1e3, tol.settle_time_s),
            'saturated_samples': ('', 1.0, float(tol.saturated_samples)),
            'fine_stroke_peak': ('', 1.0, tol.fine_stroke_peak),
        }
        lines = [
            f'{a} - {b} over {len(self.moves)} moves (min / median / p95 / max; tolerance |d|):'
        ]
        for key, (unit, scale, limit) in units.items():
            dist = self.distribution[key]
            figures = ' / '.join(f'{dist[k] * scale:+.3f}' for k in DIST_KEYS)
            lines.append(f'  {key:<18} {figures} {unit} (<= {limit * scale:.3g} {unit})'.rstrip())
        lines.append(
            f'  agree: {len(self.moves) - len({d.index for d in self.moves if d.failures})}'
            f' of {len(self.moves)} moves'
        )
        lines.extend(f'  {f}' for f in self.failures)
        return lines


def compare_move_tables(
    a: Sequence[MoveRow],
    b: Sequence[MoveRow],
    *,
    tolerance: AgreementTolerance | None = None,
    labels: tuple[str, str] = ('a', 'b'),
) -> MoveAgreement:
    """Per-move differences ``a - b`` of two runs of the same schedule (module docstring).

    Parameters
    ----------
    a, b : sequence of MoveRow
        The two move tables, in schedule order.
    tolerance : AgreementTolerance, optional, keyword-only
        Default :func:`emulator_tolerance`.
    labels : (str, str), keyword-only
        Names of the runs in the report.

    Raises
    ------
    InvalidInputError
        If the tables are empty, have different lengths, or a move's targets differ (not the same
        schedule).
    """
    tol = tolerance if tolerance is not None else emulator_tolerance()
    if len(a) != len(b) or not a:
        raise InvalidInputError(
            f'the move tables must be non-empty and of equal length, got {labels[0]} {len(a)}, '
            f'{labels[1]} {len(b)} moves'
        )
    diffs = []
    for i, (ra, rb) in enumerate(zip(a, b)):
        if not np.allclose(ra.target, rb.target, rtol=0.0, atol=TARGET_ATOL):
            raise InvalidInputError(
                f'move {i + 1}: targets differ ({labels[0]} {list(ra.target)}, '
                f'{labels[1]} {list(rb.target)}): not the same schedule'
            )
        diffs.append(_difference(i, ra, rb, tol, labels))
    return MoveAgreement(
        labels=labels, tolerance=tol, moves=tuple(diffs), distribution=_distributions(diffs)
    )


def _optional_difference(
    values: tuple[float | None, float | None],
    labels: Sequence[str],
    *,
    missing: str,
    limit: float,
    differs: Callable[[float], str],
    failures: list[str],
) -> float:
    """a - b of a figure either run may lack (NaN then): each missing one adds the failure
    ``'<label> <missing>'``, a difference beyond ``limit`` adds ``differs(a - b)``."""
    for label, value in zip(labels, values):
        if value is None:
            failures.append(f'{label} {missing}')
    a, b = values
    if a is None or b is None:
        return math.nan
    if abs(a - b) > limit:
        failures.append(differs(a - b))
    return a - b


def _difference(
    i: int, ra: MoveRow, rb: MoveRow, tol: AgreementTolerance, labels: tuple[str, str]
) -> MoveDifference:
    """One move's differences and failures."""
    failures: list[str] = []
    de = np.subtract(ra.final_error, rb.final_error)
    for axis, d, limit, scale, unit in zip(
        ('x', 'y', 'alpha'), de, tol.final_error, (1e9, 1e9, 1e6), ('nm', 'nm', 'urad')
    ):
        if abs(d) > limit:
            failures.append(
                f'final error {axis} differs by {d * scale:+.3f} {unit} '
                f'(tolerance {limit * scale:.3g} {unit})'
            )
    ds = _optional_difference(
        (ra.settle_time_s, rb.settle_time_s),
        labels,
        missing='does not settle',
        limit=tol.settle_time_s,
        differs=lambda d: (
            f'settle time differs by {d * 1e3:+.3f} ms (tolerance {tol.settle_time_s * 1e3:g} ms)'
        ),
        failures=failures,
    )
    dn = ra.saturated_samples - rb.saturated_samples
    if abs(dn) > tol.saturated_samples:
        failures.append(
            f'saturated samples differ: {labels[0]} {ra.saturated_samples}, '
            f'{labels[1]} {rb.saturated_samples}'
        )
    dp = _optional_difference(
        (ra.fine_stroke_peak, rb.fine_stroke_peak),
        labels,
        missing='has no fine stroke peak (no voltages)',
        limit=tol.fine_stroke_peak,
        differs=lambda d: (
            f'fine stroke peak differs by {d:+.4f} (tolerance {tol.fine_stroke_peak:g})'
        ),
        failures=failures,
    )
    return MoveDifference(
        index=i,
        final_error=(float(de[0]), float(de[1]), float(de[2])),
        settle_time_s=float(ds),
        saturated_samples=int(dn),
        fine_stroke_peak=float(dp),
        failures=tuple(failures),
    )


def _distributions(diffs: Sequence[MoveDifference]) -> dict[str, dict[str, float]]:
    """min / median / p95 / max of each difference over the moves (NaN entries left out; all
    NaN if none is left)."""
    columns = {
        'final_error_x': [d.final_error[0] for d in diffs],
        'final_error_y': [d.final_error[1] for d in diffs],
        'final_error_alpha': [d.final_error[2] for d in diffs],
        'settle_time': [d.settle_time_s for d in diffs],
        'saturated_samples': [float(d.saturated_samples) for d in diffs],
        'fine_stroke_peak': [d.fine_stroke_peak for d in diffs],
    }
    out: dict[str, dict[str, float]] = {}
    for key, values in columns.items():
        x = np.asarray(values, dtype=float)
        x = x[np.isfinite(x)]
        if x.size == 0:
            out[key] = {k: math.nan for k in DIST_KEYS}
            continue
        out[key] = {
            'min': float(np.min(x)),
            'median': float(np.median(x)),
            'p95': float(np.percentile(x, 95.0)),
            'max': float(np.max(x)),
        }
    return out


def saturated_samples(
    volts_t_s: ArrayLike,
    volts: ArrayLike,
    *,
    t_start_s: float,
    t_end_s: float,
    voltage_min: float = 0.0,
    voltage_max: float = 10.0,
) -> int:
    """Voltage samples with ``t_start_s <= t <= t_end_s`` that have a channel at or beyond an
    amplifier limit (``V <= voltage_min`` or ``V >= voltage_max``): the commands a law clipped."""
    t = np.asarray(volts_t_s, dtype=float).reshape(-1)
    v = np.asarray(volts, dtype=float).reshape(-1, 3)
    if t.size != v.shape[0]:
        raise InvalidInputError(
            f'{t.size} voltage stamps for {v.shape[0]} voltage samples: they must pair'
        )
    sel = (t >= t_start_s) & (t <= t_end_s)
    at_limit = np.any((v[sel] <= voltage_min) | (v[sel] >= voltage_max), axis=1)
    return int(np.count_nonzero(at_limit))


def move_table_from_run(
    run: RunData, *, band: ArrayLike = DEFAULT_MOVE_BAND
) -> tuple[list[MoveRow], list[str]]:
    """The move table of a bag: :func:`measure_moves` (the figures ``analyze`` prints) and the
    saturated samples over the same windows (``t_cmd_j <= t < t_cmd_{j+1}``); (rows, warnings).

    Raises
    ------
    InvalidInputError
        If the bag has moves but no fine voltages (the stroke and saturation need them).
    """
    metrics, warnings = measure_moves(run, band=band)
    if metrics and run.volts_t_s.size == 0:
        raise InvalidInputError(
            f'{run.bag}: no fine/voltage_cmd samples; the move table needs the fine voltages'
        )
    starts = run.move_t_s
    rows = []
    for m in metrics:
        j = int(np.flatnonzero(np.isclose(starts, m.t_cmd_s, rtol=0.0, atol=1e-12))[0])
        end = float(starts[j + 1]) - 1e-12 if j + 1 < starts.size else math.inf
        rows.append(
            MoveRow(
                target=m.target,
                final_error=m.final_error,
                settle_time_s=m.settle_time_s,
                fine_stroke_peak=m.fine_stroke_peak,
                saturated_samples=saturated_samples(
                    run.volts_t_s, run.volts, t_start_s=m.t_cmd_s, t_end_s=end
                ),
            )
        )
    return rows, warnings


def _triple(values: Any, what: str) -> tuple[float, float, float]:
    """Three finite floats, or InvalidInputError naming ``what``."""
    try:
        arr: NDArray[np.float64] = np.asarray(values, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise InvalidInputError(f'{what} must be three numbers, got {values!r}') from None
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f'{what} must be finite, got {arr.tolist()}')
    return float(arr[0]), float(arr[1]), float(arr[2])
