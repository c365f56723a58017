"""Command-line values are checked before anything starts: one line naming the option and the
value, exit 2."""

from __future__ import annotations

import pytest

from micro_platform_control.cli import main


@pytest.mark.parametrize(
    'argv, words',
    [
        (
            ['synth', '--controller', 'hinf', '--loop-rate-hz', 'nan'],
            '--loop-rate-hz: must be a finite number > 0',
        ),
        (['table2', '--band', '0'], '--band: must be a finite number > 0'),
        (
            ['autotune', 'B', '--controller', 'hinf', '--out', 'g.yaml', '--loop-rate-hz', '-5'],
            'must be a finite number > 0',
        ),
    ],
)
def test_bad_values_refused_before_anything_runs(
    argv: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """argparse exits 2 with the option named; nothing is read or computed (the bag 'B' does not
    exist)."""
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert words in err and 'Traceback' not in err
