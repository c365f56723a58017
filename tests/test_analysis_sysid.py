"""Sine-dwell plan, identification round trip and replay through bags written by rosbags.

Round trip: an offline PlantSimulator run with known, non-nominal parameters is driven by the
sine-dwell plan, written to a bag (rosbags writer), read back and identified from the recorded
voltages alone. Tolerances: with sensor noise of 2 nm / 50 nrad (about 1e-4 of the response
amplitudes) the fit is limited by noise averaged over ~300 cycles; 0.5 % on wn and zeta and 1 % on
the significant gains are well above that (the reference run recovers them to ~1e-5) and well below
the 15 % / 30 % perturbation applied, so a fit that ignored the data would fail.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import analysis_bagfactory as fac
from micro_platform_control.analysis.replay import replay_run
from micro_platform_control.analysis.run import load_run
from micro_platform_control.analysis.sine_dwell import SineDwellPlan
from micro_platform_control.analysis.sysid import normalised_response, sysid_run
from micro_platform_control.errors import BagError, InvalidInputError
from micro_platform_control.plant import PlantParameters, state_space_model
from micro_platform_control.simulation import NonIdealities, PlantSimulator

DT = 1e-3
TRUE = PlantParameters().scaled(frequency_factor=1.15, damping_factor=0.7)


def _dwell_bag(path: Path, *, old_volts: bool) -> Path:
    """rosbags directory bag of a sine-dwell run of the TRUE plant (pose stamped t_k).

    Voltages: VoltageCommand stamped t_k (the sample each answers) but logged up to 0.1 s late in
    scrambled order, as a busy recorder receives them, so only stamp pairing recovers the input; or
    (``old_volts``) the earlier header-less Float64MultiArray, one per sample, logged at t_k.
    """
    plan = SineDwellPlan()
    sim = PlantSimulator(
        dt_s=DT,
        params=TRUE,
        pose_offset=np.array([1e-4, -2e-4, 0.01]),
        nonideal=NonIdealities(noise_std=(2e-9, 2e-9, 5e-8), seed=3),
    )
    t = np.arange(int(plan.duration_s / DT) + 1) * DT
    u = plan.volts_at(t)
    y = sim.run_open_loop(u)
    t0 = 1_700_000_000 * 10**9
    stamps = [t0 + int(round(tk * 1e9)) for tk in t]
    series = {
        '/platform/pose': (fac.POSE_T, [(s, fac.pose_msg(s, *y[k])) for k, s in enumerate(stamps)])
    }
    if old_volts:
        series['/platform/fine/voltage_cmd'] = (
            fac.ARRAY_T,
            [(s, fac.array_msg(u[k])) for k, s in enumerate(stamps)],
        )
    else:
        late = np.random.default_rng(7).integers(0, 100_000_000, len(stamps))
        series['/platform/fine/voltage_cmd'] = (
            fac.VOLTS_T,
            [(s + int(late[k]), fac.volts_msg(s, u[k])) for k, s in enumerate(stamps)],
        )
    return fac.write_rosbags(path, series)


@pytest.fixture(scope='module')
def dwell_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sine-dwell bag with stamped voltage commands (the current contract)."""
    return _dwell_bag(tmp_path_factory.mktemp('sysid') / 'dwell', old_volts=False)


def test_plan_volts_segments_and_validation() -> None:
    """The plan is continuous, one channel at a time, at bias in the gaps; bad plans are rejected
    by field."""
    plan = SineDwellPlan(
        frequencies_hz=(10.0, 40.0), amplitude_v=0.5, dwell_cycles=4, settle_cycles=2
    )
    segs = plan.segments()
    assert [(s.channel, s.frequency_hz) for s in segs] == [
        (c, f) for c in range(3) for f in (10.0, 40.0)
    ]
    assert segs[0].t_end_s - segs[0].t_start_s == pytest.approx(6 / 10.0)
    t = np.arange(0, plan.duration_s, 1e-4)
    v = plan.volts_at(t)
    assert np.all(np.sum(np.abs(v - 5.0) > 1e-12, axis=1) <= 1)
    assert (
        np.max(np.abs(np.diff(v, axis=0))) <= 0.5 * 2 * np.pi * 40.0 * 1e-4 * 1.001
    )  # continuous
    assert plan.volts_at(segs[1].t_start_s + 0.25 / 40.0)[0] == pytest.approx(5.5)
    with pytest.raises(InvalidInputError, match='amplitude_v'):
        SineDwellPlan(amplitude_v=float('nan'))
    with pytest.raises(InvalidInputError, match='leaves'):
        SineDwellPlan(amplitude_v=6.0)


