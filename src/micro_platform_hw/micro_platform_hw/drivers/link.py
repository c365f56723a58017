"""``link`` driver: link protocol v2 (:mod:`micro_platform_hw.protocol`) over UDP or a serial
stream.

Every frame is authenticated (per-session keys from the pre-shared key file,
:mod:`micro_platform_hw.link_session`); ``configure`` opens a new session (HELLO -> CHALLENGE,
verified) and sends CMD_CONFIG in it, so a bridge that re-configures, or a device that restarted,
always starts from a fresh session with sequence numbers at 1.

Addresses (parameter ``device_address``):

- ``udp://HOST:PORT`` (loopback or a LAN address: the frames are authenticated) - one frame per
  datagram; the socket is connected, so the kernel delivers only the device's datagrams.
- ``serial:///dev/ttyACM0?baudrate=2000000`` or ``serial:///dev/pts/N`` - COBS frames with 0x00
  delimiters over pyserial (USB-CDC, FTDI, pty); any pyserial URL works after ``serial+``, e.g.
  ``serial+socket://127.0.0.1:PORT``.

Each ``exchange`` sends one CMD_SET, then waits at most ``reply_wait_s`` for replies and keeps the
newest one by echoed sequence number; late replies are picked up by the next cycle. Duplicated or
out-of-order replies (echo_seq not newer than the newest seen) are counted and dropped, bad frames
are counted.
"""

from __future__ import annotations

import math
import select
import socket
import time
from typing import Callable
from urllib.parse import parse_qs, urlparse

from micro_platform_control.errors import HardwareError
from micro_platform_hw import protocol as P
from micro_platform_hw.drivers.base import DeviceConfig, DeviceReading, Driver
from micro_platform_hw.link_crypto import LinkKey
from micro_platform_hw.link_session import HostSession

__all__ = ['LinkDriver', 'UdpTransport', 'SerialTransport', 'parse_address']


class UdpTransport:
    """Connected UDP socket; ``recv_frames(timeout_s)`` returns the datagrams that arrived."""

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self.sock: socket.socket | None = None

    def open(self) -> None:
        """Create and connect the socket."""
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.connect((self.host, self.port))
            self.sock.setblocking(False)
        except OSError as exc:
            raise HardwareError(
                f'link driver: cannot open udp://{self.host}:{self.port}: {exc}'
            ) from None

    def send(self, frame: bytes) -> None:
        """Send one datagram (errors such as ECONNREFUSED just mean the device is not there:
        ignored)."""
        assert self.sock is not None
        try:
            self.sock.send(frame)
        except OSError:
            pass

    def recv_frames(self, timeout_s: float) -> list[bytes]:
        """Wait up to ``timeout_s`` for the first datagram, then drain what is queued (bounded)."""
        assert self.sock is not None
        frames: list[bytes] = []
        ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        if not ready:
            return frames
        for _ in range(64):
            try:
                frames.append(self.sock.recv(2048))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable surfaces here on Linux
                break
        return frames

    def close(self) -> None:
        """Close the socket."""
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def describe(self) -> str:
        """Address."""
        return f'udp://{self.host}:{self.port}'


class SerialTransport:
    """pyserial port with COBS framing."""

    def __init__(self, url: str, *, baudrate: int) -> None:
        self.url, self.baudrate = url, baudrate
        self.port = None
        self.deframer = P.StreamDeframer()

    def open(self) -> None:
        """Open the port (pyserial must be installed)."""
        try:
            import serial  # noqa: PLC0415 (optional dependency)
        except ImportError:
            raise HardwareError(
                'link driver over serial needs pyserial: pip install pyserial==3.5'
            ) from None
        try:
            self.port = serial.serial_for_url(
                self.url, baudrate=self.baudrate, timeout=0, write_timeout=0.1
            )
        except (serial.SerialException, ValueError, OSError) as exc:
            raise HardwareError(
                f'link driver: cannot open serial port {self.url}: {exc}'
            ) from None

    def send(self, frame: bytes) -> None:
        """Write one COBS frame + delimiter."""
        assert self.port is not None
        try:
            self.port.write(P.cobs_encode(frame) + b'\x00')
        except Exception as exc:  # noqa: BLE001 (pyserial raises several types)
            raise HardwareError(f'link driver: write to {self.url} failed: {exc}') from None

    def recv_frames(self, timeout_s: float) -> list[bytes]:
        """Read what arrives within ``timeout_s`` (returns early once a frame is complete)."""
        assert self.port is not None
        deadline = time.monotonic() + max(0.0, timeout_s)
        frames: list[bytes] = []
        for _ in range(1000):
            try:
                fd = self.port.fileno()
            except Exception:  # noqa: BLE001 (non-fd URL handlers)
                fd = None
            remaining = deadline - time.monotonic()
            if fd is not None:
                ready, _, _ = select.select([fd], [], [], max(0.0, remaining))
                if not ready:
                    break
            data = self.port.read(4096)
            if data:
                frames.extend(self.deframer.feed(data))
            if frames or time.monotonic() >= deadline:
                break
            if fd is None:
                time.sleep(min(1e-4, max(0.0, remaining)))
        return frames

    def close(self) -> None:
        """Close the port."""
        if self.port is not None:
            self.port.close()
            self.port = None

    def describe(self) -> str:
        """Address."""
        return f'serial+{self.url}'


