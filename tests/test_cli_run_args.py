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
