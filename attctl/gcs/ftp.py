"""A read-only MAVLink FTP server for the component-metadata files (mavlink.io services/ftp.html; PX4's
src/modules/mavlink/mavlink_ftp.cpp for the behaviour ground stations expect).

What it serves: the files it was given (attctl.gcs.metadata: general.json, parameter.json), bytes in memory.
A path names one of them exactly ("/general.json" or "general.json"); anything else is FileNotFound, so no
path can reach outside them (there is no file system behind it). Every request that would write
(CreateFile, WriteFile, RemoveFile, CreateDirectory, RemoveDirectory, OpenFileWO, TruncateFile, Rename) is
refused with FileProtected.

Payload (251 bytes): seq u16, session u8, opcode u8, size u8, req_opcode u8, burst_complete u8, padding u8,
offset u32, data[239]. A reply has seq + 1, the request's opcode in req_opcode, ACK (128) or NAK (129; data[0]
the error) — as PX4's MavlinkFTP::_process_request.

Sessions (bounded): one per peer (link, address, system, component), session id 0 as PX4 gives it; a new
OpenFileRO of the same peer replaces its session (clients download one file at a time; MAVSDK always sends
session 0); at most MAX_SESSIONS in all; a session unused for SESSION_IDLE_S expires. Only the link's remote
and its admitted peers (a ground station's HEARTBEAT) may open one: a stranger gets NAK Fail, so a flood of
spoofed addresses cannot hold the sessions. Listing, CRC32 and None need no session.

BurstReadFile (PX4's MavlinkFTP::send stream, reduced): data packets from the offset, each 239 bytes, at most
BURST_PACKETS per request and only while the link's byte budget has room for another; the last packet of a
burst that stops before the end carries burst_complete (the client asks for the next burst); at the end of
the file a NAK EOF follows the last data packet, as PX4 sends it. Every reply goes to the requester only
(`Peer.reply`), charged to the link's budget. `now` is the monotonic clock (s), as everywhere in attctl.gcs.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

from attctl.gcs.links import Peer
from attctl.gcs.metadata import mavlink_crc32

PAYLOAD_LEN, HEADER_LEN, MAX_DATA = 251, 12, 239
(OP_NONE, OP_TERMINATE_SESSION, OP_RESET_SESSIONS, OP_LIST_DIRECTORY, OP_OPEN_FILE_RO, OP_READ_FILE, OP_CREATE_FILE,
 OP_WRITE_FILE, OP_REMOVE_FILE, OP_CREATE_DIRECTORY, OP_REMOVE_DIRECTORY, OP_OPEN_FILE_WO, OP_TRUNCATE_FILE,
 OP_RENAME, OP_CALC_FILE_CRC32, OP_BURST_READ_FILE) = range(16)
ACK, NAK = 128, 129
(ERR_NONE, ERR_FAIL, ERR_FAIL_ERRNO, ERR_INVALID_DATA_SIZE, ERR_INVALID_SESSION, ERR_NO_SESSIONS_AVAILABLE, ERR_EOF,
 ERR_UNKNOWN_COMMAND, ERR_FILE_EXISTS, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND) = range(11)
WRITE_OPS = frozenset({OP_CREATE_FILE, OP_WRITE_FILE, OP_REMOVE_FILE, OP_CREATE_DIRECTORY, OP_REMOVE_DIRECTORY,
                       OP_OPEN_FILE_WO, OP_TRUNCATE_FILE, OP_RENAME})
#: Sessions in all (one per peer), and seconds after which an unused one expires.
MAX_SESSIONS, SESSION_IDLE_S = 8, 5.0
#: Data packets one BurstReadFile request gets at most (239 B each: ~3.8 kB of file).
BURST_PACKETS = 16
#: Bytes of one FILE_TRANSFER_PROTOCOL frame on the wire at most (MAVLink 2: 10 + 254 + 2, signed + 13).
FRAME_BYTES = 279
#: Entry type of a file in a ListDirectory reply.
DIRENT_FILE = "F"


@dataclass(frozen=True)
class Request:
    """One decoded FTP payload."""

    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: bool
    offset: int
    data: bytes

    @classmethod
    def parse(cls, payload: bytes) -> Request:
        pl = bytes(payload)[:PAYLOAD_LEN].ljust(PAYLOAD_LEN, b"\0")
        return cls(int.from_bytes(pl[0:2], "little"), pl[2], pl[3], pl[4], pl[5], bool(pl[6]),
                   int.from_bytes(pl[8:12], "little"), pl[HEADER_LEN:])

    def path(self) -> str | None:
        """The path in data[:size] (to its first NUL), or None when it is not ASCII."""
        raw = self.data[: min(self.size, MAX_DATA)].split(b"\0", 1)[0]
        try:
            return raw.decode("ascii")
        except UnicodeDecodeError:
            return None


def frame(seq: int, session: int, opcode: int, req_opcode: int, data: bytes = b"", offset: int = 0,
          burst_complete: bool = False) -> bytes:
    """A 251-byte FTP payload."""
    if len(data) > MAX_DATA:
        raise ValueError(f"FTP data of {len(data)} bytes: at most {MAX_DATA} fit one payload")
    out = bytearray(PAYLOAD_LEN)
    out[0:2] = (seq % 65536).to_bytes(2, "little")
    out[2], out[3], out[4], out[5], out[6] = session, opcode, len(data), req_opcode, int(burst_complete)
    out[8:12] = (offset % 2**32).to_bytes(4, "little")
    out[HEADER_LEN:HEADER_LEN + len(data)] = data
    return bytes(out)


def reply_to(req: Request, opcode: int, data: bytes = b"", offset: int = 0, session: int | None = None) -> bytes:
    """The reply to `req`: seq + 1, its session (or `session`), req_opcode = its opcode."""
    return frame(req.seq + 1, req.session if session is None else session, opcode, req.opcode, data, offset)


def nak(req: Request, error: int, offset: int = 0) -> bytes:
    """NAK of `req` with `error` (one data byte)."""
    return reply_to(req, NAK, bytes([error]), offset)


@dataclass
class Session:
    name: str
    last_used: float


class FtpServer:
    """Serves `files` (name without a leading '/' → bytes) read-only. `counters` counts refusals by reason."""

    def __init__(self, files: Mapping[str, bytes]) -> None:
        self.files = dict(files)
        self.sessions: dict[tuple, Session] = {}
        self.counters: Counter[str] = Counter()

    def handle(self, now: float, peer: Peer, payload: bytes) -> None:
        """Answer one request (the target ids were checked by the caller); ACK/NAK frames are never answered."""
        req = Request.parse(payload)
        if req.opcode >= ACK:
            return
        for out in self.answer(now, peer, req):
            peer.reply(now, "file_transfer_protocol", 0, peer.system, peer.component, out)

    def answer(self, now: float, peer: Peer, req: Request) -> Iterator[bytes]:
        """The reply payloads to `req`, in order (a burst yields several, lazily: the budget is checked as it
        goes)."""
        self._expire(now)
        if req.size > MAX_DATA:
            yield nak(req, ERR_INVALID_DATA_SIZE)
            return
        op = req.opcode
        if op == OP_NONE:
            yield reply_to(req, ACK)
        elif op == OP_OPEN_FILE_RO:
            yield self._open(now, peer, req)
        elif op in (OP_READ_FILE, OP_BURST_READ_FILE):
            yield from self._read(now, peer, req)
        elif op == OP_TERMINATE_SESSION:
            yield self._terminate(peer, req)
        elif op == OP_RESET_SESSIONS:
            self.sessions.pop(_key(peer), None)
            yield reply_to(req, ACK)
        elif op == OP_LIST_DIRECTORY:
            yield self._list(req)
        elif op == OP_CALC_FILE_CRC32:
            name = self._name(req)
            yield (nak(req, ERR_FILE_NOT_FOUND) if name is None
                   else reply_to(req, ACK, mavlink_crc32(self.files[name]).to_bytes(4, "little")))
        elif op in WRITE_OPS:
            self.counters["ftp_write_refused"] += 1
            yield nak(req, ERR_FILE_PROTECTED)
        else:
            yield nak(req, ERR_UNKNOWN_COMMAND)

    def _name(self, req: Request) -> str | None:
        """The served file `req` names exactly, or None."""
        path = req.path()
        if path is None:
            return None
        name = path[1:] if path.startswith("/") else path
        return name if name in self.files else None

    def _expire(self, now: float) -> None:
        for key in [k for k, s in self.sessions.items() if now - s.last_used > SESSION_IDLE_S]:
            del self.sessions[key]

    def _open(self, now: float, peer: Peer, req: Request) -> bytes:
        name = self._name(req)
        if name is None:
            self.counters["ftp_not_found"] += 1
            return nak(req, ERR_FILE_NOT_FOUND)
        if not peer.admitted:
            self.counters["ftp_refused_stranger"] += 1
            return nak(req, ERR_FAIL)
        key = _key(peer)
        if key not in self.sessions and len(self.sessions) >= MAX_SESSIONS:
            self.counters["ftp_no_session"] += 1
            return nak(req, ERR_NO_SESSIONS_AVAILABLE)
        self.sessions[key] = Session(name, now)
        return reply_to(req, ACK, len(self.files[name]).to_bytes(4, "little"), session=0)

    def _session(self, now: float, peer: Peer, req: Request) -> Session | None:
        s = self.sessions.get(_key(peer))
        if s is None or req.session != 0:
            return None
        s.last_used = now
        return s

    def _read(self, now: float, peer: Peer, req: Request) -> Iterator[bytes]:
        s = self._session(now, peer, req)
        if s is None:
            yield nak(req, ERR_INVALID_SESSION)
            return
        data = self.files[s.name]
        if req.offset >= len(data):
            yield nak(req, ERR_EOF, req.offset)
            return
        if req.opcode == OP_READ_FILE:
            n = req.size if req.size > 0 else MAX_DATA
            yield reply_to(req, ACK, data[req.offset:req.offset + n], req.offset)
            return
        offset, seq = req.offset, req.seq + 1
        for i in range(BURST_PACKETS):
            chunk = data[offset:offset + MAX_DATA]
            end = offset + len(chunk) >= len(data)
            last = end or i == BURST_PACKETS - 1 or not peer.link.budget.available(now, 2 * FRAME_BYTES)
            yield frame(seq, 0, ACK, OP_BURST_READ_FILE, chunk, offset, burst_complete=last and not end)
            offset, seq = offset + len(chunk), seq + 1
            if end:
                yield frame(seq, 0, NAK, OP_BURST_READ_FILE, bytes([ERR_EOF]), offset)
            if last:
                return

    def _terminate(self, peer: Peer, req: Request) -> bytes:
        key = _key(peer)
        if key not in self.sessions or req.session != 0:
            return nak(req, ERR_INVALID_SESSION)
        del self.sessions[key]
        return reply_to(req, ACK)

    def _list(self, req: Request) -> bytes:
        """ListDirectory of the root ("", "/", "."): one entry per file ("F<name>\\t<size>\\0") from entry
        `offset`, as many as fit; NAK EOF past the last; FileNotFound for any other directory."""
        if req.path() not in ("", "/", "."):
            return nak(req, ERR_FILE_NOT_FOUND)
        entries = [f"{DIRENT_FILE}{name}\t{len(data)}\0".encode("ascii") for name, data in sorted(self.files.items())]
        if req.offset >= len(entries):
            return nak(req, ERR_EOF, req.offset)
        out = b""
        for e in entries[req.offset:]:
            if len(out) + len(e) > MAX_DATA:
                break
            out += e
        return reply_to(req, ACK, out, req.offset)


def _key(peer: Peer) -> tuple:
    return (peer.link.name, peer.addr, peer.system, peer.component)