def parse_address(address: str) -> tuple[str, dict[str, object]]:
    """Split ``device_address`` into a transport kind and its options.

    Raises
    ------
    HardwareError
        For an unknown scheme, a missing host or port, or a host name that does not resolve to
        IPv4.
    """
    if address.startswith('udp://'):
        try:
            u = urlparse(address)
            port = u.port
        except ValueError:
            port = None
            u = None
        if u is None or port is None or not u.hostname:
            raise HardwareError(
                f'device_address {address!r}: udp needs a host and a port, e.g. '
                'udp://127.0.0.1:47000 '
                'or udp://192.168.10.20:47000'
            )
        try:
            host = socket.gethostbyname(u.hostname)
        except OSError:
            raise HardwareError(
                f'device_address {address!r}: host {u.hostname!r} does not resolve to an IPv4 '
                'address'
            ) from None
        return 'udp', {'host': host, 'port': port}
    if address.startswith('serial://') or address.startswith('serial+'):
        if address.startswith('serial://'):
            rest = address[len('serial://') :]
        else:
            rest = address[len('serial+') :]
        path, _, query = rest.partition('?')
        opts = parse_qs(query)
        baud = int(opts.get('baudrate', ['2000000'])[0])
        if not path:
            raise HardwareError(f'device_address {address!r}: serial needs a device path')
        return 'serial', {'url': path, 'baudrate': baud}
    raise HardwareError(f'device_address {address!r}: use udp://HOST:PORT or serial:///dev/ttyXXX')


