"""Start ``device_emulator`` as a separate process and wait for its READY line (tests, benches,
runs).

Bounded everywhere: the READY wait has a timeout, the emulator gets ``--max-run-s``, and
:meth:`stop` sends SIGTERM, waits, then kills.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from micro_platform_control.errors import HardwareError
from micro_platform_control.launcher_lifetime import LAUNCHER_PID_ENV
from micro_platform_hw.link_crypto import write_new_key

__all__ = ['EmulatorProcess', 'start_emulator']


@dataclass
class EmulatorProcess:
    """A running emulator: ``address`` for the bridge's ``device_address``, ``key_file`` for its
    ``link_key_file``; ``stop()`` returns its stats."""

    proc: subprocess.Popen
    address: str
    stats_path: Path
    key_file: str
    _tmp: tempfile.TemporaryDirectory = field(repr=False)

    def stop(self, *, timeout_s: float = 5.0) -> dict:
        """SIGTERM, wait (then SIGKILL), return the stats JSON (empty dict if none was written)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        try:
            stats = json.loads(self.stats_path.read_text(encoding='utf-8'))
        except (OSError, ValueError):
            stats = {}
        self._tmp.cleanup()
        return stats

    def __enter__(self) -> 'EmulatorProcess':
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_emulator(
    *args: str,
    transport: str = 'udp',
    max_run_s: float = 120.0,
    ready_timeout_s: float = 60.0,
    key_file: str | None = None,
) -> EmulatorProcess:
    """Launch ``python -m micro_platform_hw.device_emulator --transport T ARGS`` and wait for
    READY (at most ``ready_timeout_s``: its imports alone took 3.7 s of wall time at a load
    average of 6 on a 2-core machine, and 20 s was once too short at 25).

    Without ``key_file`` a fresh link key is written (mode 0600) into the emulator's temporary
    directory and removed with it.
    """
    tmp = tempfile.TemporaryDirectory(prefix='hw_emu_')
    stats = Path(tmp.name) / 'stats.json'
    if key_file is None:
        key_file = str(Path(tmp.name) / 'link.key')
        write_new_key(key_file)
    cmd = [
        sys.executable,
        '-m',
        'micro_platform_hw.device_emulator',
        '--transport',
        transport,
        '--max-run-s',
        str(max_run_s),
        '--stats-out',
        str(stats),
        '--key-file',
        key_file,
        *args,
    ]
    # the emulator stops (SIGINT) when this process dies, however it dies: it must not serve a
    # bridge nobody supervises
    env = {**os.environ, LAUNCHER_PID_ENV: str(os.getpid())}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=None, env=env)
    assert proc.stdout is not None
    deadline = time.monotonic() + ready_timeout_s
    line = b''
    while time.monotonic() < deadline and not line.endswith(b'\n'):
        ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            break
        chunk = os.read(proc.stdout.fileno(), 1)
        if not chunk:
            break
        line += chunk
    words = line.decode(errors='replace').split()
    if len(words) < 3 or words[0] != 'READY':
        proc.kill()
        proc.wait(timeout=5)
        tmp.cleanup()
        raise HardwareError(
            f'device_emulator did not become ready within {ready_timeout_s} s (got {line!r})'
        )
    address = f'udp://{words[2]}:{words[3]}' if words[1] == 'udp' else f'serial://{words[2]}'
    return EmulatorProcess(proc, address, stats, key_file, tmp)
