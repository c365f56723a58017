"""``device_emulator``: run :class:`~micro_platform_hw.emulator.DeviceEmulator` as a process.

Transports: ``--transport udp`` binds ``--host`` (127.0.0.1 by default; ``--port 0`` picks a free
port) and answers the sender of each datagram (the session binds to the peer that opened it);
``--transport serial`` opens a pseudo-terminal pair and speaks COBS frames on it (point the bridge
at ``serial:///dev/pts/N``). When ready it prints one line on stdout, ``READY udp 127.0.0.1 PORT``
or ``READY serial /dev/pts/N``, so a parent can wait for that event. It stops on SIGINT/SIGTERM or
after ``--max-run-s`` and then writes ``--stats-out`` (JSON: frames seen, frames dropped by reason,
faults, min/max codes, max slew, the configuration). ``--key-file`` is the pre-shared link key
(mode 0600), the same file as the bridge's ``link_key_file``. ``--coarse`` adds the three coarse
drives (CMD_COARSE_SET / RSP_COARSE_STATE, :mod:`micro_platform_hw.coarse_link`); ``--coarse-stall
LEG --coarse-stall-after-s T`` jams one of them at device time T (fault injection).
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import os
import select
import signal
import socket
import sys
import time
import tty

from micro_platform_control.launcher_lifetime import follow_launcher
from micro_platform_hw import protocol as P
from micro_platform_hw.coarse_link import CoarseDeviceConfig
from micro_platform_hw.emulator import DeviceEmulator, EmulatorConfig, FaultPlan
from micro_platform_hw.link_crypto import KeyFileError, load_key_file

__all__ = ['main', 'build_parser']


def build_parser() -> argparse.ArgumentParser:
    """Command-line options."""
    p = argparse.ArgumentParser(prog='device_emulator', description=__doc__.split('\n\n')[0])
    p.add_argument('--transport', choices=('udp', 'serial'), default='udp')
    p.add_argument(
        '--key-file',
        required=True,
        help='pre-shared link key (hex, mode 0600); make one with python -m '
        'micro_platform_hw.link_crypto '
        'new-key PATH and give the bridge the same file (parameter link_key_file)',
    )
    p.add_argument(
        '--host', default='127.0.0.1', help='UDP address to bind (0.0.0.0: every interface)'
    )
    p.add_argument('--port', type=int, default=0, help='UDP port (0 = pick a free one)')
    p.add_argument('--rate-hz', type=float, default=1000.0, help='plant sample rate (Hz)')
    p.add_argument('--stepping', choices=('wall', 'lockstep'), default='wall')
    p.add_argument(
        '--lockstep-delay',
        type=int,
        choices=(0, 1),
        default=0,
        help='lockstep: 0 = reply with the counters after holding the new codes one period, '
        '1 = reply with the counters before they act (one sample of extra delay)',
    )
    p.add_argument(
        '--resolution-m', type=float, default=5e-9, help='scale resolution (m per count)'
    )
    p.add_argument(
        '--scale-sign', type=int, nargs=3, default=[1, 1, 1], metavar=('S1', 'S2', 'S3')
    )
    p.add_argument(
        '--watchdog-ms', type=int, default=50, help='device watchdog before CMD_CONFIG (ms)'
    )
    p.add_argument(
        '--drop-rx', type=float, default=0.0, help='probability of dropping a received frame'
    )
    p.add_argument('--drop-tx', type=float, default=0.0, help='probability of dropping a reply')
    p.add_argument(
        '--corrupt', type=float, default=0.0, help='probability of flipping a bit in a reply'
    )
    p.add_argument(
        '--duplicate', type=float, default=0.0, help='probability of sending a reply twice'
    )
    p.add_argument('--delay-ms', type=float, default=0.0, help='extra reply delay (ms)')
    p.add_argument(
        '--delay-jitter-ms', type=float, default=0.0, help='uniform extra delay 0..J (ms)'
    )
    p.add_argument(
        '--freeze-at-s', type=float, default=None, help='freeze counters at t (s after first set)'
    )
    p.add_argument('--freeze-for-s', type=float, default=math.inf)
    p.add_argument(
        '--disconnect-at-s', type=float, default=None, help='go silent at t (s after first set)'
    )
    p.add_argument('--disconnect-for-s', type=float, default=math.inf)
    p.add_argument('--encoder-error-at-s', type=float, default=None)
    p.add_argument('--encoder-error-for-s', type=float, default=math.inf)
    p.add_argument(
        '--check-slew-v-per-s',
        type=float,
        default=None,
        help='record the largest excess of |dV| over slew * dt between received set-points',
    )
    p.add_argument(
        '--restart-at-s',
        type=float,
        default=None,
        help='power-cycle the device at t (s after the first set): sessions, configuration, '
        'latch lost',
    )
    p.add_argument('--seed', type=int, default=0)
    p.add_argument(
        '--settle-volts',
        type=float,
        default=None,
        metavar='V',
        help='the plant starts at rest at V volts on every channel (default: the power-up safe '
        'code, '
        '0 V); hardware in the loop uses the bias, 5 V, where the simulator starts',
    )
    p.add_argument(
        '--coarse',
        action='store_true',
        help='emulate the three coarse drives too (coarse frames of the link; model: '
        'coarse_stage.yaml)',
    )
    p.add_argument(
        '--coarse-nonideal',
        action='store_true',
        help='coarse backlash and friction on (the nonideal block of coarse_stage.yaml)',
    )
    p.add_argument(
        '--coarse-parameters',
        default='',
        metavar='YAML',
        help='coarse_stage.yaml to use instead of the packaged one',
    )
    p.add_argument(
        '--coarse-stall',
        type=int,
        default=0,
        metavar='LEG',
        help='fault injection: coarse axis 1..3 stalls (stops moving) at --coarse-stall-after-s',
    )
    p.add_argument(
        '--coarse-stall-after-s',
        type=float,
        default=0.0,
        metavar='T',
        help='device time of the stall (s of plant time since the emulator started)',
    )
    p.add_argument('--max-run-s', type=float, default=3600.0, help='exit after this long (bound)')
    p.add_argument('--stats-out', default=None, help='write JSON stats here on exit')
    return p


def _validate(args: argparse.Namespace) -> str | None:
    if not (math.isfinite(args.rate_hz) and 10.0 <= args.rate_hz <= 100_000.0):
        return f'--rate-hz must be in [10, 100000], got {args.rate_hz}'
    if not (math.isfinite(args.resolution_m) and args.resolution_m > 0):
        return f'--resolution-m must be > 0, got {args.resolution_m}'
    if any(s not in (-1, 1) for s in args.scale_sign):
        return f'--scale-sign entries must be +1 or -1, got {args.scale_sign}'
    for name in ('drop_rx', 'drop_tx', 'corrupt', 'duplicate'):
        v = getattr(args, name)
        if not 0.0 <= v <= 1.0:
            return f'--{name.replace("_", "-")} must be a probability in [0, 1], got {v}'
    if not 0 <= args.port <= 65535:
        return f'--port must be in 0..65535, got {args.port}'
    if not 1 <= args.watchdog_ms <= 65535:
        return f'--watchdog-ms must be in 1..65535, got {args.watchdog_ms}'
    if args.settle_volts is not None and not (
        math.isfinite(args.settle_volts) and 0.0 <= args.settle_volts <= 10.0
    ):
        return f'--settle-volts must be in [0, 10] V, got {args.settle_volts}'
    if not 0 <= args.coarse_stall <= 3:
        return f'--coarse-stall must be 1..3 (0 = none), got {args.coarse_stall}'
    if args.coarse_stall and not args.coarse:
        return '--coarse-stall needs --coarse (the coarse drives are not emulated without it)'
    if not (math.isfinite(args.coarse_stall_after_s) and args.coarse_stall_after_s >= 0):
        return f'--coarse-stall-after-s must be finite and >= 0, got {args.coarse_stall_after_s}'
    if not args.seed >= 0:
        return f'--seed must be >= 0, got {args.seed}'
    for name in ('delay_ms', 'delay_jitter_ms', 'max_run_s'):
        v = getattr(args, name)
        if not (math.isfinite(v) and v >= 0):
            return f'--{name.replace("_", "-")} must be finite and >= 0, got {v}'
    return None


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    args = build_parser().parse_args(argv)
    err = follow_launcher() or _validate(args)  # stops with the process that started it
    if err:
        print(f'device_emulator: {err}', file=sys.stderr)
        return 2
    try:
        key = load_key_file(args.key_file)
    except KeyFileError as exc:
        print(f'device_emulator: {exc}', file=sys.stderr)
        return 2
    cfg = EmulatorConfig(
        dt_s=1.0 / args.rate_hz,
        stepping=args.stepping,
        resolution_m=args.resolution_m,
        scale_sign=tuple(args.scale_sign),
        watchdog_ms=args.watchdog_ms,
        lockstep_delay_samples=args.lockstep_delay,
        settle_volts=args.settle_volts,
        coarse=(
            CoarseDeviceConfig(
                parameters_file=args.coarse_parameters,
                nonideal=args.coarse_nonideal,
                stall_leg=args.coarse_stall,
                stall_after_s=args.coarse_stall_after_s,
            )
            if args.coarse
            else None
        ),
    )
    plan = FaultPlan(
        drop_rx_prob=args.drop_rx,
        drop_tx_prob=args.drop_tx,
        corrupt_prob=args.corrupt,
        duplicate_prob=args.duplicate,
        delay_s=args.delay_ms * 1e-3,
        delay_jitter_s=args.delay_jitter_ms * 1e-3,
        freeze_at_s=args.freeze_at_s,
        freeze_for_s=args.freeze_for_s,
        disconnect_at_s=args.disconnect_at_s,
        disconnect_for_s=args.disconnect_for_s,
        encoder_error_at_s=args.encoder_error_at_s,
        encoder_error_for_s=args.encoder_error_for_s,
        restart_at_s=args.restart_at_s,
        seed=args.seed,
    )
    clock = time.monotonic
    start = clock()
    emu = DeviceEmulator(
        cfg, plan, key=key, check_slew_v_per_s=args.check_slew_v_per_s, now_s=start
    )
    stop = {'flag': False}

    def _on_signal(signum: int, frame: object) -> None:  # noqa: ARG001
        stop['flag'] = True

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)

    sock = None
    master = slave = None
    deframer = P.StreamDeframer()
    if args.transport == 'udp':
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((args.host, args.port))
        except OSError as exc:
            print(
                f'device_emulator: cannot bind udp {args.host}:{args.port}: {exc.strerror}',
                file=sys.stderr,
            )
            return 2
        sock.setblocking(False)
        rfd = sock.fileno()
        print(f'READY udp {sock.getsockname()[0]} {sock.getsockname()[1]}', flush=True)
    else:
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        rfd = master
        print(f'READY serial {os.ttyname(slave)}', flush=True)

    pending: list[tuple[float, int, bytes, object]] = []  # heap of (due, n, frame, address)
    n_out = 0
    peer = None
    try:
        while not stop['flag'] and clock() - start < args.max_run_s:
            now = clock()
            timeout = cfg.dt_s
            if pending:
                timeout = max(0.0, min(timeout, pending[0][0] - now))
            ready, _, _ = select.select([rfd], [], [], timeout)
            now = clock()
            frames: list[tuple[bytes, object]] = []
            if ready:
                if sock is not None:
                    for _ in range(64):
                        try:
                            data, addr = sock.recvfrom(2048)
                        except (BlockingIOError, InterruptedError):
                            break
                        frames.append((data, addr))
                else:
                    try:
                        data = os.read(master, 4096)
                    except (BlockingIOError, InterruptedError):
                        data = b''
                    except OSError:
                        data = b''
                    frames.extend((f, None) for f in deframer.feed(data))
            for data, addr in frames:
                if addr is not None:
                    peer = addr
                for due, out in emu.handle_frame(
                    data, now, addr if addr is not None else 'serial'
                ):
                    n_out += 1
                    heapq.heappush(pending, (due, n_out, out, addr if addr is not None else peer))
            emu.tick(now)
            now = clock()
            while pending and pending[0][0] <= now:
                _, _, out, addr = heapq.heappop(pending)
                if emu.disconnected(now):
                    continue
                try:
                    if sock is not None:
                        sock.sendto(out, addr)
                    else:
                        os.write(master, P.cobs_encode(out) + b'\x00')
                except OSError:
                    pass
    finally:
        if args.stats_out:
            d = emu.stats_dict()
            d['run_s'] = clock() - start
            tmp = args.stats_out + '.tmp'
            with open(tmp, 'w', encoding='utf-8') as fh:
                json.dump(d, fh)
            os.replace(tmp, args.stats_out)
        if sock is not None:
            sock.close()
        for fd in (master, slave):
            if fd is not None:
                os.close(fd)
    return 0


if __name__ == '__main__':
    sys.exit(main())
