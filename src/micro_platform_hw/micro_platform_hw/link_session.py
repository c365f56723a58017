"""Sessions of link protocol v2: the handshake, per-session keys, replay windows and peer binding
(no I/O).

Handshake (``docs/hw_protocol.md``, "Sessions")::

    host                                              device
    HELLO(host_nonce)               ------------->    new pending session for this peer:
                                                      session_id, device_nonce (random), keys
                                    <-------------    CHALLENGE(host_nonce, device_nonce, boot_id),
                                                      tagged with the new device key
    derive the keys, verify the tag
    (fails: the device holds another key)
    CMD_CONFIG (seq 1, host key)    ------------->    verifies: the session is established and bound to
                                                      this peer; outputs go safe; configuring state

:class:`HostSession` is the host end (used by :class:`~micro_platform_hw.drivers.link.LinkDriver`),
:class:`DeviceSessions` the device end (used by
:class:`~micro_platform_hw.emulator.DeviceEmulator`, and the reference for firmware). A pending
session never disturbs the established one: only a frame authenticated with the new session's host
key replaces it, so HELLOs from anyone cannot knock the host off.
"""  # noqa: E501

from __future__ import annotations

import secrets
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Hashable

from micro_platform_control.errors import HardwareError
from micro_platform_hw import protocol as P
from micro_platform_hw.link_crypto import NONCE_SIZE, LinkKey, ReplayWindow, session_keys

__all__ = ['HandshakeError', 'HostSession', 'DeviceSessions', 'Received', 'MAX_PENDING']

#: Pending (half-open) sessions a device keeps, one per peer address, oldest evicted first.
MAX_PENDING = 4


class HandshakeError(HardwareError):
    """The device answered the handshake but could not prove it holds our key (or the reverse)."""


def _random_u32_nonzero() -> int:
    return secrets.randbelow(0xFFFFFFFF) + 1


@dataclass
class _Keys:
    session_id: int
    tx: bytes
    rx: bytes
    rx_window: ReplayWindow = field(default_factory=ReplayWindow)
    tx_seq: int = 0

    def next_seq(self) -> int:
        self.tx_seq += 1
        if self.tx_seq > 0xFFFFFFFF:
            raise HardwareError('link session: sequence numbers exhausted; open a new session')
        return self.tx_seq


class HostSession:
    """Host end of one link: ``hello()`` -> ``accept_challenge(frame)`` -> ``seal``/``open``
    frames.

    A new ``hello()`` starts a new session (new nonce); until its challenge is accepted the
    previous keys stay in use. ``boot_id`` is the device's power-up id of the current session;
    ``previous_boot_id`` the one before (they differ after a device restart).
    """

    def __init__(self, key: LinkKey) -> None:
        self.key = key
        self._host_nonce: bytes | None = None
        self._keys: _Keys | None = None
        self.boot_id: int | None = None
        self.previous_boot_id: int | None = None
        self.sessions_opened = 0

    @property
    def established(self) -> bool:
        """True once a challenge was accepted."""
        return self._keys is not None

    @property
    def session_id(self) -> int:
        """Current session id (0 before the first handshake)."""
        return 0 if self._keys is None else self._keys.session_id

    def hello(self, *, host_time_us: int) -> bytes:
        """A HELLO frame with a fresh nonce (remembered for :meth:`accept_challenge`)."""
        self._host_nonce = secrets.token_bytes(NONCE_SIZE)
        return P.encode(P.Hello(self._host_nonce), seq=0, host_time_us=host_time_us, key=None)

    def accept_challenge(self, frame: bytes) -> bool:
        """Take a CHALLENGE answering our latest HELLO.

        Returns False for a frame that is not such a challenge (another type, a stale nonce: ignore
        it).

        Raises
        ------
        HandshakeError
            If the challenge answers our nonce but its tag does not verify with our key.
        """
        try:
            header = P.peek(frame)
        except P.ProtocolError:
            return False
        if header.msg_type is not P.MsgType.CHALLENGE or self._host_nonce is None:
            return False
        body = frame[P.HEADER_SIZE : P.HEADER_SIZE + 2 * NONCE_SIZE + 4]
        host_nonce, device_nonce = body[:NONCE_SIZE], body[NONCE_SIZE : 2 * NONCE_SIZE]
        if host_nonce != self._host_nonce:
            return False
        boot_id = int.from_bytes(body[2 * NONCE_SIZE :], 'little')
        tx, rx = session_keys(
            self.key.secret,
            host_nonce=host_nonce,
            device_nonce=device_nonce,
            session_id=header.session_id,
            boot_id=boot_id,
        )
        try:
            P.decode(frame, key=rx)
        except P.ProtocolError:
            raise HandshakeError(
                'the device answered the handshake, but its answer does not verify with the link '
                'key '
                f'{self.key.source} (fingerprint {self.key.fingerprint}): the device holds a '
                'different key; '
                'install the same key file on both ends'
            ) from None
        keys = _Keys(header.session_id, tx, rx)
        keys.rx_window.accept(header.seq)
        self._keys = keys
        self._host_nonce = None
        self.previous_boot_id, self.boot_id = self.boot_id, boot_id
        self.sessions_opened += 1
        return True

    def seal(self, payload: P.Payload, *, host_time_us: int) -> tuple[int, bytes]:
        """``(seq, frame)`` for ``payload`` in the current session."""
        if self._keys is None:
            raise HardwareError('link session: no session (handshake first)')
        seq = self._keys.next_seq()
        return seq, P.encode(
            payload,
            seq=seq,
            host_time_us=host_time_us,
            session_id=self._keys.session_id,
            key=self._keys.tx,
        )

    def open(self, frame: bytes) -> P.Message:
        """Authenticate and decode a device frame of the current session.

        Raises
        ------
        ProtocolError
            reason short/magic/version/type/length (malformed), session (another session), tag
            (forged or damaged), replay (seen before), late/old (reordered or far behind).
        """
        header = P.peek(frame)
        keys = self._keys
        if keys is None or header.session_id != keys.session_id:
            raise P.ProtocolError(
                'session',
                f'frame of session 0x{header.session_id:08x}, current 0x{self.session_id:08x}',
            )
        verdict = keys.rx_window.classify(header.seq)
        if verdict != 'new':
            raise P.ProtocolError(
                verdict, f'reply seq {header.seq}, newest {keys.rx_window.highest}'
            )
        msg = P.decode(frame, key=keys.rx)
        keys.rx_window.accept(header.seq)
        return msg


