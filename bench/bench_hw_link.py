"""Link latency and jitter of the hardware bridge's ``link`` driver against the device emulator
process.

Measured in one run, so the ratios compare like with like on this (shared, noisy) machine:

- ``inproc``: BridgeCore cycle through the in-process LoopbackTransport (protocol + emulator work,
  no I/O): the baseline;
- ``udp``: round trip to ``device_emulator`` over UDP 127.0.0.1, unpaced (one exchange after
  another);
- ``serial``: the same over a pty with COBS framing (pyserial);
- ``udp_1khz``: the bridge's real pattern, paced at 1 kHz (sleep to the next period): cycle period,
  overruns (> 1.5 ms) and replies that missed the 0.5 ms in-cycle wait;
- ``mac``: what the authentication of protocol v2 costs against v1's CRC-32 framing, in the same
  run: the codec alone (CMD_SET encode + decode and RSP_STATE encode + decode, i.e. the four codec
  operations of one round trip) and a UDP round trip to an echo process that decodes each command
  and answers a state frame, once with v1 framing (header + CRC-32, written out here as the
  baseline) and once with v2 (tagged, with the session's replay window).

Every loop is bounded in count and time. Output: a JSON object on stdout (``--json``) or a table.
Usage: ``.venv/bin/python bench/bench_hw_link.py [--cycles 3000] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import socket
import struct
import sys
import time
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
_SRC = [str(ROOT / 'src' / pkg) for pkg in ('micro_platform_control', 'micro_platform_hw')]
sys.path[:0] = _SRC
os.environ['PYTHONPATH'] = os.pathsep.join(
    _SRC + [os.environ.get('PYTHONPATH', '')]
)  # the emulator child

from micro_platform_hw.core import BridgeCore, ScaleConversion  # noqa: E402
from micro_platform_hw.drivers.link import LinkDriver  # noqa: E402
from micro_platform_hw.emulator import DeviceEmulator, EmulatorConfig, LoopbackTransport  # noqa: E402
from micro_platform_hw.emulator_process import start_emulator  # noqa: E402
from micro_platform_hw import protocol as P  # noqa: E402
from micro_platform_hw.link_crypto import LinkKey, ReplayWindow  # noqa: E402
from micro_platform_hw.safety import LinkLimits, SafetyLimits  # noqa: E402

KEY = LinkKey(bytes(range(32)), source='<bench key>')

LIMITS = SafetyLimits(watchdog_s=1.0)
LINK = LinkLimits(reply_timeout_s=1.0, stale_s=1.0)


def _summary(x: np.ndarray) -> dict[str, float]:
    return {
        'n': int(x.size),
        'median_us': float(np.median(x) * 1e6),
        'p99_us': float(np.percentile(x, 99) * 1e6),
        'max_us': float(np.max(x) * 1e6),
        'mean_us': float(np.mean(x) * 1e6),
    }


def bench_inproc(cycles: int) -> dict[str, float]:
    """Baseline: one full cycle through the in-process transport (wall time per cycle)."""
    emu = DeviceEmulator(EmulatorConfig(), key=KEY, now_s=time.monotonic())
    core = BridgeCore(
        LinkDriver(
            'loopback://',
            key=KEY,
            transport=LoopbackTransport(emu, time.monotonic),
            reply_wait_s=0.0,
        ),
        limits=LIMITS,
        link=LINK,
        scale=ScaleConversion(),
    )
    core.open(timeout_s=1.0)
    core.enable()
    dts = []
    end = time.monotonic() + 30.0
    for k in range(cycles):
        t0 = time.perf_counter()
        core.command([5.0 + 1e-3 * (k % 7), 5.0, 5.0])
        core.cycle()
        dts.append(time.perf_counter() - t0)
        if time.monotonic() > end:
            break
    return _summary(np.asarray(dts))


def bench_link(transport: str, cycles: int, *, paced_hz: float | None = None) -> dict[str, float]:
    """Round trips (reply matched to its own command) to the emulator process."""
    with start_emulator(transport=transport, max_run_s=120) as emu:
        from micro_platform_hw.link_crypto import load_key_file

        driver = LinkDriver(
            emu.address, key=load_key_file(emu.key_file), reply_wait_s=0.0005 if paced_hz else 0.05
        )
        core = BridgeCore(driver, limits=LIMITS, link=LINK, scale=ScaleConversion())
        core.open(timeout_s=5.0)
        core.enable()
        rtts, periods = [], []
        late = 0
        period = 1.0 / paced_hz if paced_hz else 0.0
        t_next = time.monotonic()
        last = None
        end = time.monotonic() + 60.0
        for k in range(cycles):
            if paced_hz:
                delay = t_next - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                t_next += period
                now = time.monotonic()
                if last is not None:
                    periods.append(now - last)
                last = now
            core.command([5.0 + 1e-3 * (k % 7), 5.0, 5.0])
            seq_before = driver.last_sent_seq + 1
            s = core.cycle()
            if s.reading is not None and s.reading.echo_seq == seq_before:
                rtts.append(s.reading.rtt_s)
            else:
                late += 1
            if time.monotonic() > end:
                break
        core.close()
        stats = emu.stop()
    out = {
        'rtt': _summary(np.asarray(rtts)),
        'late_or_missing': late,
        'cycles': k + 1,
        'emulator_frames': stats.get('frames'),
        'emulator_bad_frames': stats.get('bad_frames'),
    }
    if paced_hz:
        p = np.asarray(periods)
        out['period'] = _summary(p)
        out['overruns_over_1p5ms'] = int(np.sum(p > 1.5e-3))
    return out


# ------------------------------------------------------------------------------------------- v1 vs
_V1_HEAD = struct.Struct('<HBBII')


def _v1_encode(msg_type: int, body: bytes, seq: int) -> bytes:
    """Protocol v1 framing (the baseline): 12-byte header, payload, CRC-32."""
    frame = _V1_HEAD.pack(0xA55A, 1, msg_type, seq, 0) + body
    return frame + struct.pack('<I', zlib.crc32(frame))


def _v1_decode(frame: bytes) -> bytes:
    body, (crc,) = frame[:-4], struct.unpack('<I', frame[-4:])
    if zlib.crc32(body) != crc:
        raise ValueError('crc')
    _V1_HEAD.unpack_from(body)
    return body[12:]


_SET_BODY = struct.pack('<3HH', 32768, 32768, 32768, 3)
_RSP = P.RspState(
    1,
    1000,
    (1, 2, 3),
    (32768, 32768, 32768),
    P.Status.ENABLED | P.Status.CONFIGURED,
    P.DeviceFault.NONE,
)
_RSP_BODY = struct.pack('<II3i3HHI', 1, 1000, 1, 2, 3, 32768, 32768, 32768, 0x101, 0)


def _codec_us(version: int, n: int) -> float:
    """Mean cost (us) of one round trip's codec work: encode + decode of CMD_SET and of
    RSP_STATE."""
    t0 = time.perf_counter()
    for k in range(1, n + 1):
        if version == 1:
            _v1_decode(_v1_encode(0x01, _SET_BODY, k))
            _v1_decode(_v1_encode(0x81, _RSP_BODY, k))
        else:
            P.decode(
                P.encode(
                    P.CmdSet((32768,) * 3), seq=k, host_time_us=0, session_id=7, key=KEY.secret
                ),
                key=KEY.secret,
            )
            P.decode(
                P.encode(_RSP, seq=k, host_time_us=0, session_id=7, key=KEY.secret), key=KEY.secret
            )
    return (time.perf_counter() - t0) / n * 1e6


def _echo_device(version: int, port_out: 'mp.Queue', n: int) -> None:
    """Child process: answer each command with a state frame (decode, then encode), v1 or v2."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(('127.0.0.1', 0))
    sock.settimeout(5.0)
    port_out.put(sock.getsockname()[1])
    window = ReplayWindow()
    try:
        for k in range(1, n + 1):
            data, addr = sock.recvfrom(256)
            if version == 1:
                _v1_decode(data)
                sock.sendto(_v1_encode(0x81, _RSP_BODY, k), addr)
            else:
                hdr = P.peek(data)
                if window.classify(hdr.seq) != 'new':
                    continue
                P.decode(data, key=KEY.secret)
                window.accept(hdr.seq)
                sock.sendto(
                    P.encode(
                        _RSP, seq=k, host_time_us=hdr.host_time_us, session_id=7, key=KEY.secret
                    ),
                    addr,
                )
    except OSError:
        pass
    finally:
        sock.close()


