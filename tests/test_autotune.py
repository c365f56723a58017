"""Self-tuning end to end, offline: sine dwell on a perturbed plant -> bag -> ``micro-platform
autotune`` -> gains file -> the re-tuned law on the perturbed plant.

The sine-dwell run is simulated with PlantSimulator (exact ZOH of eq. 8, sensor noise 2 nm / 50
nrad, seeded) on grid plants of issue 7 (wn x {0.7..1.3}, zeta x {0.7..1.3}, numerator or DC gain
kept) and written by an independent writer (rosbags, tests/analysis_bagfactory.py).
``micro-platform autotune`` runs through ``cli.main`` as the console script would; the gains file
it wrote is loaded with ``load_laws`` and the law is simulated on the *true* perturbed plant with
its design delay (1 sample) at 10 kHz.

Criterion (issue 7, item 4): Index(re-tuned law, perturbed plant) <= 1.2 x Index(nominal law,
nominal plant). Each case is chosen so that the nominal law on the perturbed plant breaks that
bound (checked here, computed, not assumed), so the test fails if the gains file did not carry a
law re-tuned for the identified plant. Identification tolerance 1 % on wn and zeta: noise of ~1e-4
of the response amplitudes averaged over the dwell cycles gives ~1e-4 errors (the sysid round trip
test measures them).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import analysis_bagfactory as fac
from micro_platform_control.analysis.sine_dwell import SineDwellPlan
from micro_platform_control.cli import main
from micro_platform_control.control.gains_file import load_laws
from micro_platform_control.control.laws import design_laws
from micro_platform_control.control.table2 import run_law
from micro_platform_control.experiments import paper_steps
from micro_platform_control.plant import PlantParameters
from micro_platform_control.simulation import NonIdealities, PlantSimulator

DT = 1e-3
LOOP_HZ = 10000.0
DELAY = 1  # design delay of fast and robust (ff_delay_samples default)
PLAN = SineDwellPlan(
    frequencies_hz=(5.0, 10.0, 20.0, 35.0, 50.0, 80.0, 120.0), settle_cycles=3, dwell_cycles=6
)
CASES = [
    ('fast', 0.75, 1.25, 'numerator'),
    ('fast', 1.3, 0.7, 'dc_gain'),
    ('robust', 0.7, 0.7, 'dc_gain'),
]


def _dwell_bag(path: Path, params: PlantParameters) -> Path:
    """The sine-dwell plan on ``params``: pose stamped t_k, voltage k logged at t_k (rosbags
    writer)."""
    sim = PlantSimulator(
        dt_s=DT,
        params=params,
        pose_offset=np.array([1e-4, -2e-4, 0.01]),
        nonideal=NonIdealities(noise_std=(2e-9, 2e-9, 5e-8), seed=11),
    )
    t = np.arange(int(PLAN.duration_s / DT) + 1) * DT
    u = PLAN.volts_at(t)
    y = sim.run_open_loop(u)
    t0 = 1_700_000_000 * 10**9
    stamps = [t0 + int(round(tk * 1e9)) for tk in t]
    series = {
        '/platform/pose': (
            fac.POSE_T,
            [(s, fac.pose_msg(s, *y[k])) for k, s in enumerate(stamps)],
        ),
        '/platform/fine/voltage_cmd': (
            fac.ARRAY_T,
            [(s, fac.array_msg(u[k])) for k, s in enumerate(stamps)],
        ),
    }
    return fac.write_rosbags(path, series)


@pytest.fixture(scope='module')
def nominal_index() -> dict[str, float]:
    """Index of each law designed for and run on the nominal plant (10 kHz, delay 1)."""
    nominal = PlantParameters()
    out = {}
    for law in ('fast', 'robust'):
        laws = design_laws(loop_rate_hz=LOOP_HZ, params=nominal, names=(law,))
        out[law] = run_law(
            law, laws, schedule=paper_steps(), params=nominal, extra_delay_samples=DELAY
        ).index
    return out


@pytest.mark.parametrize(('law', 'wn_factor', 'zeta_factor', 'keep'), CASES)
def test_autotune_recovers_nominal_performance_on_a_grid_plant(
    law: str,
    wn_factor: float,
    zeta_factor: float,
    keep: str,
    nominal_index: dict[str, float],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Identified within 1 %; re-tuned Index <= 1.2 x nominal; the nominal law alone would not
    be."""
    true = PlantParameters().scaled(
        frequency_factor=wn_factor, damping_factor=zeta_factor, keep=keep
    )
    bag = _dwell_bag(tmp_path / 'dwell', true)
    gains = tmp_path / 'gains' / f'{law}.yaml'
    code = main(
        [
            'autotune',
            str(bag),
            '--controller',
            law,
            '--loop-rate-hz',
            str(LOOP_HZ),
            '--out',
            str(gains),
            '--json',
        ]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    report = json.loads(captured.out)
    ident = report['identified']
    assert ident['natural_frequency_rad_s'] == pytest.approx(
        true.natural_frequency_rad_s, rel=0.01
    )
    assert ident['damping_ratio'] == pytest.approx(true.damping_ratio, rel=0.01)
    assert 0 < ident['natural_frequency_std'] < 0.01 * true.natural_frequency_rad_s

    laws = load_laws(gains)
    assert set(laws) == {law} and laws[law].dt_s == pytest.approx(1.0 / LOOP_HZ, rel=1e-12)
    retuned = run_law(law, laws, schedule=paper_steps(), params=true, extra_delay_samples=DELAY)
    assert retuned.stable
    assert retuned.index <= 1.2 * nominal_index[law], (retuned.index, nominal_index[law])
    # the prediction printed by autotune (on the identified plant) agrees with the true-plant run
    assert report['predicted_index']['retuned_on_identified'] == pytest.approx(
        retuned.index, rel=0.05
    )
    # without re-tuning the bound is broken (so the test can fail)
    nominal_laws = design_laws(loop_rate_hz=LOOP_HZ, params=PlantParameters(), names=(law,))
    untuned = run_law(
        law,
        nominal_laws,
        schedule=paper_steps(),
        params=PlantParameters(),
        sim_params=true,
        extra_delay_samples=DELAY,
    )
    assert untuned.index > 1.2 * nominal_index[law]


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2 and 'Traceback' not in err and len(err.strip().splitlines()) == 1, err
    return err


def test_autotune_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """No sine dwell in the bag, an unknown law, an unwritable path: exit 2 with one line naming
    the problem."""
    steps = fac.write_rosbags(tmp_path / 'steps', fac.step_run_series(dt_s=1e-3))
    out = tmp_path / 'g.yaml'
    err = _one_line_error(
        capsys, ['autotune', str(steps), '--controller', 'robust', '--out', str(out)]
    )
    assert 'no sine-dwell segment' in err and not out.exists()
    err = _one_line_error(
        capsys, ['autotune', str(steps), '--controller', 'hinf2', '--out', str(out)]
    )
    assert "unknown control law 'hinf2'" in err and 'robust' in err
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a directory')
    err = _one_line_error(
        capsys,
        ['autotune', str(steps), '--controller', 'robust', '--out', str(blocker / 'g.yaml')],
    )
    assert 'cannot write gains file' in err and 'is not a directory' in err
    err = _one_line_error(
        capsys, ['autotune', str(steps), '--controller', 'robust', '--out', str(tmp_path)]
    )
    assert 'is a directory' in err
