"""Shared test configuration: tests import the project's source tree (not a stale install)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# One BLAS thread per test process (and its children): the project's matrices are small, and on the
# shared 2-core machine competing BLAS threads made a 9x9 matrix exponential 200x slower and a
# margin test time out (docs/benchmarks.md). Effective only before numpy is first imported, which
# is why it is here.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

ROOT = Path(__file__).resolve().parents[1]
SRC_PACKAGES = [
    ROOT / 'src' / name
    for name in (
        'micro_platform_control',
        'micro_platform_sim',
        'micro_platform_hw',
        'micro_platform_bringup',
    )
]
for path in reversed(SRC_PACKAGES):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))
# child processes started by tests see the same source tree
os.environ['PYTHONPATH'] = os.pathsep.join(
    [str(p) for p in SRC_PACKAGES] + [os.environ.get('PYTHONPATH', '')]
)

#: Tests in the slow tier (``-m slow``; the fast tier is ``-m "not graph and not slow"``, README).
#: Measured with ``pytest tests -m "not graph and not slow" --durations=40``: everything that took
#: more than ~1.5 s on an idle 2-core machine (syntheses over plant grids, link runs with the
#: emulator, CLI subprocesses that synthesise, rendering of large figures). Listed here rather than
#: as decorators so the files other work is changing stay untouched; a test id or a module path
#: (all of its tests) per entry.
SLOW_TESTS = (
    'tests/test_control_beyond.py',
    'tests/test_control_table2.py',
    'tests/test_autotune.py::test_autotune_recovers_nominal_performance_on_a_grid_plant',
    'tests/test_analysis_sysid.py',
    'tests/test_hw_link.py',
    'tests/test_hw_property.py::test_device_never_sees_unsafe_voltage',
    'tests/test_control_mixsyn.py::test_per_axis_controllers_are_fourth_order_and_mimo_twelfth',
    'tests/test_packaging.py::test_core_modules_do_not_import_rclpy',
    'tests/test_packaging.py::test_installed_command_line_runs',
    'tests/test_simulation.py::test_hysteresis_opens_a_loop_and_is_absent_when_off',
    'tests/test_analysis_steps.py::test_cli_analyze_text_plots_and_truncated',
    'tests/test_analysis_moves.py::test_analyze_plots_the_moves',
    # the emulator as a real process over UDP with wall-clock watchdogs (2..5 s each on an idle
    # machine); the device-side checks in process stay in the fast tier
    'tests/test_hw_security.py::test_spoofed_set_from_a_second_socket_is_rejected',
    'tests/test_hw_security.py::test_replayed_frame_is_rejected',
    'tests/test_hw_security.py::test_forged_config_and_clear_fault_are_rejected',
    'tests/test_hw_security.py::test_wrong_key_fails_the_handshake_with_a_clear_message',
    'tests/test_hw_security.py::test_device_restart_detected_and_reconfigured_on_reset',
)


#: Re-runs of a failed multi-process (``graph``) test. These tests depend on DDS discovery and on
#: wall-clock scheduling of several processes on a 2-core machine; failures seen on fresh clones
#: under load (an early listener's schedule not delivered in 10 s, a recorder stopped with messages
#: still in its reader cache, a wall-clock Index 1.2x the prediction, an action's feedback not seen
#: in 20 s) are listed in docs/testing.md. Every re-run shows in pytest's summary ("rerun"); unit
#: tests get none: they must pass the first time.
GRAPH_RERUNS = 2


def pytest_collection_modifyitems(config, items):  # noqa: ANN001, ARG001 (pytest hook signature)
    """Mark the tests of :data:`SLOW_TESTS` ``slow``; give ``graph`` tests :data:`GRAPH_RERUNS`
    re-runs."""
    import pytest

    for item in items:
        if any(
            item.nodeid == entry or item.nodeid.startswith((entry + '::', entry + '['))
            for entry in SLOW_TESTS
        ):
            item.add_marker(pytest.mark.slow)
        if (
            item.get_closest_marker('graph') is not None
            and item.get_closest_marker('flaky') is None
        ):
            item.add_marker(pytest.mark.flaky(reruns=GRAPH_RERUNS))