def _echo_rtt(version: int, n: int) -> dict[str, float]:
    ctx = mp.get_context('spawn')
    q = ctx.Queue()
    proc = ctx.Process(target=_echo_device, args=(version, q, n), daemon=True)
    proc.start()
    port = q.get(timeout=30)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(('127.0.0.1', port))
    sock.settimeout(2.0)
    window = ReplayWindow()
    rtts = []
    try:
        for k in range(1, n + 1):
            t0 = time.perf_counter()
            if version == 1:
                sock.send(_v1_encode(0x01, _SET_BODY, k))
                _v1_decode(sock.recv(256))
            else:
                sock.send(
                    P.encode(
                        P.CmdSet((32768,) * 3), seq=k, host_time_us=0, session_id=7, key=KEY.secret
                    )
                )
                reply = sock.recv(256)
                hdr = P.peek(reply)
                if window.classify(hdr.seq) == 'new':
                    P.decode(reply, key=KEY.secret)
                    window.accept(hdr.seq)
            rtts.append(time.perf_counter() - t0)
    except OSError:
        pass
    finally:
        sock.close()
        proc.join(timeout=10)
        if proc.is_alive():
            proc.kill()
    return _summary(np.asarray(rtts))


def bench_mac(cycles: int) -> dict[str, object]:
    """v1 (CRC-32) vs v2 (HMAC-SHA256/128 + replay window): codec cost and echo round trip, one
    run."""
    n_codec = max(2000, cycles * 5)
    codec = {'v1_us': _codec_us(1, n_codec), 'v2_us': _codec_us(2, n_codec)}
    codec['added_us'] = codec['v2_us'] - codec['v1_us']
    # the integrity check alone, four times per round trip: CRC-32 vs tag + constant-time compare
    from micro_platform_hw.link_crypto import frame_tag, tags_equal

    frame = bytes(24)
    t0 = time.perf_counter()
    for _ in range(n_codec):
        for _ in range(4):
            zlib.crc32(frame)
    codec['crc_only_us'] = (time.perf_counter() - t0) / n_codec * 1e6
    tag = frame_tag(KEY.secret, frame)
    t0 = time.perf_counter()
    for _ in range(n_codec):
        for _ in range(4):
            tags_equal(frame_tag(KEY.secret, frame), tag)
    codec['mac_only_us'] = (time.perf_counter() - t0) / n_codec * 1e6
    rtt = {'v1': _echo_rtt(1, cycles), 'v2': _echo_rtt(2, cycles)}
    return {
        'codec_per_round_trip': codec,
        'echo_rtt': rtt,
        'rtt_median_ratio_v2_v1': rtt['v2']['median_us'] / rtt['v1']['median_us'],
        'frame_bytes': {'v1_set': 24, 'v2_set': 40, 'v1_state': 48, 'v2_state': 64},
    }


