"""MAVLink 2 message signing: the timestamp clock and the incoming-signature check (pure, no pymavlink).

What the mavlink.io guide ("Message Signing", "Timestamp Handling") asks, done the way
the C library (and so PX4) does it:

- The outgoing timestamp is the clock in 10 µs units since 2015-01-01 00:00:00 UTC,
  never decreasing (at least one more than the last one used), and it adopts a newer
  timestamp seen on a *validly signed* incoming packet.
- An incoming signed packet is checked in this order: the signature (SHA-256 of key +
  frame up to the signature's timestamp, first 48 bits), then its timestamp against the
  stream (link id, system, component) it belongs to: newer than that stream's last one,
  or, for a stream not seen before, not more than one minute behind our timestamp.
  Only a packet that passed both updates anything. pymavlink records the stream's
  timestamp *before* it checks the signature, so one forged packet (no key needed) with
  timestamp 2^48 - 1 would lock a ground station out; hence this module.
- One `SigningState` (one table of streams) serves every link, as PX4 shares one
  `mavlink_signing_streams_t` across its instances: a packet captured on one link and
  replayed on another is a replay. Each link signs with its own link id.

`clock` is the wall clock (s since the Unix epoch), injectable for tests.

The key file (`signing_key_from_file`, the one reader of key files: the daemon, the Docker health
check, and the SITL should it sign) must be private, as ssh requires of a private key: a file we own
that the group or others may read or write (any of mode 0o077) is refused, naming the file, its mode
and the fix (`chmod 600 FILE`); a file someone else owns (e.g. root:attctl 0640, read through the
group) is refused when *others* may read or write it. As ssh does, a symlink is followed and the file
it leads to is checked (the mode of the opened file, fstat: no race between check and read); it must be
a regular file of at most `MAX_KEY_FILE_BYTES`. Error messages never quote the key's bytes.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import stat
import time
from collections.abc import Callable
from pathlib import Path

#: The MAVLink signing epoch (2015-01-01 00:00:00 UTC) in Unix seconds.
EPOCH_2015 = 1420070400
#: A new stream is accepted when its timestamp is at most this far behind ours (one minute, 10 µs units).
NEW_STREAM_WINDOW = 6_000_000
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAX_TIMESTAMP = (1 << 48) - 1
#: Largest key file read (bytes): 32 raw bytes, 64 hex digits or a passphrase.
MAX_KEY_FILE_BYTES = 4096


class KeyFileError(ValueError):
    """The signing key file cannot be used; the message names the file, the problem and the fix."""


def timestamp_of(wall_time: float) -> int:
    """Signing time of a Unix wall time (s): 10 µs units since 2015-01-01."""
    return max(0, int((wall_time - EPOCH_2015) * 100_000))


def signature_fields(frame: bytes) -> tuple[int, int] | None:
    """(link id, timestamp) of a signed MAVLink 2 frame, None when the frame is not signed."""
    if len(frame) < 12 + SIGNATURE_LEN or frame[0] != 0xFD or not frame[2] & IFLAG_SIGNED:
        return None
    return frame[-13], int.from_bytes(frame[-12:-6], "little")


class SigningState:
    """The key, our timestamp and the table of seen streams, shared by all links (module docstring).

    Counters: `accepted`, `bad_signature`, `replayed` (not newer than its stream), `stale` (a new
    stream more than a minute old).
    """

    def __init__(self, key: bytes, clock: Callable[[], float] = time.time) -> None:
        if len(key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
        self.key = bytes(key)
        self.clock = clock
        self.timestamp = 0  # the last timestamp we used or adopted
        self.streams: dict[tuple[int, int, int], int] = {}
        self.accepted = self.bad_signature = self.replayed = self.stale = 0

    def current(self) -> int:
        """Our timestamp now (the clock, or a newer one adopted), without using it up."""
        return max(self.timestamp, min(timestamp_of(self.clock()), MAX_TIMESTAMP))

    def next_timestamp(self) -> int:
        """The timestamp for the next outgoing packet: the clock, and always above the last one."""
        ts = max(self.timestamp + 1, min(timestamp_of(self.clock()), MAX_TIMESTAMP))
        self.timestamp = min(ts, MAX_TIMESTAMP)
        return self.timestamp

    def sign(self, unsigned_frame_with_flag: bytes, link_id: int) -> bytes:
        """Append the 13-byte signature to a frame whose header already has the signed flag and whose
        CRC covers that header."""
        head = bytes(unsigned_frame_with_flag) + bytes([link_id & 0xFF]) + \
            self.next_timestamp().to_bytes(6, "little")
        return head + hashlib.sha256(self.key + head).digest()[:6]

    def verify(self, frame: bytes, sysid: int, compid: int) -> str:
        """Check one received frame: 'unsigned', 'signed' (valid and fresh: the stream's timestamp and ours
        are updated), or the reason it was refused ('bad_signature', 'replayed', 'stale'), which changes
        nothing but a counter."""
        fields = signature_fields(frame)
        if fields is None:
            return "unsigned"
        link_id, ts = fields
        if hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6] != bytes(frame[-6:]):
            self.bad_signature += 1
            return "bad_signature"
        stream = (link_id, sysid, compid)
        last = self.streams.get(stream)
        if last is not None and ts <= last:
            self.replayed += 1
            return "replayed"
        if last is None and ts + NEW_STREAM_WINDOW < self.current():
            self.stale += 1
            return "stale"
        self.streams[stream] = ts
        if ts > self.timestamp:
            self.timestamp = ts
        self.accepted += 1
        return "signed"


def _too_open(st: os.stat_result) -> bool:
    """Whether a key file with this status is readable or writable by anyone but its owner (and, for a file
    someone else owns, its group): see the module docstring."""
    if st.st_uid == os.geteuid():
        return bool(st.st_mode & 0o077)
    return bool(st.st_mode & 0o007)


def read_private_file(path: str | Path, what: str = "signing key file") -> bytes:
    """The bytes of a secret file, after checking (on the opened file) that it is a regular file of at most
    MAX_KEY_FILE_BYTES that only its owner can read or write (module docstring). OSError when it cannot be
    opened; KeyFileError naming the file, the problem and the fix otherwise."""
    p = Path(path)
    shown = f"{p} (a link to {os.path.realpath(p)})" if p.is_symlink() else str(p)
    fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise KeyFileError(f"{what} {shown}: not a regular file")
        if _too_open(st):
            mode = stat.S_IMODE(st.st_mode)
            raise KeyFileError(
                f"{what} {shown}: permissions {mode:04o} are too open: the key must not be readable or "
                f"writable by {'group or others' if st.st_uid == os.geteuid() else 'others'} "
                f"(any local user could sign commands with it); make it private to its owner: "
                f"chmod 600 {shlex.quote(str(p))}")
        data = b""
        while len(data) <= MAX_KEY_FILE_BYTES:
            chunk = os.read(fd, MAX_KEY_FILE_BYTES + 1 - len(data))
            if not chunk:
                break
            data += chunk
    finally:
        os.close(fd)
    if len(data) > MAX_KEY_FILE_BYTES:
        raise KeyFileError(f"{what} {shown}: larger than {MAX_KEY_FILE_BYTES} bytes (32 raw bytes, 64 hex "
                           f"digits or a passphrase expected)")
    return data


def signing_key_from_file(path: str | Path) -> bytes:
    """The 32-byte signing key from a private file (`read_private_file`: a key file others can read is
    refused): 32 raw bytes, 64 hex digits, or a passphrase (hashed with SHA-256, as MAVProxy's
    `signing setup PASSPHRASE` does). OSError when it cannot be read, KeyFileError when it is unusable."""
    raw = read_private_file(path)
    if len(raw) == 32:
        return raw
    try:
        text = raw.decode("utf-8", errors="strict").strip()
    except UnicodeDecodeError:
        raise KeyFileError(f"signing key file {path}: neither 32 raw bytes ({len(raw)} bytes) nor text "
                           f"(64 hex digits or a UTF-8 passphrase)") from None
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    if not text:
        raise KeyFileError(f"signing key file {path} is empty")
    return hashlib.sha256(text.encode()).digest()