def test_normalised_response_matches_python_control() -> None:
    """Our ZOH 2nd-order response equals python-control's c2d(zoh) frequency response (independent
    code)."""
    import control

    wn, zeta = 256.0, 0.64
    sysd = control.c2d(control.tf([wn**2], [1, 2 * zeta * wn, wn**2]), DT, method='zoh')
    f = np.array([1.0, 10.0, 50.0, 200.0])
    ref = np.array([complex(sysd(np.exp(2j * np.pi * fk * DT))) for fk in f])
    np.testing.assert_allclose(normalised_response(f, wn=wn, zeta=zeta, dt_s=DT), ref, rtol=1e-9)


def test_sysid_round_trip_recovers_parameters(dwell_bag: Path) -> None:
    """wn, zeta within 0.5 %, significant DC gains within 1 %, x/V3 ~ 0; segments found from
    voltages alone; the voltages are paired with the samples by stamp although their log times are
    late and out of order."""
    r = sysid_run(load_run(dwell_bag, need_volts=True))
    assert r.pairing == 'stamp' and not r.warnings
    assert len(r.segments) == 27 and r.delay_samples == 0
    assert r.natural_frequency_rad_s == pytest.approx(TRUE.natural_frequency_rad_s, rel=5e-3)
    assert r.damping_ratio == pytest.approx(TRUE.damping_ratio, rel=5e-3)
    true_gain = TRUE.dc_gain
    big = np.abs(true_gain) > 0
    np.testing.assert_allclose(r.dc_gain[big], true_gain[big], rtol=1e-2)
    assert abs(r.dc_gain[0, 2]) < 1e-3 * np.max(np.abs(true_gain[0]))
    # the stated uncertainty is consistent with the actual error (within 5 sigma, and not zero)
    assert (
        0 < r.natural_frequency_std
        and abs(r.natural_frequency_rad_s - TRUE.natural_frequency_rad_s)
        < 5 * r.natural_frequency_std + 1e-3
    )
    params = r.plant_parameters()
    np.testing.assert_allclose(
        np.asarray(state_space_model(params).poles()),
        np.asarray(state_space_model(TRUE).poles()),
        rtol=5e-3,
    )


def test_old_format_bag_with_headerless_voltages_still_identifies(tmp_path: Path) -> None:
    """A bag of the earlier contract (Float64MultiArray commands, no stamp) still loads and
    identifies: one command per sample, so they pair by sequence; wn and zeta as for the stamped
    bag."""
    run = load_run(_dwell_bag(tmp_path / 'old', old_volts=True), need_volts=True)
    assert not run.volts_stamped and run.volts.shape == run.pose.shape
    r = sysid_run(run)
    assert r.pairing == 'sequence' and not r.warnings and len(r.segments) == 27
    assert r.natural_frequency_rad_s == pytest.approx(TRUE.natural_frequency_rad_s, rel=5e-3)
    assert r.damping_ratio == pytest.approx(TRUE.damping_ratio, rel=5e-3)
    with pytest.raises(InvalidInputError, match='have no stamp'):
        sysid_run(run, pairing='stamp')


def test_replay_fits_true_model_and_not_nominal(dwell_bag: Path) -> None:
    """Replaying through the true plant fits > 99 % per axis; the nominal plant (15 % off in wn)
    fits worse."""
    run = load_run(dwell_bag, need_volts=True)
    true_fit = replay_run(run, params=TRUE)
    nominal = replay_run(run)
    assert np.all(true_fit.fit_pct > 99.0) and true_fit.delay_samples == 0
    assert np.all(nominal.fit_pct < 90.0)


def test_sysid_without_dwell_segments_is_a_clear_error(tmp_path: Path) -> None:
    """A step run (constant voltages) is not a sine-dwell run: one BagError saying so."""
    p = fac.write_rosbags(tmp_path / 'b', fac.step_run_series(dt_s=1e-3))
    with pytest.raises(BagError, match='no sine-dwell segment'):
        sysid_run(load_run(p, need_volts=True))