class LinkDriver(Driver):
    """Host end of the link protocol (see the module docstring). ``key`` is the pre-shared link
    key."""

    name = 'link'

    def __init__(
        self,
        address: str,
        *,
        key: LinkKey,
        reply_wait_s: float = 0.0005,
        transport: object | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.address = address
        self.clock = clock
        self.transport: UdpTransport | SerialTransport
        if transport is not None:  # any object with open/send/recv_frames/close/describe
            self.transport = transport  # type: ignore[assignment]
        elif (kind_opts := parse_address(address))[0] == 'udp':
            opts = kind_opts[1]
            self.transport = UdpTransport(str(opts['host']), int(opts['port']))  # type: ignore[arg-type]
        else:
            opts = kind_opts[1]
            self.transport = SerialTransport(str(opts['url']), baudrate=int(opts['baudrate']))  # type: ignore[arg-type]
        if not (math.isfinite(reply_wait_s) and 0 <= reply_wait_s <= 0.1):
            raise HardwareError(f'reply_wait_s must be in [0, 0.1] s, got {reply_wait_s!r}')
        self.reply_wait_s = reply_wait_s
        self.session = HostSession(key)
        self.last_sent_seq = 0
        # seq -> (host send time, codes sent, enable flag), bounded; one table per session
        self._sent: dict[int, tuple[float, tuple[int, int, int] | None, bool]] = {}
        self._newest_echo: int | None = None
        self._opened = False
        self.n_sent = 0
        self.n_replies = 0
        self.n_bad = 0
        self.n_stale = 0
        self.n_auth = 0
        self.n_sessions = 0
        self.last_rtt_s = math.nan
        self.coarse_state: P.RspCoarseState | None = None  # newest RSP_COARSE_STATE (coarse_link)

    # -------------------------------------------------------------- helpers
    def _send(self, payload: P.Payload, now_s: float) -> int:
        seq, frame = self.session.seal(payload, host_time_us=int(round(now_s * 1e6)))
        codes = payload.dac if isinstance(payload, P.CmdSet) else None
        enable = isinstance(payload, P.CmdSet) and bool(payload.flags & P.CmdFlags.ENABLE)
        self._sent[seq] = (now_s, codes, enable)
        if len(self._sent) > 4096:
            for k in list(self._sent)[:2048]:
                del self._sent[k]
        self.transport.send(frame)
        self.n_sent += 1
        self.last_sent_seq = seq
        return seq

    def _collect(self, wait_s: float) -> DeviceReading | None:
        newest: DeviceReading | None = None
        for frame in self.transport.recv_frames(wait_s):
            try:
                msg = self.session.open(frame)
            except P.ProtocolError as exc:
                if exc.reason == 'tag':
                    self.n_auth += 1
                elif exc.reason in ('replay', 'late', 'old', 'session'):
                    self.n_stale += 1
                else:
                    self.n_bad += 1
                continue
            rsp = msg.payload
            if isinstance(
                rsp, P.RspCoarseState
            ):  # sent just before the RSP_STATE of the same sample
                self.coarse_state = rsp
                continue
            if not isinstance(rsp, P.RspState):
                self.n_bad += 1
                continue
            if self._newest_echo is not None and not P.seq_newer(rsp.echo_seq, self._newest_echo):
                self.n_stale += 1  # answers an older command than one already answered
                continue
            sent = self._sent.get(rsp.echo_seq)
            if sent is None:
                self.n_bad += 1  # not an answer to anything we sent in this session
                continue
            self._newest_echo = rsp.echo_seq
            now = self.clock()
            self.n_replies += 1
            newest = DeviceReading(
                rsp.echo_seq,
                rsp.dev_time_us,
                rsp.count,
                rsp.dac_applied,
                rsp.status,
                rsp.fault_latched,
                sent[0],
                now,
                sent_codes=sent[1],
                sent_enable=sent[2],
            )
            self.last_rtt_s = now - sent[0]
        return newest

    def _await_answer(self, seq: int, timeout_s: float) -> DeviceReading | None:
        deadline = time.monotonic() + timeout_s
        for _ in range(100000):  # at least one poll, even if the deadline passed meanwhile
            remaining = deadline - time.monotonic()
            reading = self._collect(min(max(0.0, remaining), 0.01))
            if reading is not None and not P.seq_newer(seq, reading.echo_seq):
                return reading
            if remaining <= 0:
                return None
        return None

    def _handshake(self, deadline: float) -> None:
        """HELLO (retried every 50 ms) until a verified CHALLENGE; HandshakeError on a wrong
        key."""
        for _ in range(1000):
            self.transport.send(self.session.hello(host_time_us=int(round(self.clock() * 1e6))))
            until = min(time.monotonic() + 0.05, deadline)
            while True:  # poll at least once, even if the process was late getting here
                for frame in self.transport.recv_frames(max(0.0, until - time.monotonic())):
                    if self.session.accept_challenge(frame):
                        self._sent.clear()
                        self._newest_echo = None
                        self.coarse_state = None
                        self.n_sessions += 1
                        return
                if time.monotonic() >= until:
                    break
            if time.monotonic() >= deadline:
                break
        raise HardwareError(
            f'link driver: no handshake answer from the device at {self.describe()} '
            '(is device_emulator or the board running, is the address right?)'
        )

    # -------------------------------------------------------------- interface
    def open(self) -> None:
        """Open the transport."""
        self.transport.open()
        self._opened = True

    @property
    def boot_id(self) -> int | None:
        """The device's boot id in the present session."""
        return self.session.boot_id

    @property
    def device_restarted(self) -> bool:
        """True if the latest session found another boot id than the session before it."""
        s = self.session
        return s.previous_boot_id is not None and s.boot_id != s.previous_boot_id

    def configure(self, config: DeviceConfig, *, now_s: float, timeout_s: float) -> DeviceReading:
        """Open a new session, send CMD_CONFIG in it (retried every 50 ms) and wait for the
        device's state.

        Raises
        ------
        HandshakeError
            The device holds another key.
        HardwareError
            No answer within ``timeout_s``, or the device refused the configuration.
        """
        deadline = time.monotonic() + timeout_s
        self._handshake(deadline)
        for _ in range(1000):
            seq = self._send(
                P.CmdConfig(config.watchdog_ms, config.slew_codes_per_ms, config.safe_code),
                self.clock(),
            )
            reading = self._await_answer(seq, min(0.05, max(0.0, deadline - time.monotonic())))
            if reading is not None:
                if (
                    reading.status & P.Status.CONFIG_REFUSED
                    or not reading.status & P.Status.CONFIGURED
                ):
                    raise HardwareError(
                        f'link driver: the device at {self.describe()} refused the configuration '
                        f'(watchdog {config.watchdog_ms} ms, slew {config.slew_codes_per_ms} '
                        'codes/ms); both must be >= 1'
                    )
                return reading
            if time.monotonic() >= deadline:
                break
        raise HardwareError(
            f'link driver: no reply from the device at {self.describe()} within {timeout_s:.1f} s '
            '(is device_emulator or the board running and is the address right?)'
        )

    def resync(
        self, config: DeviceConfig, *, now_s: float, timeout_s: float
    ) -> DeviceReading | None:
        """A new session and CMD_CONFIG (as :meth:`configure`): used at a fault reset."""
        return self.configure(config, now_s=now_s, timeout_s=timeout_s)

    def exchange(
        self, codes: tuple[int, int, int], *, enable: bool, now_s: float, keepalive: bool = False
    ) -> DeviceReading | None:
        """Send CMD_SET; wait up to ``reply_wait_s`` for the answer to this frame (earlier answers
        that arrive meanwhile are taken too: the newest one is returned)."""
        self.send_set(codes, enable=enable, now_s=now_s, keepalive=keepalive)
        return self.poll_answer(self.reply_wait_s)

    #: :meth:`send_set` and :meth:`poll_answer` split one exchange in two
    #: (BridgeCore.send_cycle/finish_cycle).
    split_phase = True

    def send_set(
        self, codes: tuple[int, int, int], *, enable: bool, now_s: float, keepalive: bool = False
    ) -> int:
        """Send CMD_SET without waiting for its answer; returns its sequence number."""
        flags = P.CmdFlags.REQUEST_STATUS | (P.CmdFlags.ENABLE if enable else P.CmdFlags.NONE)
        if keepalive:
            flags |= P.CmdFlags.KEEPALIVE
        return self._send(P.CmdSet((int(codes[0]), int(codes[1]), int(codes[2])), flags), now_s)

    def poll_answer(self, wait_s: float) -> DeviceReading | None:
        """The newest reply received, waiting at most ``wait_s`` for the answer to the last frame
        sent (it returns as soon as that answer is in; answers to earlier frames are taken
        meanwhile)."""
        seq = self.last_sent_seq
        deadline = time.monotonic() + wait_s
        newest: DeviceReading | None = None
        for _ in range(1000):
            reading = self._collect(max(0.0, deadline - time.monotonic()))
            if reading is not None:
                newest = reading
            if (newest is not None and newest.echo_seq == seq) or time.monotonic() >= deadline:
                break
        return newest

    def send_coarse(self, set_point: P.CmdCoarseSet, *, now_s: float) -> int:
        """Send CMD_COARSE_SET (not answered on its own: the coarse state comes with the next
        exchange)."""
        return self._send(set_point, now_s)

    def clear_fault(self, *, now_s: float, timeout_s: float) -> DeviceReading | None:
        """Send CMD_CLEAR_FAULT and wait for the answer."""
        seq = self._send(P.CmdClearFault(), now_s)
        return self._await_answer(seq, timeout_s)

    def close(self) -> None:
        """Close the transport (idempotent)."""
        if self._opened:
            self.transport.close()
            self._opened = False

    def describe(self) -> str:
        """Address."""
        return self.transport.describe()

    def stats(self) -> dict[str, float]:
        """Counters for diagnostics."""
        return {
            'frames_sent': self.n_sent,
            'replies': self.n_replies,
            'bad_frames': self.n_bad,
            'stale_replies': self.n_stale,
            'auth_failures': self.n_auth,
            'sessions': self.n_sessions,
            'last_rtt_s': self.last_rtt_s,
        }
