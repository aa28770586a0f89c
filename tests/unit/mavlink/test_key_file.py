"""attctl.mavlink.signing's key file reader (issue 24, finding 4): a signing key others can read or write is
refused as ssh refuses such a private key, naming the file, its mode and `chmod 600`; a private one works."""

from __future__ import annotations

import hashlib
import os
import threading
from pathlib import Path

import pytest

from attctl.mavlink.signing import MAX_KEY_FILE_BYTES, KeyFileError, signing_key_from_file

KEY = bytes(range(32))


def _key(tmp_path: Path, mode: int, data: bytes = KEY, name: str = "key.bin") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    os.chmod(p, mode)
    return p


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o602, 0o620, 0o666, 0o744], ids=oct)
def test_key_readable_or_writable_by_group_or_others_is_refused(tmp_path: Path, mode: int) -> None:
    p = _key(tmp_path, mode)
    with pytest.raises(KeyFileError) as exc:
        signing_key_from_file(p)
    msg = str(exc.value)
    assert str(p) in msg and f"{mode & 0o777:04o}" in msg and f"chmod 600 {p}" in msg, msg
    assert KEY.hex() not in msg and repr(KEY) not in msg  # the key is never quoted


@pytest.mark.parametrize("mode", [0o600, 0o400, 0o700], ids=oct)
def test_private_key_is_read(tmp_path: Path, mode: int) -> None:
    assert signing_key_from_file(_key(tmp_path, mode)) == KEY


def test_hex_and_passphrase_forms_still_work_when_private(tmp_path: Path) -> None:
    assert signing_key_from_file(_key(tmp_path, 0o600, KEY.hex().encode() + b"\n", "hex")) == KEY
    phrase = _key(tmp_path, 0o600, b"my long passphrase\n", "phrase")
    assert signing_key_from_file(phrase) == hashlib.sha256(b"my long passphrase").digest()


def test_symlink_is_followed_and_its_target_checked(tmp_path: Path) -> None:
    """As ssh: a link to a private key works (the opened file's mode is what counts), a link to a key others
    can read is refused, the message naming the link and where it leads."""
    good = tmp_path / "good.lnk"
    good.symlink_to(_key(tmp_path, 0o600, name="private.bin"))
    assert signing_key_from_file(good) == KEY
    bad = tmp_path / "bad.lnk"
    target = _key(tmp_path, 0o644, name="open.bin")
    bad.symlink_to(target)
    with pytest.raises(KeyFileError, match="0644") as exc:
        signing_key_from_file(bad)
    assert str(bad) in str(exc.value) and str(target) in str(exc.value) and "chmod 600" in str(exc.value)


def test_not_a_regular_file_is_refused_without_blocking(tmp_path: Path) -> None:
    """A FIFO at the key path: refused at once (opened non-blocking), not a read that waits forever."""
    fifo = tmp_path / "key.fifo"
    os.mkfifo(fifo, 0o600)
    result: list[BaseException | bytes] = []

    def read() -> None:
        try:
            result.append(signing_key_from_file(fifo))
        except BaseException as exc:
            result.append(exc)

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(30)
    assert not t.is_alive(), "reading a FIFO key file blocked"
    assert isinstance(result[0], KeyFileError) and "not a regular file" in str(result[0])
    with pytest.raises(KeyFileError, match="not a regular file"):
        signing_key_from_file("/dev/null")


def test_oversized_and_binary_key_files_are_refused_without_quoting_them(tmp_path: Path) -> None:
    big = _key(tmp_path, 0o600, b"x" * (MAX_KEY_FILE_BYTES + 1), "big")
    with pytest.raises(KeyFileError, match=f"larger than {MAX_KEY_FILE_BYTES} bytes"):
        signing_key_from_file(big)
    binary = _key(tmp_path, 0o600, b"\xff\xfe" + KEY, "bin")
    with pytest.raises(KeyFileError, match="neither 32 raw bytes") as exc:
        signing_key_from_file(binary)
    assert "0xff" not in str(exc.value)
    with pytest.raises(KeyFileError, match="empty"):
        signing_key_from_file(_key(tmp_path, 0o600, b"\n", "empty"))
    with pytest.raises(FileNotFoundError):
        signing_key_from_file(tmp_path / "missing")


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to give the file to another user")
def test_key_owned_by_another_user_may_be_group_readable_but_not_world_readable(tmp_path: Path) -> None:
    """root:attctl 0640 read through the group is a deployment pattern (the daemon's user in the group):
    accepted, as ssh accepts keys it does not own; world-readable is refused even then (stricter than ssh,
    which does not look at keys it does not own)."""
    p = _key(tmp_path, 0o640)
    os.chown(p, 65534, -1)
    assert signing_key_from_file(p) == KEY
    os.chmod(p, 0o644)
    with pytest.raises(KeyFileError, match="0644.*by others.*chmod 600"):
        signing_key_from_file(p)
