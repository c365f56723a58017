"""What a loop through the bridge and a device sees, offline: the bridge's slew limit, whole scale
counts, the device's own sample grid (docs/benchmarks.md, "fast through the bridge").

Each is an effect the emulator path showed and the simulated device does not have: the fast law's
minimum-time input clipped by the 1000 V/s slew limit (its 1 um step overshot by 125 %), the 20 nm
band of a 1 um step read in 5 nm counts, and frames that reach the device on either side of one of
its sample instants.
"""

from __future__ import annotations

import numpy as np
import pytest

from micro_platform_control.control.defaults import REALTIME_FF_SLEW_V_PER_S
from micro_platform_control.control.feedforward import design_step_feedforward
from micro_platform_control.control.laws import design_laws
from micro_platform_control.control.table2 import run_law
from micro_platform_control.errors import InvalidInputError
from micro_platform_control.experiments import PAPER_STEP_SIZES, paper_steps
from micro_platform_control.kinematics import ScaleGeometry
from micro_platform_control.plant import PlantParameters
from micro_platform_control.realtime.session import QuantisedScales, predicted_index
from micro_platform_control.simulation import PlantSimulator
from micro_platform_hw.inner_loop_device import PHASE_STEPS, grid_aligned_start_ns
from micro_platform_hw.safety import SafetyLimits

RATE_HZ = 1000.0
DT_S = 1.0 / RATE_HZ
BRIDGE_SLEW_V_PER_S = SafetyLimits().slew_rate_v_per_s


class SlewLimited:
    """A sampled plant behind the bridge's slew limit: its input moves by at most ``step_v`` per
    sample toward the commanded volts (the bridge supervisor at one period per step)."""

    def __init__(self, plant: PlantSimulator, *, step_v: float) -> None:
        self.plant = plant
        self.step_v = step_v
        self.applied = np.full(3, plant.voltage_bias)

    @property
    def dt_s(self) -> float:
        return self.plant.dt_s

    def output(self) -> np.ndarray:
        return self.plant.output()

    def advance(self, volts: np.ndarray) -> None:
        self.applied = self.applied + np.clip(volts - self.applied, -self.step_v, self.step_v)
        self.plant.advance(self.applied)

    def reset(self) -> None:
        self.plant.reset()
        self.applied = np.full(3, self.plant.voltage_bias)


def _leg_steps(max_step_v: float | None) -> np.ndarray:
    """Per leg and axis: the largest sample-to-sample change of the paper-size step's input (V),
    from the bias before the command to the steady value after the sequence."""
    ff = design_step_feedforward(dt_s=DT_S, delay_samples=1, max_step_v=max_step_v)
    volts = ff.volts_per_unit * PAPER_STEP_SIZES[None, None, :]
    steady = (ff.steady_volts_per_unit * PAPER_STEP_SIZES)[None]
    full = np.concatenate([np.zeros((1, 3, 3)), volts, steady], axis=0)
    return np.abs(np.diff(full, axis=0)).max(axis=0)


def test_unlimited_minimum_time_step_exceeds_the_bridge_slew_per_sample() -> None:
    # the cause: at 1 kHz the unlimited design changes a leg by more than the 1 V the bridge's
    # 1000 V/s allows in one period (measured 1.48 V on leg 1 for the x step)
    assert _leg_steps(None).max() > BRIDGE_SLEW_V_PER_S * DT_S


def test_slew_budget_bounds_every_step_of_the_feedforward() -> None:
    budget = REALTIME_FF_SLEW_V_PER_S * DT_S
    # the LP bounds the sum over axes per leg, so each single-axis step is inside it too; the last
    # change (to the steady value) is not a constraint of the program, it is checked here
    assert _leg_steps(budget).max() <= budget + 1e-9


def _index_through_slew(ff_slew_v_per_s: float, *, slew: bool) -> float:
    params = PlantParameters()
    laws = design_laws(
        loop_rate_hz=RATE_HZ,
        params=params,
        names=('fast',),
        ff_delay_samples=1,
        ff_slew_v_per_s=ff_slew_v_per_s,
    )

    def measure(plant):  # noqa: ANN001, ANN202
        return SlewLimited(plant, step_v=BRIDGE_SLEW_V_PER_S * DT_S) if slew else plant

    run = run_law(
        'fast',
        laws,
        schedule=paper_steps(hold_s=0.15),
        params=params,
        extra_delay_samples=1,
        measure=measure,
    )
    return run.index


