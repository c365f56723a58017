"""Cryptographic pieces of link protocol v2 (standard library only: ``hmac``, ``hashlib``,
``secrets``).

- :func:`hkdf_extract` / :func:`hkdf_expand` / :func:`hkdf`: HKDF-SHA256 exactly as RFC 5869
  section 2 (tested against the RFC's appendix A vectors),

      PRK = HMAC-Hash(salt, IKM)                                  (2.2, salt = HashLen zeros if absent)
      T(0) = empty, T(i) = HMAC-Hash(PRK, T(i-1) | info | i)      (2.3, i as one octet)
      OKM = first L octets of T(1) | T(2) | ...

- :func:`session_keys`: the two per-session keys (host->device, device->host) from the pre-shared
  key and the handshake values (``docs/hw_protocol.md``, "Session keys");
- :func:`frame_tag`: the truncated HMAC-SHA256 tag on every frame, :func:`tags_equal` its
  constant-time comparison;
- :class:`ReplayWindow`: the anti-replay window over sequence numbers (RFC 4303 section 3.4.3
  style);
- :class:`LinkKey` and :func:`load_key_file`: the pre-shared key, read from a file that only its
  owner may read (mode 0600 or stricter); the key bytes never appear in ``repr``, logs or messages.

``python -m micro_platform_hw.link_crypto new-key PATH`` writes a fresh 256-bit key (mode 0600).
"""  # noqa: E501

from __future__ import annotations

import argparse
import hashlib
import hmac
import os
import secrets
import stat
import struct
import sys
from pathlib import Path

from micro_platform_control.errors import HardwareError

__all__ = [
    'HASH_LEN',
    'TAG_SIZE',
    'NONCE_SIZE',
    'KEY_MIN_BYTES',
    'hkdf_extract',
    'hkdf_expand',
    'hkdf',
    'session_keys',
    'frame_tag',
    'tags_equal',
    'ReplayWindow',
    'LinkKey',
    'load_key_file',
    'write_new_key',
    'KeyFileError',
    'main',
]

HASH_LEN = 32  # SHA-256 output (octets)
TAG_SIZE = 16  # truncated tag on every frame (128 bits)
NONCE_SIZE = 16  # host and device nonces (128 bits each)
KEY_MIN_BYTES = 16  # shortest pre-shared key accepted (128 bits); new keys are 32 bytes
#: HKDF ``info`` prefix of the session keys (binds them to this protocol and version).
SESSION_INFO = b'micro-platform link v2 session keys'


class KeyFileError(HardwareError):
    """The pre-shared key file is missing, readable by others, or malformed."""


# ------------------------------------------------------------------------------------------- HKDF
def hkdf_extract(salt: bytes, ikm: bytes) -> bytes:
    """RFC 5869 2.2: ``PRK = HMAC-SHA256(salt, IKM)``; an empty salt means HashLen zero octets."""
    return hmac.new(salt or bytes(HASH_LEN), ikm, hashlib.sha256).digest()