@dataclass(frozen=True)
class Received:
    """What :meth:`DeviceSessions.receive` made of one frame.

    ``verdict``: ``ok`` (authenticated, newest: act on ``message``), ``hello`` (answer with
    ``reply``), or why it was dropped: ``malformed``, ``no_session``, ``wrong_peer``, ``tag``,
    ``replay``, ``late``, ``old``, ``direction``. ``new_session``: this frame established a new
    session (the device must go to its safe, unconfigured state before acting on it).
    """

    verdict: str
    message: P.Message | None = None
    reply: bytes | None = None
    new_session: bool = False


class DeviceSessions:
    """Device end: the established session (bound to its peer) and the pending ones (one per
    peer)."""

    def __init__(self, key: LinkKey, *, boot_id: int | None = None) -> None:
        self.key = key
        self.boot_id = _random_u32_nonzero() if boot_id is None else int(boot_id)
        self.current: _Keys | None = None
        self.peer: Hashable | None = None
        self._pending: OrderedDict[Hashable, _Keys] = OrderedDict()

    def receive(self, frame: bytes, peer: Hashable) -> Received:
        """Classify and authenticate one received frame from ``peer`` (any hashable address)."""
        try:
            header = P.peek(frame)
        except P.ProtocolError:
            return Received('malformed')
        if header.msg_type is P.MsgType.HELLO:
            return self._hello(frame, peer, header)
        if header.msg_type in (P.MsgType.RSP_STATE, P.MsgType.CHALLENGE):
            return Received('direction')
        keys = None
        promote = False
        if self.current is not None and header.session_id == self.current.session_id:
            if peer != self.peer:
                return Received('wrong_peer')
            keys = self.current
        else:
            pending = self._pending.get(peer)
            if pending is not None and pending.session_id == header.session_id:
                keys, promote = pending, True
        if keys is None:
            return Received('no_session')
        verdict = keys.rx_window.classify(header.seq)
        if verdict in ('replay', 'old'):
            return Received(verdict)
        try:
            msg = P.decode(frame, key=keys.rx)
        except P.ProtocolError:
            return Received('tag')
        keys.rx_window.accept(header.seq)
        if promote:
            del self._pending[peer]
            self.current, self.peer = keys, peer
        if verdict == 'late':
            return Received('late')
        return Received('ok', msg, new_session=promote)

    def _hello(self, frame: bytes, peer: Hashable, header: P.Header) -> Received:
        try:
            hello = P.decode(frame, key=None).payload
        except P.ProtocolError:
            return Received('malformed')
        assert isinstance(hello, P.Hello)
        device_nonce = secrets.token_bytes(NONCE_SIZE)
        session_id = _random_u32_nonzero()
        k_h2d, k_d2h = session_keys(
            self.key.secret,
            host_nonce=hello.host_nonce,
            device_nonce=device_nonce,
            session_id=session_id,
            boot_id=self.boot_id,
        )
        keys = _Keys(session_id, tx=k_d2h, rx=k_h2d)
        self._pending.pop(peer, None)
        self._pending[peer] = keys
        while len(self._pending) > MAX_PENDING:
            self._pending.popitem(last=False)
        reply = P.encode(
            P.Challenge(hello.host_nonce, device_nonce, self.boot_id),
            seq=keys.next_seq(),
            host_time_us=header.host_time_us,
            session_id=session_id,
            key=keys.tx,
        )
        return Received('hello', reply=reply)

    def seal(self, payload: P.Payload, *, host_time_us: int) -> bytes:
        """A device frame in the established session."""
        if self.current is None:
            raise HardwareError('device session: no established session')
        return P.encode(
            payload,
            seq=self.current.next_seq(),
            host_time_us=host_time_us,
            session_id=self.current.session_id,
            key=self.current.tx,
        )

    def reboot(self) -> None:
        """Forget every session and draw a new boot id (a power cycle)."""
        self.current = None
        self.peer = None
        self._pending.clear()
        self.boot_id = _random_u32_nonzero()
