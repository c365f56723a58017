"""A child process stops when the project's launcher dies, however it dies (no rclpy here: the
device emulator uses it too).

The launcher (``micro_platform_bringup.graph.Graph``, ``micro_platform_hw.emulator_process``)
puts its own pid in each child's environment (:data:`LAUNCHER_PID_ENV`). The child calls
:func:`follow_launcher` first thing: the kernel then sends it SIGINT when the launcher exits
(Linux ``PR_SET_PDEATHSIG``; the signal is tied to the launcher's thread that started the child,
the main thread here), and the child shuts down in order (the bridge to its safe voltage, the
recorder closing its bag, the emulator closing its port). A child whose launcher is already gone
does not start.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from typing import MutableMapping

__all__ = ['LAUNCHER_PID_ENV', 'follow_launcher']

#: Set by the project's launcher (graph.Graph) in every child's environment: its own pid.
LAUNCHER_PID_ENV = 'MICRO_PLATFORM_LAUNCHER_PID'
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def follow_launcher(environ: MutableMapping[str, str] | None = None) -> str:
    """Ask the kernel for SIGINT when the launcher dies (module docstring).

    Returns
    -------
    str
        '' when there is nothing to do or it is arranged; else why this process must not start
        (the launcher it was started by is gone already).
    """
    env = os.environ if environ is None else environ
    text = env.pop(LAUNCHER_PID_ENV, '')  # not inherited by this node's own children
    if not text or not sys.platform.startswith('linux'):
        return ''
    gone = f'the launcher (pid {text}) is gone: not starting'
    if os.getppid() != int(text):
        return gone
    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGINT), 0, 0, 0)
    if os.getppid() != int(text):  # it died before the request took effect: no signal will come
        return gone
    return ''
