"""``micro-platform table2`` and ``synth``: JSON exactly as SPEC section 5, stable loops, plots,
errors."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from micro_platform_control.cli import main
from micro_platform_control.control.table2 import PAPER_TABLE2, schedule_steps, table2
from micro_platform_control.experiments import paper_steps
from micro_platform_control.metrics import paper_index

# SPEC section 5's row, extended by the computation delay the row was run with and its disk margin
# at that delay
ROW_KEYS = {
    'controller',
    'source',
    'variant',
    'overshoot_pct',
    'settling_time_s',
    'index',
    'stable',
    'order',
    'delay_samples',
    'disk_margin',
}


@pytest.fixture(scope='module')
def table_json():
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(['table2', '--json'])
    assert status == 0
    return json.loads(buf.getvalue())


def test_table2_json_format(table_json):
    """One object with assumptions and rows; every row has exactly the SPEC keys."""
    assert set(table_json) == {'assumptions', 'rows'}
    a = table_json['assumptions']
    assert a['steps'] == 'single-axis' and a['band'] == 0.02 and a['loop_rate_hz'] == 10000.0
    for key in (
        'discretisation',
        'derivative_filter_n',
        'tau_c_s',
        'hinf_gamma_factor',
        'tracking_time_s',
    ):
        assert key in a
    for row in table_json['rows']:
        assert set(row) == ROW_KEYS
        # the paper's three laws, the two laws of issue 7 and the physical limit rows
        assert row['controller'] in ('pid', 'h2', 'hinf', 'fast', 'robust', 'limit') and row[
            'source'
        ] in ('paper', 'ours')
        assert len(row['overshoot_pct']) == 3 and len(row['settling_time_s']) == 3


def test_table2_paper_rows_are_table_ii(table_json):
    """The paper rows are Table II as printed, and its Index follows from its own numbers (to print
    precision)."""
    paper = [r for r in table_json['rows'] if r['source'] == 'paper']
    assert [r['controller'] for r in paper] == ['pid', 'h2', 'hinf']
    for row in paper:
        assert row['overshoot_pct'] == PAPER_TABLE2[row['controller']]['overshoot_pct']
        # settling times are printed to 1 ms: +/-0.5 ms on each of 3 gives 3 * 0.0005 / 0.02 / 6 =
        # 0.0125 on the Index (overshoots, printed to 0.001 %, add < 1e-4); the paper's H2 Index is
        # off by 0.0124
        bound = 3 * 0.0005 / 0.02 / 6 + 1e-4
        assert paper_index(row['overshoot_pct'], row['settling_time_s']) == pytest.approx(
            row['index'], abs=bound
        )


def test_table2_ours_stable_with_orders(table_json):
    """Every law of ours is stable at the stated rate; h2/hinf rows of Table II are 4th order per
    axis."""
    ours = {
        r['variant'].split(':')[0]: r
        for r in table_json['rows']
        if r['source'] == 'ours' and r['controller'] != 'limit'
    }
    assert {'pid', 'h2', 'hinf', 'fast', 'robust'} <= set(ours)
    for row in ours.values():
        assert row['stable'] is True
        assert all(v is not None for v in row['settling_time_s'])
        assert row['index'] == pytest.approx(
            paper_index(row['overshoot_pct'], row['settling_time_s'])
        )
    assert ours['h2']['order'] == 4 and ours['hinf']['order'] == 4
    assert ours['hinf_mimo']['order'] == 12


def test_metrics_follow_from_the_closed_loop():
    """H-infinity settles faster than H2 (its slow closed-loop pole is faster) and PID overshoots
    most."""
    table, runs = table2(names=['pid', 'h2', 'hinf'])
    ours = {r['variant'].split(':')[0]: r for r in table['rows'] if r['source'] == 'ours'}
    assert max(ours['hinf']['settling_time_s']) < min(ours['h2']['settling_time_s'])
    assert min(ours['pid']['overshoot_pct']) > max(ours['hinf']['overshoot_pct'])
    # the settled value is the target (integral action): steady-state error below 0.1 % of the step
    for run in runs.values():
        for m in run.metrics.values():
            assert abs(m.steady_state_error) < 1e-3 * abs(m.step_size)


def test_simultaneous_steps_and_unstable_rate():
    """--simultaneous gives one step per axis at the same time; at 1 kHz the paper's PID is
    reported unstable."""
    steps = schedule_steps(paper_steps(simultaneous=True))
    assert [s[0] for s in steps] == [0, 1, 2] and len({s[1] for s in steps}) == 1
    table, _ = table2(loop_rate_hz=1000.0, names=['pid'], simultaneous=True)
    row = [r for r in table['rows'] if r['source'] == 'ours'][0]
    assert row['stable'] is False
    assert table['assumptions']['steps'] == 'simultaneous'


def test_synth_json(capsys):
    """synth --json has the SPEC keys; gamma for hinf, H2 norm for h2, poles as [re, im] in the
    left half plane."""
    for name, key in (('hinf', 'gamma'), ('h2', 'h2_norm')):
        assert main(['synth', '--controller', name, '--json']) == 0
        rep = json.loads(capsys.readouterr().out)
        for k in (
            'controller',
            'order',
            'gamma',
            'h2_norm',
            'closed_loop_poles',
            'margins',
            'loop_rate_hz',
        ):
            assert k in rep
        assert rep['order'] == 4 and rep[key] > 0
        poles = np.array(rep['closed_loop_poles'])
        assert poles.shape[1] == 2 and np.all(poles[:, 0] < 0)
        assert rep['margins']['phase_margin_deg'] > 30


def test_synth_of_a_law_designed_for_its_loop_rate(capsys):
    """synth builds a law whose design needs the loop rate (the 1 kHz robust law: its feedback of
    six states per axis, stable with the one sample it is designed for)."""
    assert main(['synth', '--controller', 'robust', '--loop-rate-hz', '1000', '--json']) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep['order'] == 6 and rep['loop_rate_hz'] == 1000.0
    assert np.all(np.array(rep['closed_loop_poles'])[:, 0] < 0)


def test_cli_errors_and_plots(tmp_path, capsys):
    """Bad options exit non-zero with one line; --plots writes the three PNG figures."""
    with pytest.raises(SystemExit) as exc:
        main(['synth', '--controller', 'lqg'])
    assert exc.value.code != 0
    with pytest.raises(SystemExit):
        main(['table2', '--loop-rate-hz', 'nan'])
    capsys.readouterr()
    assert main(['table2', '--controllers', 'pid', 'hinf', '--plots', str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert 'assumptions' in out and 'Table II' in out
    for name in ('weights.png', 'controllers_bode.png', 'step_responses.png'):
        assert (tmp_path / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
