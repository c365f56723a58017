"""Batched closed loop across plants (control/batch.py) against the per-plant loop
(table2.run_law).

The reference is the code every other result uses: ``run_law`` simulates one plant with the runtime
controller and measures each step with ``step_metrics``. The batch groups the matrix products
differently, so its outputs differ by round-off (about 1e-15 relative); the Index is asserted equal
to 1e-9 relative, orders of magnitude above that round-off and far below any change of a sample in
the settling band (one 0.1 ms sample of settling time moves the Index by 1e-4 / 0.02 / 6 ~ 8e-4).
"""

from __future__ import annotations

import numpy as np
import pytest

from micro_platform_control.control.batch import PlantBatch, batch_index, plant_independent_states
from micro_platform_control.control.laws import DEFAULT_OPTIONS, LAW_REGISTRY, design_laws
from micro_platform_control.control.table2 import run_law
from micro_platform_control.control.uncertainty import perturbation_grid, sampled_plants
from micro_platform_control.experiments import paper_steps
from micro_platform_control.plant import PlantParameters

NOMINAL = PlantParameters()


def _compare(
    name: str, rate_hz: float, plants: list[PlantParameters], schedule: object, delay: int
) -> tuple[np.ndarray, list]:
    laws = design_laws(loop_rate_hz=rate_hz, params=NOMINAL, names=(name,))
    runs = [
        run_law(
            name, laws, schedule=schedule, params=NOMINAL, sim_params=p, extra_delay_samples=delay
        )
        for p in plants
    ]
    batch = batch_index(
        laws[name],
        PlantBatch.from_params(plants, dt_s=laws[name].dt_s),
        schedule,
        extra_delay_samples=delay,
    )
    ref = np.array([r.index for r in runs])
    assert np.array_equal(np.isinf(ref), np.isinf(batch.index))
    finite = np.isfinite(ref)
    np.testing.assert_allclose(batch.index[finite], ref[finite], rtol=1e-9)
    for k, r in enumerate(runs):
        got = batch.overshoot_pct[k]
        want = [r.metrics[a].overshoot_pct for a in ('x', 'y', 'alpha')]
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    return batch.index, runs


def test_batch_equals_per_plant_loop_on_the_grid() -> None:
    """hinf at 1 kHz (no reference path, no extra delay) on the 18 grid plants: the Index of each
    plant, including the plants on which it never settles (inf)."""
    grid = [g.params for g in perturbation_grid(NOMINAL)]
    index, _ = _compare('hinf', 1000.0, grid, paper_steps(hold_s=0.06), 0)
    assert np.isinf(index).any() and np.isfinite(index).any()


def test_batch_equals_per_plant_loop_for_the_two_dof_law_with_delay() -> None:
    """robust at 10 kHz with its one sample of computation delay (417 of its 423 states are the
    reference register, simulated once for all plants) on four sampled plants."""
    delay = LAW_REGISTRY['robust'].design_delay_samples(dict(DEFAULT_OPTIONS))
    assert delay == 1
    _compare('robust', 10000.0, sampled_plants(4, seed=11), paper_steps(hold_s=0.03), delay)


def test_batch_equals_per_plant_loop_when_saturated() -> None:
    """Steps 40x the paper's drive the PID into the 0..10 V limits: the anti-windup path matches
    too."""
    schedule = paper_steps(hold_s=0.04, step_sizes=[40e-6, -40e-6, 1.4e-3])
    _, runs = _compare('pid', 10000.0, sampled_plants(3, seed=2), schedule, 0)
    assert all(r.result.saturation_count > 0 for r in runs)


def test_plant_independent_states_are_the_reference_register() -> None:
    """The two-DOF law's register (3 x H states) is plant independent; a one-DOF law has no such
    state."""
    laws = design_laws(loop_rate_hz=10000.0, params=NOMINAL, names=('robust', 'pid'))
    free = plant_independent_states(laws['robust'])
    n_fb = laws['robust'].n_states - int(free.sum())
    assert free[:-n_fb].all() and not free[-n_fb:].any() and n_fb == 6
    assert not plant_independent_states(laws['pid']).any()


def test_sampled_plants_are_seeded_and_in_the_box() -> None:
    """Same seed, same plants; wn within +/-30 % of nominal; bad arguments are refused."""
    from micro_platform_control.errors import InvalidInputError

    a, b = sampled_plants(50, seed=4), sampled_plants(50, seed=4)
    assert [p.natural_frequency_rad_s for p in a] == [p.natural_frequency_rad_s for p in b]
    ratios = np.array([p.natural_frequency_rad_s for p in a]) / NOMINAL.natural_frequency_rad_s
    assert ratios.min() >= 0.7 - 1e-12 and ratios.max() <= 1.3 + 1e-12
    with pytest.raises(InvalidInputError):
        sampled_plants(0)


def test_interpolated_index_reads_settling_at_the_band_crossing() -> None:
    """``index_interpolated`` takes each step's settling time where ``|y - target|`` crosses the
    band, linearly interpolated between the last sample outside and the next one: recomputed here
    from the outputs of the per-plant loop (``run_law``) of the 1 kHz robust law on six grid
    plants (1e-9 relative, as the Index). It is at most the sampled Index, by less than one sample
    of settling time per axis."""
    from micro_platform_control.control.table2 import schedule_steps
    from micro_platform_control.metrics import INDEX_OVERSHOOT_SCALE_PCT, INDEX_SETTLING_SCALE_S

    plants = [g.params for g in perturbation_grid(NOMINAL)][::3]
    schedule = paper_steps(hold_s=0.06)
    laws = design_laws(loop_rate_hz=1000.0, params=NOMINAL, names=('robust',))
    law = laws['robust']
    batch = batch_index(
        law, PlantBatch.from_params(plants, dt_s=law.dt_s), schedule, extra_delay_samples=1
    )
    for k, p in enumerate(plants):
        run = run_law(
            'robust', laws, schedule=schedule, params=NOMINAL, sim_params=p, extra_delay_samples=1
        )
        t, y = run.result.times_s, run.result.outputs
        total = 0.0
        for axis, t_cmd, initial, target, t_end in schedule_steps(schedule):
            window = (t >= t_cmd) & (t < t_end - 1e-9 * law.dt_s)
            err = np.abs(y[window, axis] - target)
            edge = 0.02 * abs(target - initial)
            outside = np.flatnonzero(err > edge)
            assert outside.size and outside[-1] < err.size - 1
            j = outside[-1]
            crossing = j + (err[j] - edge) / (err[j] - err[j + 1])
            total += crossing * law.dt_s / INDEX_SETTLING_SCALE_S
            total += run.metrics[('x', 'y', 'alpha')[axis]].overshoot_pct / (
                INDEX_OVERSHOOT_SCALE_PCT
            )
        assert batch.index_interpolated[k] == pytest.approx(total / 6.0, rel=1e-9)
    gap = batch.index - batch.index_interpolated
    assert np.all(gap >= 0) and np.all(gap < 3 * law.dt_s / INDEX_SETTLING_SCALE_S / 6.0)