def main() -> int:
    """Run all cases and print the result."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--cycles', type=int, default=3000)
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--only-mac', action='store_true', help='run only the v1 vs v2 comparison')
    args = ap.parse_args()
    if not 100 <= args.cycles <= 1_000_000:
        ap.error(f'--cycles must be in 100..1000000, got {args.cycles}')
    mac = bench_mac(args.cycles)
    if args.only_mac:
        print(json.dumps({'mac': mac}, indent=1))
        return 0
    res: dict[str, object] = {'inproc': bench_inproc(args.cycles), 'mac': mac}
    res['udp'] = bench_link('udp', args.cycles)
    res['serial'] = bench_link('serial', max(500, args.cycles // 3))
    res['udp_1khz'] = bench_link('udp', args.cycles, paced_hz=1000.0)
    base = res['inproc']['median_us']  # type: ignore[index]
    res['ratios_vs_inproc_median'] = {
        k: res[k]['rtt']['median_us'] / base  # type: ignore[index]
        for k in ('udp', 'serial', 'udp_1khz')
    }
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"{'case':10s} {'median us':>10s} {'p99 us':>10s} {'max us':>10s} {'n':>6s}  notes")
    b = res['inproc']
    print(
        f"{'inproc':10s} {b['median_us']:10.1f} {b['p99_us']:10.1f} {b['max_us']:10.1f} "
        f"{b['n']:6d}  baseline (cycle time)"
    )
    for k in ('udp', 'serial', 'udp_1khz'):
        r = res[k]['rtt']
        note = (
            f"x{res['ratios_vs_inproc_median'][k]:.1f} baseline; late/missing "
            f"{res[k]['late_or_missing']}"
        )
        if 'period' in res[k]:
            p = res[k]['period']
            note += (
                f"; period median {p['median_us']:.0f} us p99 {p['p99_us']:.0f} us max "
                f"{p['max_us']:.0f} us, "
                f"{res[k]['overruns_over_1p5ms']} overruns > 1.5 ms"
            )
        print(
            f"{k:10s} {r['median_us']:10.1f} {r['p99_us']:10.1f} {r['max_us']:10.1f} {r['n']:6d}  "
            f"{note}"
        )
    c = mac['codec_per_round_trip']
    print(
        f"codec per round trip: v1 {c['v1_us']:.1f} us, v2 {c['v2_us']:.1f} us "
        f"(+{c['added_us']:.1f} us); "
        f"integrity alone: CRC-32 {c['crc_only_us']:.1f} us, MAC {c['mac_only_us']:.1f} us"
    )
    for v in ('v1', 'v2'):
        r = mac['echo_rtt'][v]
        print(
            f"echo {v:8s} {r['median_us']:10.1f} {r['p99_us']:10.1f} {r['max_us']:10.1f} "
            f"{r['n']:6d}"
        )
    print(f"echo round trip median v2 / v1 = {mac['rtt_median_ratio_v2_v1']:.2f}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