def test_cli_sysid_and_replay_json(dwell_bag: Path, tmp_path: Path) -> None:
    """Both commands run as processes, print JSON and write their PNG; a missing topic exits 2 in
    one line."""
    code = 'import sys; from micro_platform_control.cli import main; sys.exit(main())'
    out = subprocess.run(
        [
            sys.executable,
            '-c',
            code,
            'sysid',
            str(dwell_bag),
            '--json',
            '--plot',
            str(tmp_path / 'bode.png'),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    obj = json.loads(out.stdout)
    assert obj['natural_frequency_rad_s'] == pytest.approx(TRUE.natural_frequency_rad_s, rel=5e-3)
    assert (tmp_path / 'bode.png').stat().st_size > 0
    out = subprocess.run(
        [sys.executable, '-c', code, 'replay', str(dwell_bag), '--json'],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0 and set(json.loads(out.stdout)['fit_pct']) == {'x', 'y', 'alpha'}
    series = fac.step_run_series(dt_s=1e-3)
    del series['/platform/fine/voltage_cmd']
    p = fac.write_rosbags(tmp_path / 'novolts', series)
    out = subprocess.run(
        [sys.executable, '-c', code, 'replay', str(p)], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 2 and 'Traceback' not in out.stderr
    assert (
        'missing topic(s) /platform/fine/voltage_cmd' in out.stderr
        and len(out.stderr.splitlines()) == 1
    )


def _strict_loads(text: str) -> object:
    """json.loads that rejects NaN and Infinity (which JSON does not have)."""

    def reject(token: str) -> None:
        raise ValueError(f'non-standard JSON constant {token}')

    return json.loads(text, parse_constant=reject)


def _cut_bag(dwell_bag: Path, tmp_path: Path, fraction: float) -> Path:
    """A copy of the dwell bag's .mcap cut at ``fraction`` of its bytes (a killed recorder)."""
    data = next(dwell_bag.glob('*.mcap')).read_bytes()
    out = tmp_path / f'cut{int(fraction * 100)}'
    out.mkdir()
    (out / 'cut.mcap').write_bytes(data[: int(len(data) * fraction)])
    return out


def test_truncated_dwell_is_refused_in_one_line(dwell_bag: Path, tmp_path: Path) -> None:
    """Cut during the second channel's dwell: sysid and autotune exit 2 with one line naming the
    channels found (V3 never excited) and the cut; no traceback, no 0 +/- nan."""
    cut = _cut_bag(dwell_bag, tmp_path, 0.5)
    code = 'import sys; from micro_platform_control.cli import main; sys.exit(main())'
    for argv in (
        ['sysid', str(cut)],
        ['sysid', str(cut), '--json'],
        ['autotune', str(cut), '--controller', 'hinf', '--out', str(tmp_path / 'g.yaml')],
    ):
        out = subprocess.run(
            [sys.executable, '-c', code, *argv], capture_output=True, text=True, timeout=300
        )
        errors = [line for line in out.stderr.splitlines() if 'error' in line]
        assert out.returncode == 2 and 'Traceback' not in out.stderr, out.stderr
        assert (
            len(errors) == 1 and 'V3 at 0 frequencies' in errors[0] and 'cut short' in errors[0]
        ), errors
        assert out.stdout == ''
    assert not (tmp_path / 'g.yaml').exists()


def test_cut_short_run_pairs_the_common_prefix(tmp_path: Path) -> None:
    """An older (header-less) cut-short run with 3 more voltage commands than pose samples (nothing
    lost in between) is paired by sequence over the common prefix, with a warning, and identifies
    the same plant; with a message lost in the middle it is not (log-time fallback)."""
    from dataclasses import replace

    run = load_run(_dwell_bag(tmp_path / 'old', old_volts=True), need_volts=True)
    n = run.pose_t_s.size - 3
    cut = replace(run, pose_t_s=run.pose_t_s[:n], pose=run.pose[:n], truncated=True)
    r = sysid_run(cut)
    assert r.pairing == 'sequence' and any('common prefix' in w for w in r.warnings)
    assert r.natural_frequency_rad_s == pytest.approx(TRUE.natural_frequency_rad_s, rel=5e-3)
    assert r.damping_ratio == pytest.approx(TRUE.damping_ratio, rel=5e-3)
    lossy = replace(cut, dropped_messages=1)
    assert sysid_run(lossy).pairing == 'log_time'


def test_sysid_json_is_strict(dwell_bag: Path) -> None:
    """as_dict turns a standard error that could not be computed into null; the CLI helper refuses
    NaN."""
    from micro_platform_control.cli._json import strict_json

    r = sysid_run(load_run(dwell_bag, need_volts=True))
    r.damping_ratio_std = float('nan')
    r.dc_gain_std[0, 2] = float('inf')
    obj = _strict_loads(strict_json(r.as_dict()))
    assert obj['damping_ratio_std'] is None and obj['dc_gain_std'][0][2] is None
    assert _strict_loads(
        strict_json({'a': np.float64('nan'), 'b': [np.inf, 1.5], 'c': np.arange(2)})
    ) == {'a': None, 'b': [None, 1.5], 'c': [0, 1]}


def test_replay_max_delay_is_validated(
    dwell_bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--max-delay beyond 0..1000 is an argument error (exit 2, no MemoryError); the function
    refuses a delay as long as the recording."""
    from micro_platform_control.cli import main

    for value in ('1000000000000', '-1', '2.5'):
        with pytest.raises(SystemExit) as exc:
            main(['replay', str(dwell_bag), '--max-delay', value])
        assert exc.value.code == 2 and '--max-delay' in capsys.readouterr().err
    run = load_run(dwell_bag, need_volts=True)
    with pytest.raises(InvalidInputError, match='max_delay_samples must be in 0..'):
        replay_run(run, max_delay_samples=run.pose_t_s.size)
