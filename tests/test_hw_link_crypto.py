"""HKDF-SHA256 (RFC 5869 vectors), session keys, the replay window and the key file rules."""

from __future__ import annotations

import os
import stat

import pytest

from micro_platform_hw.link_crypto import (
    KeyFileError,
    LinkKey,
    ReplayWindow,
    frame_tag,
    hkdf_expand,
    hkdf_extract,
    load_key_file,
    main,
    session_keys,
    write_new_key,
)

# RFC 5869 appendix A, test cases 1-3 (SHA-256): IKM, salt, info, L, PRK, OKM
RFC5869 = [
    (
        bytes([0x0B] * 22),
        bytes(range(13)),
        bytes(range(0xF0, 0xFA)),
        42,
        '077709362c2e32df0ddc3f0dc47bba6390b6c73bb50f9c3122ec844ad7c2b3e5',
        '3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf34007208d5b887185865',
    ),
    (
        bytes(range(0x50)),
        bytes(range(0x60, 0xB0)),
        bytes(range(0xB0, 0x100)),
        82,
        '06a6b88c5853361a06104c9ceb35b45cef760014904671014a193f40c15fc244',
        'b11e398dc80327a1c8e7f78c596a49344f012eda2d4efad8a050cc4c19afa97c59045a99cac7827271cb41c65e590e09da3275600c2f'
        '09b8367793a9aca3db71cc30c58179ec3e87c14c01d5c1f3434f1d87',
    ),
    (
        bytes([0x0B] * 22),
        b'',
        b'',
        42,
        '19ef24a32c717b167f33a91d6f648bdf96596776afdb6377ac434c1c293ccb04',
        '8da4e775a563c18f715f802a063c5a31b8a11f5c5ee1879ec3454e5f3c738d2d9d201395faa4b61a96c8',
    ),
]


@pytest.mark.parametrize('ikm, salt, info, length, prk, okm', RFC5869)
def test_hkdf_rfc5869_vectors(
    ikm: bytes, salt: bytes, info: bytes, length: int, prk: str, okm: str
) -> None:
    """Extract and expand give the RFC's PRK and OKM exactly."""
    p = hkdf_extract(salt, ikm)
    assert p.hex() == prk
    assert hkdf_expand(p, info, length).hex() == okm


def test_hkdf_matches_an_independent_library_and_rejects_bad_lengths() -> None:
    """Same output as cryptography's HKDF for the session-key inputs; L outside 1..8160 is
    refused."""
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.kdf.hkdf import HKDF

    psk, hn, dn = b'k' * 32, b'h' * 16, b'd' * 16
    tx, rx = session_keys(
        psk, host_nonce=hn, device_nonce=dn, session_id=0x01020304, boot_id=0xA0B0C0D0
    )
    info = b'micro-platform link v2 session keys' + bytes([4, 3, 2, 1, 0xD0, 0xC0, 0xB0, 0xA0])
    ref = HKDF(algorithm=hashes.SHA256(), length=64, salt=hn + dn, info=info).derive(psk)
    assert tx + rx == ref and tx != rx
    for bad in (0, 255 * 32 + 1):
        with pytest.raises(ValueError, match='HKDF length'):
            hkdf_expand(b'x' * 32, b'', bad)


def test_frame_tag_is_truncated_hmac_sha256() -> None:
    """RFC 4231 test case 2 (key 'Jefe'): the tag is the first 16 bytes of its HMAC-SHA256."""
    assert (
        frame_tag(b'Jefe', b'what do ya want for nothing?').hex()
        == '5bdcc146bf60754e6a042426089575c7'
    )


def test_replay_window_exact_sequence() -> None:
    """new / replay / late / old, and accept() moving the window (size 4)."""
    w = ReplayWindow(size=4)
    assert w.classify(0) == 'old' and w.classify(1) == 'new'
    w.accept(1)
    assert w.classify(1) == 'replay'
    w.accept(5)  # 2, 3, 4 skipped
    assert [w.classify(s) for s in (1, 2, 3, 4, 5, 6)] == [
        'old',
        'late',
        'late',
        'late',
        'replay',
        'new',
    ]
    w.accept(3)
    assert w.classify(3) == 'replay' and w.classify(4) == 'late'
    w.accept(100)
    assert w.classify(97) == 'late' and w.classify(96) == 'old' and w.classify(100) == 'replay'


def test_key_file_mode_and_format(tmp_path) -> None:  # noqa: ANN001
    """new-key writes 0600 hex; a group/other-readable file, a missing one and garbage are refused
    with the path named and never the key; repr shows only a fingerprint."""
    path = tmp_path / 'link.key'
    key = write_new_key(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_key_file(path).secret == key.secret and len(key.secret) == 32
    assert key.secret.hex() not in repr(key) and key.fingerprint in repr(key)
    with pytest.raises(KeyFileError, match='exists'):
        write_new_key(path)
    os.chmod(path, 0o644)
    with pytest.raises(
        KeyFileError, match=r'mode 0644: others can read it; run "chmod 600'
    ) as info:
        load_key_file(path)
    assert key.secret.hex() not in str(info.value)
    with pytest.raises(KeyFileError, match='No such file'):
        load_key_file(tmp_path / 'absent.key')
    with pytest.raises(KeyFileError, match='is empty'):
        load_key_file('')
    bad = tmp_path / 'bad.key'
    bad.write_text('not hex\n')
    os.chmod(bad, 0o600)
    with pytest.raises(KeyFileError, match='hex digits'):
        load_key_file(bad)
    short = tmp_path / 'short.key'
    short.write_text('00' * 8)
    os.chmod(short, 0o600)
    with pytest.raises(KeyFileError, match='need at least 16'):
        load_key_file(short)
    with pytest.raises(KeyFileError):
        LinkKey(b'x' * 4)


def test_key_cli(tmp_path, capsys) -> None:  # noqa: ANN001
    """`link_key new-key` then `check` print the same fingerprint; check of an open file exits
    2."""
    path = str(tmp_path / 'k')
    assert main(['new-key', path]) == 0
    fp = capsys.readouterr().out.split()[-1]
    assert main(['check', path]) == 0 and capsys.readouterr().out.split()[-1] == fp
    os.chmod(path, 0o640)
    assert main(['check', path]) == 2 and 'chmod 600' in capsys.readouterr().err