def test_fast_law_designed_for_the_slew_limit_passes_the_bridge_unchanged() -> None:
    # designed within 900 V/s, the bridge's 1000 V/s limit never acts: the same Index to round-off
    free = _index_through_slew(REALTIME_FF_SLEW_V_PER_S, slew=False)
    assert _index_through_slew(REALTIME_FF_SLEW_V_PER_S, slew=True) == pytest.approx(
        free, rel=1e-9
    )
    # the unlimited design loses its braking pulse in the slew limit: several times worse
    assert _index_through_slew(0.0, slew=True) > 3.0 * _index_through_slew(0.0, slew=False)


def test_quantised_scales_read_whole_counts() -> None:
    plant = PlantSimulator(dt_s=DT_S, params=PlantParameters())
    q = QuantisedScales(plant, resolution_m=5e-9)
    plant.advance(np.array([5.3, 4.9, 5.1]))
    plant.advance(np.array([5.3, 4.9, 5.1]))
    true = plant.output()
    got = q.output()
    # x and y are scales 1 and 2 themselves: whole multiples of 5 nm, the nearest ones
    assert got[0] == pytest.approx(5e-9 * np.rint(true[0] / 5e-9), abs=1e-18)
    assert got[1] == pytest.approx(5e-9 * np.rint(true[1] / 5e-9), abs=1e-18)
    assert abs(got[0] - true[0]) <= 2.5e-9 and abs(got[1] - true[1]) <= 2.5e-9
    # alpha from scale 3 - scale 2: within one count over the scale radius
    assert abs(got[2] - true[2]) <= 5e-9 / ScaleGeometry().radius_m


@pytest.mark.parametrize('bad', [0.0, -5e-9, float('nan'), float('inf')])
def test_quantised_scales_reject_a_bad_resolution(bad: float) -> None:
    with pytest.raises(InvalidInputError, match='resolution_m'):
        QuantisedScales(PlantSimulator(dt_s=DT_S), resolution_m=bad)


def test_prediction_through_5nm_counts_is_what_the_device_path_measures() -> None:
    # hinf_d1 through the emulator measured 0.460-0.468 (docs/benchmarks.md); offline with exact
    # outputs 0.4333, through 5 nm counts 0.4524: the counts are most of that gap
    schedule = paper_steps(hold_s=0.15)
    exact = predicted_index('hinf_d1', rate_hz=RATE_HZ, schedule=schedule)
    counted = predicted_index(
        'hinf_d1', rate_hz=RATE_HZ, schedule=schedule, scale_resolution_m=5e-9
    )
    assert exact == pytest.approx(0.4333, abs=5e-4)
    assert counted == pytest.approx(0.4524, abs=5e-4)


@pytest.mark.parametrize('grid_offset_s', [0.0, 0.3e-3, 0.77e-3])
@pytest.mark.parametrize('one_way_s', [0.2e-3, 0.45e-3])
def test_grid_alignment_sends_frames_to_the_middle_of_the_device_period(
    grid_offset_s: float, one_way_s: float
) -> None:
    """A device on its grid ``c + j T`` latching ``j = floor((a - c)/T)`` for a frame arriving at
    ``a = s + delta``: the probes of BridgeDevice.measure_round_trip (spacing T (1 + 1/20)), then
    the loop's frames at the aligned start arrive at phase 1/2 of the device period, to within
    half a probe step (the median of an evenly swept phase)."""
    period_s = DT_S
    sends = 10.0 + np.arange(100) * period_s * (1.0 + 1.0 / PHASE_STEPS)
    latched = np.floor((sends + one_way_s - grid_offset_s) / period_s)
    offsets = sends - latched * period_s
    start_ns = 10_500_000_123
    aligned = grid_aligned_start_ns(
        start_ns, list(offsets), period_ns=1_000_000, send_offset_s=0.1e-3
    )
    assert start_ns <= aligned < start_ns + 1_000_000
    frames = aligned * 1e-9 + np.arange(50) * period_s + 0.1e-3
    phase = ((frames + one_way_s - grid_offset_s) / period_s) % 1.0
    assert np.all(np.abs(phase - 0.5) <= 0.5 / PHASE_STEPS + 1e-6)
