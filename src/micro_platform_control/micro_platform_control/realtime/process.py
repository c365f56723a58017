"""The inner loop in its own process: the device I/O and the hot path away from ROS and its
interpreter lock.

Why a process and not a thread: CPython runs one thread at a time. A ROS node's executor thread
runs Python all the time (timers, subscriptions, publishing); if the OS preempts it while it holds
the interpreter lock, a SCHED_FIFO loop thread in the same process waits for the lock. Measured on
the project machine (load 9-11): a loop thread beside a thread that merely polled every 2 ms lost
45 consecutive samples once; alone it held 0 misses and 50-220 us of period jitter p99
(docs/benchmarks.md). A child process has its own interpreter.

:class:`LoopProcess` starts a child process.

It is started as ``python -m micro_platform_control.realtime.process FD`` (a fresh interpreter; not
``multiprocessing``, whose start methods either fork a process with DDS threads or re-import the
parent's main module), gets its work through the pipe ``FD`` and

1. builds the device from ``device_factory`` (``'module:function'`` plus keyword arguments; the
   function returns an object with ``read() -> scales | None``, ``write(volts)`` and ``close()``,
   and may have ``start()``, ``park() -> bool`` and ``notes`` (lines for the parent, e.g. the
   measured link round trip)), e.g. :func:`simulated_device` or the hardware bridge's link;
2. builds the :class:`~.inner_loop.InnerLoop` around a
   :class:`~micro_platform_control.control.runtime.RuntimeController` of the given laws (pickled
   :class:`~micro_platform_control.control.runtime.DiscreteLaw` objects: the laws the
   fine_controller designed, handed over as they are);
3. runs :func:`~.inner_loop.run_periodic` with the optional :class:`~.timing.RealtimeSettings`, and
   per sample reads pending commands from a pipe (``conn.poll()``, no blocking), then writes the
   sample into a shared-memory ring (time, scales, pose, volts, reference, lateness).

The parent sends ``set_reference``, ``switch``, ``reset_fault``, ``schedule`` and ``stop``; it
drains the ring for telemetry; the child counts misses in the ring's header, the parent computes
the period jitter from the sample times (the child computes no percentiles). Events (the fault
text, the settings' notes, an error) come back through the pipe.
"""

from __future__ import annotations

import importlib
import inspect
import os
import socket
import subprocess
import sys
import time
import traceback
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from micro_platform_control.control.runtime import DiscreteLaw
from micro_platform_control.errors import ControllerError, InvalidInputError
from micro_platform_control.realtime.timing import RealtimeSettings, TimingStats

__all__ = ['SharedRing', 'LoopProcess', 'simulated_device']

#: Floats per sample in the ring: scales (3), pose (3), volts (3), reference (3).
_FIELDS = 12
#: Header (int64): samples written, deadline misses, skipped samples, largest lateness (ns).
_HEADER = 4