def hkdf_expand(prk: bytes, info: bytes, length: int) -> bytes:
    """RFC 5869 2.3: ``T(i) = HMAC-SHA256(PRK, T(i-1) | info | i)``, OKM = first ``length`` octets.

    Raises
    ------
    ValueError
        If ``length`` is not in 1..255 * HashLen (the RFC's limit).
    """
    if not 0 < length <= 255 * HASH_LEN:
        raise ValueError(f'HKDF length must be in 1..{255 * HASH_LEN}, got {length}')
    okm = bytearray()
    block = b''
    for i in range(1, -(-length // HASH_LEN) + 1):
        block = hmac.new(prk, block + info + bytes([i]), hashlib.sha256).digest()
        okm += block
    return bytes(okm[:length])


def hkdf(ikm: bytes, *, salt: bytes, info: bytes, length: int) -> bytes:
    """Extract-then-expand (RFC 5869 section 2)."""
    return hkdf_expand(hkdf_extract(salt, ikm), info, length)


def session_keys(
    psk: bytes, *, host_nonce: bytes, device_nonce: bytes, session_id: int, boot_id: int
) -> tuple[bytes, bytes]:
    """``(k_host_to_device, k_device_to_host)``, 32 bytes each.

    ``OKM = HKDF(IKM = psk, salt = host_nonce | device_nonce, info = SESSION_INFO | session_id |
    boot_id, 64)`` (ids as u32 little-endian); the first half keys the host's frames, the second
    the device's, so that a frame can never be reflected back to its sender.
    """
    info = SESSION_INFO + struct.pack('<II', session_id & 0xFFFFFFFF, boot_id & 0xFFFFFFFF)
    okm = hkdf(psk, salt=host_nonce + device_nonce, info=info, length=2 * HASH_LEN)
    return okm[:HASH_LEN], okm[HASH_LEN:]


def frame_tag(key: bytes, data: bytes) -> bytes:
    """``HMAC-SHA256(key, data)`` truncated to :data:`TAG_SIZE` octets (leftmost, as RFC 2104
    section 5)."""
    return hmac.digest(key, data, 'sha256')[:TAG_SIZE]


def tags_equal(a: bytes, b: bytes) -> bool:
    """Constant-time comparison of two tags."""
    return hmac.compare_digest(a, b)


# ------------------------------------------------------------------------------------------- repla
class ReplayWindow:
    """Anti-replay window over u32 sequence numbers (RFC 4303 3.4.3 style).

    ``classify(seq)`` says what a frame with ``seq`` would be: ``'new'`` (newer than every accepted
    one), ``'late'`` (inside the window, not seen yet), ``'replay'`` (seen) or ``'old'`` (behind
    the window, or 0, which is never sent). Only ``accept(seq)`` changes the window, and the caller
    calls it only after the frame's tag verified, so that forged frames cannot move it. Sequence
    numbers start at 1 in every session and do not wrap within one (a session is re-opened long
    before 2**32 frames).
    """

    def __init__(self, size: int = 64) -> None:
        if not 1 <= size <= 1024:
            raise ValueError(f'replay window size must be in 1..1024, got {size}')
        self.size = size
        self.highest = 0
        self._seen = 0  # bit i set: highest - i was accepted

    def classify(self, seq: int) -> str:
        """``'new'``, ``'late'``, ``'replay'`` or ``'old'`` (see the class docstring)."""
        if seq <= 0 or seq > 0xFFFFFFFF:
            return 'old'
        if seq > self.highest:
            return 'new'
        behind = self.highest - seq
        if behind >= self.size:
            return 'old'
        return 'replay' if (self._seen >> behind) & 1 else 'late'

    def accept(self, seq: int) -> None:
        """Mark ``seq`` as received (after its tag verified)."""
        if seq > self.highest:
            shift = seq - self.highest
            self._seen = (
                ((self._seen << shift) | 1) & ((1 << self.size) - 1) if shift < self.size else 1
            )
            self.highest = seq
        else:
            self._seen |= 1 << (self.highest - seq)


# ------------------------------------------------------------------------------------------- keys
class LinkKey:
    """The pre-shared link key. Its bytes are in :attr:`secret`; ``repr``/``str`` show only the
    source and a short fingerprint (first 4 bytes of SHA-256 of the key), never the key."""

    __slots__ = ('secret', 'source')

    def __init__(self, secret: bytes, *, source: str = '<memory>') -> None:
        if len(secret) < KEY_MIN_BYTES:
            raise KeyFileError(
                f'link key from {source}: {len(secret)} bytes, need at least {KEY_MIN_BYTES}'
            )
        self.secret = bytes(secret)
        self.source = source

    @property
    def fingerprint(self) -> str:
        """First 4 bytes of SHA-256(key), hex (identifies a key without revealing it)."""
        return hashlib.sha256(self.secret).hexdigest()[:8]

    def __repr__(self) -> str:
        return f'LinkKey(source={self.source!r}, fingerprint={self.fingerprint})'

    __str__ = __repr__


def load_key_file(path: str | os.PathLike[str]) -> LinkKey:
    """Read a link key: one line of hex digits (at least 32, i.e. 16 bytes); the file must be a
    regular file that group and others cannot read or write (mode 0600 or 0400).

    Raises
    ------
    KeyFileError
        Naming the file and what to do (never quoting its content).
    """
    p = Path(path).expanduser()
    if not str(path):
        raise KeyFileError(
            'link_key_file is empty: the link needs a pre-shared key; create one with '
            '"python -m micro_platform_hw.link_crypto new-key PATH" and give the device the same '
            'key'
        )
    try:
        st = p.stat()
    except OSError as exc:
        raise KeyFileError(
            f'link key file {p}: {exc.strerror}; create one with '
            f'"python -m micro_platform_hw.link_crypto new-key {p}"'
        ) from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f'link key file {p} is not a regular file')
    if st.st_mode & 0o077:
        raise KeyFileError(
            f'link key file {p} has mode {stat.S_IMODE(st.st_mode):04o}: others can read it; '
            f'run "chmod 600 {p}" (and consider the key exposed: make a new one)'
        )
    try:
        text = p.read_text(encoding='ascii').strip()
        secret = bytes.fromhex(text)
    except (OSError, UnicodeDecodeError, ValueError):
        raise KeyFileError(
            f'link key file {p}: expected one line of hex digits '
            f'(at least {2 * KEY_MIN_BYTES}), the format "new-key" writes'
        ) from None
    return LinkKey(secret, source=str(p))


def write_new_key(path: str | os.PathLike[str], *, nbytes: int = 32) -> LinkKey:
    """Create ``path`` (mode 0600, must not exist) holding a new random key; returns it."""
    p = Path(path).expanduser()
    secret = secrets.token_bytes(nbytes)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f'link key file {p} exists; refusing to overwrite it') from None
    except OSError as exc:
        raise KeyFileError(f'link key file {p}: {exc.strerror}') from None
    with os.fdopen(fd, 'w', encoding='ascii') as fh:
        fh.write(secret.hex() + '\n')
    os.chmod(p, 0o600)  # in case the umask or the file system widened it
    return LinkKey(secret, source=str(p))


def main(argv: list[str] | None = None) -> int:
    """``link_key new-key PATH`` / ``link_key check PATH`` (prints the fingerprint, never the
    key)."""
    parser = argparse.ArgumentParser(
        prog='link_key',
        description='Create or check the pre-shared key of the bridge <-> device link. The same '
        'key file goes to the bridge (parameter link_key_file) and to the device (device_emulator '
        '--key-file, '
        'or the board\'s key store).',
    )
    sub = parser.add_subparsers(dest='cmd', required=True)
    new = sub.add_parser(
        'new-key', help='write a new random 256-bit key (mode 0600; refuses to overwrite)'
    )
    new.add_argument('path')
    chk = sub.add_parser('check', help='check mode and format; print the key fingerprint')
    chk.add_argument('path')
    args = parser.parse_args(argv)
    try:
        key = write_new_key(args.path) if args.cmd == 'new-key' else load_key_file(args.path)
    except KeyFileError as exc:
        print(f'link_key: {exc}', file=sys.stderr)
        return 2
    print(f'{key.source}: fingerprint {key.fingerprint}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
