"""Nodes started by the project's launcher do not outlive it: a launcher killed with SIGKILL (no
chance to stop them) leaves no node running, and a node whose launcher is already gone does not
start (launcher_lifetime.follow_launcher); the device emulator started by emulator_process
likewise."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from graph_helpers import Probe, test_domain_id
from micro_platform_control.launcher_lifetime import LAUNCHER_PID_ENV, follow_launcher

_LAUNCHER = """
import sys, time
from pathlib import Path
from micro_platform_bringup.graph import Graph, NodeSpec
spec = NodeSpec('kinematics', 'micro_platform_control.nodes.kinematics', {})
graph = Graph([spec], domain_id=int(sys.argv[1]), log_dir=Path(sys.argv[2]))
graph.start()
print(graph.procs['kinematics'].pid, flush=True)
time.sleep(600)  # killed by the test
"""


@pytest.mark.graph
@pytest.mark.skipif(not hasattr(os, 'pidfd_open'), reason='PR_SET_PDEATHSIG and pidfd are Linux')
def test_a_killed_launcher_leaves_no_node_running(tmp_path: Path) -> None:
    domain, lock = test_domain_id()
    launcher = subprocess.Popen(
        [sys.executable, '-c', _LAUNCHER, str(domain), str(tmp_path)],
        stdout=subprocess.PIPE,
        text=True,
    )
    node_fd = -1
    try:
        assert launcher.stdout is not None
        node_pid = int(launcher.stdout.readline())
        node_fd = os.pidfd_open(node_pid)
        with Probe(domain) as probe:  # the node is up: its pose publisher is in the graph
            assert probe.endpoint_nodes('pose', timeout_s=60.0) == [('/platform', 'kinematics')]
        launcher.send_signal(signal.SIGKILL)
        launcher.wait(timeout=10.0)
        ready, _, _ = select.select([node_fd], [], [], 30.0)  # readable once the node exited
        assert ready, f'node pid {node_pid} outlived its launcher by 30 s'
        log = (tmp_path / 'kinematics.log').read_text()
        assert 'Traceback' not in log, log
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        if node_fd >= 0:
            if not select.select([node_fd], [], [], 0)[0]:  # still running: the test failed
                signal.pidfd_send_signal(node_fd, signal.SIGKILL)
            os.close(node_fd)
        lock.close()


def test_follow_launcher_refuses_to_start_when_the_launcher_is_gone() -> None:
    """A recorded launcher pid that is not this process's parent: it died before the node started
    (checked before any request to the kernel, so this test process is left as it was)."""
    other = os.getppid() + 1 if os.getppid() + 1 != os.getpid() else os.getppid() + 2
    reason = follow_launcher({LAUNCHER_PID_ENV: str(other)})
    if sys.platform.startswith('linux'):
        assert reason == f'the launcher (pid {other}) is gone: not starting'
    else:
        assert reason == ''
    assert follow_launcher({}) == ''  # not started by the launcher (ros2 run, ros2 launch)


_EMULATOR_LAUNCHER = """
import time
from micro_platform_hw.emulator_process import start_emulator
emu = start_emulator(max_run_s=600)
print(emu.proc.pid, flush=True)
time.sleep(600)  # killed by the test
"""


@pytest.mark.skipif(not hasattr(os, 'pidfd_open'), reason='PR_SET_PDEATHSIG and pidfd are Linux')
def test_a_killed_launcher_leaves_no_device_emulator_running() -> None:
    """The emulator started by ``emulator_process`` (``micro-platform run --hardware emulator``,
    the HIL runs) stops with the process that started it: without it, it served its port for its
    whole ``--max-run-s`` (600 s here) after a ``micro-platform run`` was killed."""
    launcher = subprocess.Popen(
        [sys.executable, '-c', _EMULATOR_LAUNCHER], stdout=subprocess.PIPE, text=True
    )
    emu_fd = -1
    try:
        assert launcher.stdout is not None
        emu_pid = int(launcher.stdout.readline())  # printed once the emulator is READY
        emu_fd = os.pidfd_open(emu_pid)
        launcher.send_signal(signal.SIGKILL)
        launcher.wait(timeout=10.0)
        ready, _, _ = select.select([emu_fd], [], [], 30.0)  # readable once it exited
        assert ready, f'device emulator pid {emu_pid} outlived its launcher by 30 s'
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        if emu_fd >= 0:
            if not select.select([emu_fd], [], [], 0)[0]:  # still running: the test failed
                signal.pidfd_send_signal(emu_fd, signal.SIGKILL)
            os.close(emu_fd)