class SharedRing:
    """Telemetry ring in shared memory: header ``[n, misses, skipped, max_late_ns]`` (int64),
    stamps (int64), samples (float64 x 12). One producer (the loop) and one consumer."""

    def __init__(self, capacity: int, *, name: str | None = None) -> None:
        self.capacity = int(capacity)
        off = 8 * _HEADER
        size = off + 8 * self.capacity + 8 * _FIELDS * self.capacity
        if name is None:
            self.shm = shared_memory.SharedMemory(create=True, size=size)
            self.owner = True
        else:
            self.shm = shared_memory.SharedMemory(name=name)
            self.owner = False
            # attaching registers the segment with this process's resource tracker, which would
            # unlink it when this (child) process exits; the creator owns it
            from multiprocessing import resource_tracker

            resource_tracker.unregister(self.shm._name, 'shared_memory')  # type: ignore[attr-defined]
        buf = self.shm.buf
        self.header = np.ndarray((_HEADER,), dtype=np.int64, buffer=buf, offset=0)
        self.stamp_ns = np.ndarray((self.capacity,), dtype=np.int64, buffer=buf, offset=off)
        self.data = np.ndarray(
            (self.capacity, _FIELDS), dtype=np.float64, buffer=buf, offset=off + 8 * self.capacity
        )
        if self.owner:
            self.header[:] = 0
        self._read = 0
        self.dropped = 0

    def put(self, stamp_ns: int, row: NDArray[np.float64]) -> None:
        """Write one sample, then publish it by advancing the count (producer)."""
        n = int(self.header[0])
        i = n % self.capacity
        self.stamp_ns[i] = stamp_ns
        self.data[i] = row
        self.header[0] = n + 1

    def drain(self) -> dict[str, NDArray]:
        """Every sample since the last drain (copies, oldest first); older than the capacity:
        dropped."""
        end = int(self.header[0])
        start = self._read
        if end - start > self.capacity:
            self.dropped += end - start - self.capacity
            start = end - self.capacity
        idx = np.arange(start, end) % self.capacity
        self._read = end
        data = self.data[idx]
        return {
            'stamp_ns': self.stamp_ns[idx].copy(),
            'scales': data[:, 0:3],
            'pose': data[:, 3:6],
            'volts': data[:, 6:9],
            'reference': data[:, 9:12],
        }

    def timing(self, late_ns: int, skipped: int) -> None:
        """Count one sample's lateness (producer, after the sample)."""
        if late_ns > 0:
            self.header[1] += 1 + skipped
            self.header[2] += skipped
            if late_ns > self.header[3]:
                self.header[3] = late_ns

    def close(self) -> None:
        """Detach (and free, for the creator)."""
        # the numpy views hold exports of the buffer: drop them before closing the mapping
        self.header = self.stamp_ns = self.data = None
        self.shm.close()
        if self.owner:
            self.shm.unlink()


def _load(factory: str):
    module, _, func = factory.partition(':')
    if not module or not func:
        raise InvalidInputError(f"device_factory must be 'module:function', got {factory!r}")
    return getattr(importlib.import_module(module), func)


