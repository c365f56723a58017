"""In-process host end for device-emulator tests: a real :class:`HostSession` over the real
frames."""

from __future__ import annotations

from micro_platform_hw import protocol as P
from micro_platform_hw.emulator import DeviceEmulator
from micro_platform_hw.link_crypto import LinkKey
from micro_platform_hw.link_session import HostSession

#: A fixed test key (tests only; real keys come from a 0600 file).
TEST_KEY = LinkKey(bytes(range(32)), source='<test key>')


class Host:
    """Handshake at construction, then sealed frames and authenticated replies.

    ``config``: the CMD_CONFIG sent after the handshake (default: the emulator's watchdog,
    full-range slew per ms, i.e. no slew limit at 1 ms steps, and its safe codes); ``None`` in
    ``configure=False`` mode. ``last_frames`` keeps every frame sent, for replay attacks.
    """

    def __init__(
        self,
        emu: DeviceEmulator,
        *,
        key: LinkKey = TEST_KEY,
        peer: object = 'local',
        configure: bool = True,
        now_s: float = 0.0,
    ) -> None:
        self.emu = emu
        self.peer = peer
        self.session = HostSession(key)
        self.sent: list[bytes] = []
        (challenge,) = [
            f for _, f in emu.handle_frame(self.session.hello(host_time_us=0), now_s, peer)
        ]
        assert self.session.accept_challenge(challenge)
        if configure:
            (m,) = self.send(
                P.CmdConfig(emu.cfg.watchdog_ms, P.CODE_MAX, emu.cfg.safe_code), now_s
            )
            assert m.payload.status & P.Status.CONFIGURED

    def frame(self, payload: P.Payload, now_s: float) -> bytes:
        """Seal ``payload`` (next sequence number) without sending it."""
        _, f = self.session.seal(payload, host_time_us=int(now_s * 1e6))
        return f

    def send_raw(self, frame: bytes, now_s: float) -> list[P.Message]:
        """Hand bytes to the device; return its authenticated replies."""
        self.sent.append(frame)
        return [self.session.open(f) for _, f in self.emu.handle_frame(frame, now_s, self.peer)]

    def send(self, payload: P.Payload, now_s: float) -> list[P.Message]:
        """Seal and send."""
        return self.send_raw(self.frame(payload, now_s), now_s)

    def set(self, volts: list[float], now_s: float, *, enable: bool = True) -> P.RspState:
        """CMD_SET of ``volts``; the reply's state."""
        codes = tuple(int(c) for c in P.volts_to_codes(volts))
        flags = P.CmdFlags.REQUEST_STATUS | (P.CmdFlags.ENABLE if enable else P.CmdFlags.NONE)
        (msg,) = self.send(P.CmdSet(codes, flags), now_s)  # type: ignore[arg-type]
        return msg.payload  # type: ignore[return-value]
