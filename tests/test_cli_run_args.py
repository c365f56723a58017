"""``micro-platform run`` rejects bad arguments before it starts any process."""

from __future__ import annotations

from pathlib import Path

import pytest

from micro_platform_control.cli import main


@pytest.mark.parametrize(
    'argv, message',
    [
        (
            ['--gains-file', '/nonexistent/gains.yaml'],
            '--gains-file /nonexistent/gains.yaml: no such file',
        ),
        (['--design', 'tau_c_s'], "--design 'tau_c_s': expected KEY=VALUE"),
        (['--design', 'rho=1'], "--design rho=1: unknown design option 'rho'; allowed: tau_c_s, "),
        (['--rate-hz', '0'], '--rate-hz must be in (0, 20000]'),
        (['--rate-hz', 'nan'], '--rate-hz must be in (0, 20000], got nan'),
        (['--seed', '-1'], '--seed must be in 0..4294967295, got -1'),
        (['--timeout-s', 'nan'], '--timeout-s must be a finite number > 0, got nan'),
        (['--timeout-s', '0'], '--timeout-s must be a finite number > 0, got 0.0'),
        (
            ['--hardware', 'emulator', '--timeout-s', 'inf'],
            '--timeout-s must be a finite number > 0, got inf',
        ),
        (
            ['--hardware', 'udp://127.0.0.1:47000', '--clock', 'lockstep'],
            '--clock lockstep with --hardware needs the device emulator (--hardware emulator)',
        ),
    ],
)
def test_bad_run_arguments_fail_with_one_line(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(['run', '--out', str(tmp_path / 'bag'), *argv])
    err = capsys.readouterr().err
    assert status == 2
    assert message in err and err.count('\n') == 1, err
    assert not (tmp_path / 'bag').exists()


def test_the_default_wall_timeout_grows_with_the_schedule() -> None:
    """No --timeout-s: 600 s for the paper's steps (0.46 s simulated), and 60 wall seconds per
    simulated second for a 50-move schedule (its duration from the move schedule itself); a given
    value is kept."""
    import argparse

    from micro_platform_control.cli.run import _wall_timeout_s
    from micro_platform_control.dual_stage_sim import move_schedule

    def ns(**kw: object) -> argparse.Namespace:
        base = {'timeout_s': None, 'moves': None, 'experiment': 'steps', 'experiment_file': None}
        return argparse.Namespace(**{'seed': 0, **base, **kw})

    assert _wall_timeout_s(ns()) == 600.0
    fifty = _wall_timeout_s(ns(experiment='moves', moves=50))
    assert fifty == 60.0 * move_schedule(50, seed=0).duration_s and fifty > 3600.0
    assert _wall_timeout_s(ns(timeout_s=12.5)) == 12.5