def simulated_device(
    *,
    rate_hz: float,
    loop_start_ns: int,
    params: Any = None,
    voltage_bias: float = 5.0,
    nonideal: Any = None,
):
    """Factory for :class:`~.sim_io.SimulatedDevice` on the monotonic clock, its ticks half a
    period before the loop's samples (``loop_start_ns - T/2 + j T``)."""
    from micro_platform_control.plant import PlantParameters
    from micro_platform_control.realtime.sim_io import SimulatedDevice
    from micro_platform_control.realtime.timing import MonotonicClock
    from micro_platform_control.simulation import PlantSimulator

    from micro_platform_control.simulation import NonIdealities

    sim = PlantSimulator(
        dt_s=1.0 / rate_hz,
        params=params if params is not None else PlantParameters(),
        voltage_bias=voltage_bias,
        nonideal=nonideal if nonideal is not None else NonIdealities(),
    )
    period_ns = int(round(1e9 / rate_hz))
    device = SimulatedDevice(sim, MonotonicClock(), start_ns=loop_start_ns - period_ns // 2)
    device.close = lambda: None  # type: ignore[attr-defined]
    return device


def _child(
    conn, ring_name: str, capacity: int, spec: dict[str, Any]
) -> None:  # pragma: no cover - child process
    """The child's work (module docstring); ``conn`` is its end of the command pipe."""
    from micro_platform_control.control.runtime import RuntimeController
    from micro_platform_control.realtime.inner_loop import InnerLoop, run_periodic
    from micro_platform_control.realtime.timing import MonotonicClock, apply_realtime_settings

    ring = SharedRing(capacity, name=ring_name)
    device = None
    try:
        controller = RuntimeController(
            spec['laws'],
            active=spec['active'],
            voltage_bias=spec['voltage_bias'],
            voltage_min=spec['voltage_min'],
            voltage_max=spec['voltage_max'],
        )
        loop = InnerLoop(
            controller,
            reference=spec['reference'],
            safe_voltage=spec['safe_voltage'],
            slew_v_per_s=spec['slew_v_per_s'],
            limits=spec['limits'],
        )
        clock = MonotonicClock()
        factory = _load(spec['device_factory'])
        kwargs = dict(spec['device_kwargs'])
        t0 = clock.now_ns() + int(round(spec['start_delay_s'] * 1e9))
        if 'loop_start_ns' in inspect.signature(factory).parameters:
            kwargs['loop_start_ns'] = t0
        device = factory(**kwargs)
        notes = apply_realtime_settings(
            spec['settings']
        )  # before start: a device may measure its link there
        if hasattr(device, 'start'):
            device.start()
        if spec['align_to_device_grid'] and hasattr(device, 'aligned_start_ns'):
            t0 = int(device.aligned_start_ns(t0))  # a device on its own sample grid
        notes += list(getattr(device, 'notes', []))
        if clock.now_ns() > t0 - int(round(0.5e9 / spec['rate_hz'])):
            raise InvalidInputError(
                f"start_delay_s = {spec['start_delay_s']:g} s is shorter than the device start"
            )
        conn.send(('ready', {'notes': notes, 'start_ns': t0}))
        row = np.zeros(_FIELDS)
        state = {
            'stop': False,
            'read_ns': 0,
            'fault_sent': False,
            'refused': 0,
            'refused_report_ns': -(10**18),
        }
        scales_buf = np.full(3, np.nan)

        def handle_commands() -> None:
            while conn.poll():
                kind, arg = conn.recv()
                try:
                    if kind == 'ref':
                        loop.set_reference(arg)
                    elif kind == 'switch':
                        loop.request_switch(arg)
                    elif kind == 'schedule':
                        loop.schedule_references(arg)
                    elif kind == 'reset':
                        loop.reset_fault()
                        state['fault_sent'] = False
                    elif kind == 'stop':
                        state['stop'] = True
                except (InvalidInputError, ControllerError) as exc:
                    # at most one report per second: a flood of refused commands must not fill the
                    # pipe (a full pipe would block this loop in send)
                    state['refused'] += 1
                    now_ns = clock.now_ns()
                    if now_ns - state['refused_report_ns'] >= 1_000_000_000:
                        conn.send(
                            (
                                'rejected',
                                f'{kind}: {exc} '
                                f'({state["refused"]} refused since the last report)',
                            )
                        )
                        state['refused'], state['refused_report_ns'] = 0, now_ns

        def read():
            handle_commands()
            state['read_ns'] = clock.now_ns()
            scales = device.read()
            if scales is None:
                scales_buf.fill(np.nan)
            else:
                scales_buf[:] = scales
            return scales

        def write(volts):
            device.write(volts)
            row[0:3] = scales_buf
            row[3:6] = loop.pose
            row[6:9] = volts
            row[9:12] = loop.reference
            ring.put(state['read_ns'], row)
            if loop.fault is not None and not state['fault_sent']:
                state['fault_sent'] = True
                conn.send(('fault', loop.fault))

        stats = TimingStats(int(round(1e9 / spec['rate_hz'])), capacity=16)
        run_periodic(
            loop,
            period_s=1.0 / spec['rate_hz'],
            read=read,
            write=write,
            should_stop=lambda: bool(state['stop']),
            clock=clock,
            stats=stats,
            start_ns=t0,
            on_timing=ring.timing,
        )
        parked = device.park() if hasattr(device, 'park') else None
        conn.send(
            (
                'stopped',
                {
                    'stats': stats.as_dict(),
                    'parked': parked,
                    'fault': loop.fault,
                    'active': controller.active,
                    'bad_scales': loop.bad_scales,
                    'device': device.status() if hasattr(device, 'status') else None,
                },
            )
        )
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which decides
        try:
            conn.send(('error', f'{exc!r}\n{traceback.format_exc()}'))
        except (BrokenPipeError, OSError):
            pass
    finally:
        if device is not None and hasattr(device, 'close'):
            device.close()
        ring.close()


class LoopProcess:
    """The inner loop in a child process (module docstring).

    Parameters
    ----------
    laws : mapping of str to DiscreteLaw, keyword-only
    active : str, keyword-only
    rate_hz : float, keyword-only
    device_factory : str, keyword-only
        ``'module:function'``; called in the child with ``device_kwargs``.
    device_kwargs : mapping, keyword-only reference, safe_voltage, slew_v_per_s, limits,
    voltage_bias, voltage_min, voltage_max : keyword-only
        As for :class:`~.inner_loop.InnerLoop` and the runtime controller.
    settings : RealtimeSettings, optional, keyword-only
    start_delay_s : float, keyword-only
        The first sample runs this long after the child has built the laws (before the device is
        opened); a factory with a ``loop_start_ns`` parameter gets that time (CLOCK_MONOTONIC).
    telemetry_capacity : int, keyword-only
    align_to_device_grid : bool, keyword-only
        Start the loop at the phase of the device's sample grid that its ``aligned_start_ns``
        names (default True; a device without it starts at ``start_delay_s``). False is for
        showing what an unaligned loop costs (``bench/bench_realtime.py --no-grid-align``).
    """

    def __init__(
        self,
        *,
        laws: Mapping[str, DiscreteLaw],
        active: str,
        rate_hz: float,
        device_factory: str,
        device_kwargs: Mapping[str, Any] | None = None,
        reference: Sequence[float] = (0.0, 0.0, 0.0),
        safe_voltage: float | Sequence[float] = 0.0,
        slew_v_per_s: float = 1000.0,
        limits: Any = None,
        voltage_bias: float = 5.0,
        voltage_min: float = 0.0,
        voltage_max: float = 10.0,
        settings: RealtimeSettings | None = None,
        start_delay_s: float = 0.2,
        telemetry_capacity: int = 1 << 16,
        align_to_device_grid: bool = True,
    ) -> None:
        if active not in laws:
            raise ControllerError(f'unknown control law {active!r}; known: {sorted(laws)}')
        self.rate_hz = float(rate_hz)
        self.spec = {
            'laws': dict(laws),
            'active': active,
            'rate_hz': self.rate_hz,
            'device_factory': device_factory,
            'device_kwargs': dict(device_kwargs or {}),
            'reference': tuple(float(v) for v in reference),
            'safe_voltage': safe_voltage,
            'slew_v_per_s': float(slew_v_per_s),
            'limits': limits,
            'voltage_bias': float(voltage_bias),
            'voltage_min': float(voltage_min),
            'voltage_max': float(voltage_max),
            'settings': settings or RealtimeSettings(),
            'start_delay_s': float(start_delay_s),
            'align_to_device_grid': bool(align_to_device_grid),
        }
        self.ring = SharedRing(telemetry_capacity)
        self.stats = TimingStats(int(round(1e9 / self.rate_hz)))
        self.notes: list[str] = []
        self.fault: str | None = None
        self.error: str | None = None
        self.rejected: list[str] = []
        self.final: dict[str, Any] | None = None
        self.active = active
        self.start_ns: int | None = None
        self._closed_timing: dict[str, float | int] = {}
        self._proc: subprocess.Popen | None = None
        self._conn: Connection | None = None

    # -- life -------------------------------------------------------------------------------------
    def start(self, *, timeout_s: float = 30.0) -> list[str]:
        """Start the child and wait until its device is open and the loop runs (its first samples
        are done).

        Raises
        ------
        ControllerError
            If the child reports an error (the device could not be opened, ...) or does not answer
            in time.
        """
        parent_sock, child_sock = socket.socketpair()
        self._conn = Connection(os.dup(parent_sock.fileno()))
        parent_sock.close()
        fd = child_sock.fileno()
        self._proc = subprocess.Popen(
            [sys.executable, '-m', 'micro_platform_control.realtime.process', str(fd)],
            pass_fds=(fd,),
        )
        child_sock.close()
        self._conn.send((self.ring.shm.name, self.ring.capacity, self.spec))
        if not self._conn.poll(timeout_s):
            self._proc.terminate()
            raise ControllerError(f'inner-loop process did not start within {timeout_s:g} s')
        try:
            kind, arg = self._conn.recv()
        except EOFError:
            kind, arg = 'error', f'exited with code {self._proc.wait(2.0)}'
        if kind != 'ready':
            self._wait(2.0)
            raise ControllerError(f'inner-loop process failed: {arg}')
        self.notes = list(arg['notes'])
        self.start_ns = int(arg['start_ns'])
        # return once the loop runs: whatever the caller does next happens to a running loop
        wait_ns = self.start_ns + int(round(2e9 / self.rate_hz)) - time.monotonic_ns()
        if wait_ns > 0:
            time.sleep(wait_ns * 1e-9)
        return self.notes

    @property
    def pid(self) -> int | None:
        """The child's process id (None before :meth:`start`)."""
        return None if self._proc is None else self._proc.pid

    @property
    def alive(self) -> bool:
        """True while the child runs."""
        return self._proc is not None and self._proc.poll() is None

    def _wait(self, timeout_s: float) -> None:
        if self._proc is None:
            return
        try:
            self._proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.terminate()
            try:
                self._proc.wait(1.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()

    def stop(self, *, timeout_s: float = 5.0) -> dict[str, Any] | None:
        """Ask the loop to stop (the device parks if it can), wait, and return the child's final
        report."""
        if self.alive and self._conn is not None:
            try:
                self._conn.send(('stop', None))
                while self._conn.poll(timeout_s):
                    self._event(*self._conn.recv())
                    if self.final is not None or self.error is not None:
                        break
            except (BrokenPipeError, EOFError, OSError):
                pass
        self._wait(timeout_s)
        return self.final

    def close(self) -> None:
        """Stop (if running) and free the shared memory."""
        self.stop()
        if self.ring.header is not None:
            self._closed_timing = self.timing()
            self.ring.close()

    # -- commands ---------------------------------------------------------------------------------
    def _send(self, kind: str, arg: Any) -> None:
        if self._conn is None:
            raise ControllerError('inner-loop process not started')
        try:
            self._conn.send((kind, arg))
        except (BrokenPipeError, OSError) as exc:
            raise ControllerError(f'inner-loop process is not running ({exc})') from exc

    def set_reference(self, pose: Sequence[float]) -> None:
        """New target pose from the next sample (checked here and in the child)."""
        values = [float(v) for v in pose]
        if len(values) != 3 or not all(np.isfinite(values)):
            raise InvalidInputError(f'reference must be 3 finite numbers, got {list(pose)}')
        self._send('ref', tuple(values))

    def switch(self, name: str) -> None:
        """Switch the active law at the next sample (bumpless)."""
        if name not in self.spec['laws']:
            raise ControllerError(
                f'unknown control law {name!r}; known: {sorted(self.spec["laws"])}'
            )
        self._send('switch', name)
        self.active = name

    def schedule_references(self, commands: Sequence[tuple[int, Sequence[float]]]) -> None:
        """References at given sample numbers (:meth:`InnerLoop.schedule_references`)."""
        self._send('schedule', [(int(k), tuple(float(v) for v in pose)) for k, pose in commands])

    def reset_fault(self) -> None:
        """Clear the OVERRUN latch in the child."""
        self._send('reset', None)
        self.fault = None

    # -- telemetry --------------------------------------------------------------------------------
    def _event(self, kind: str, arg: Any) -> None:
        if kind == 'fault':
            self.fault = arg
        elif kind == 'error':
            self.error = arg
        elif kind == 'rejected':
            self.rejected = [*self.rejected[-99:], arg]  # the last 100 reports
        elif kind == 'stopped':
            self.final = arg
            self.fault = arg.get('fault') or self.fault

    def poll_events(self) -> None:
        """Take the child's events (fault, error, rejected commands) without blocking."""
        if self._conn is None:
            return
        try:
            while self._conn.poll():
                self._event(*self._conn.recv())
        except (EOFError, OSError):
            pass

    def drain(self) -> dict[str, NDArray]:
        """New telemetry samples (copies); also feeds the period jitter of :meth:`timing`."""
        self.poll_events()
        t = self.ring.drain()
        for stamp in t['stamp_ns']:
            self.stats.on_wake(int(stamp))
        return t

    def timing(self) -> dict[str, float | int]:
        """The SPEC ``realtime`` block: rate, samples, deadline misses, period jitter p99 (+
        skipped, max late)."""
        header = self.ring.header
        if header is None:
            return dict(self._closed_timing)
        return {
            'rate_hz': self.rate_hz,
            'samples': int(header[0]),
            'deadline_misses': int(header[1]),
            'skipped_samples': int(header[2]),
            'period_jitter_p99_s': self.stats.jitter_p99_s(),
            'max_late_s': int(header[3]) * 1e-9,
        }


def _child_main(argv: Sequence[str]) -> int:  # pragma: no cover - child process
    """``python -m micro_platform_control.realtime.process FD``: run the loop on the pipe ``FD``
    (started by :class:`LoopProcess`; not a command for users)."""
    conn = Connection(int(argv[0]))
    ring_name, capacity, spec = conn.recv()
    _child(conn, ring_name, capacity, spec)
    return 0


if __name__ == '__main__':  # pragma: no cover
    sys.exit(_child_main(sys.argv[1:]))
