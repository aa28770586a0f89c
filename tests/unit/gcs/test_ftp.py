"""The read-only MAVLink FTP server (attctl.gcs.ftp) through the GCS receiver on real loopback sockets: what
MAVSDK's and pymavlink's clients send, and what a hostile client may not do."""

from __future__ import annotations

import json
import re

from gcs_stack import Stack, decode, pack, packer, stack, until_quiet

from attctl.gcs import ftp, metadata
from attctl.gcs.links import Peer

FILES = metadata.served().files


def req(seq: int, opcode: int, data: bytes = b"", offset: int = 0, session: int = 0, size: int | None = None) -> bytes:
    """An FTP request payload, as MAVSDK's MavlinkFtpClient fills PayloadHeader."""
    out = bytearray(ftp.frame(seq, session, opcode, 0, data, offset))
    if size is not None:
        out[4] = size
    return bytes(out)


class Client:
    """A ground station on its own socket: admitted by its HEARTBEAT (unless `stranger`), sends FTP requests."""

    def __init__(self, st: Stack, system: int = 200, stranger: bool = False) -> None:
        self.st, self.sock, self.p = st, st.socket(), packer(system)
        if not stranger:
            st.send(self.sock, [pack(self.p, self.p.heartbeat_encode(6, 8, 0, 0, 4))])
            list(until_quiet(self.sock, 0.05))

    def ask(self, *payloads: bytes) -> list[ftp.Request]:
        """Send `payloads`, return the FTP replies (decoded payloads) in order."""
        self.st.send(self.sock, [pack(self.p, self.p.file_transfer_protocol_encode(0, 1, 1, pl)) for pl in payloads])
        got = decode(list(until_quiet(self.sock, 0.1)))
        replies = [m for m in got if m.get_type() == "FILE_TRANSFER_PROTOCOL"]
        assert all((m.target_system, m.target_component) == (self.p.srcSystem, self.p.srcComponent) for m in replies)
        return [ftp.Request.parse(bytes(m.payload)) for m in replies]


def _error(r: ftp.Request) -> int:
    assert r.opcode == ftp.NAK and r.size >= 1
    return r.data[0]


def _download(c: Client, name: str, seq: int = 1) -> tuple[bytes, list[ftp.Request]]:
    """MAVSDK MavlinkFtpClient::download_burst_start / download_burst_continue: OpenFileRO, then
    BurstReadFile from the current offset whenever a burst ends with burst_complete, until the size is reached;
    TerminateSession. Returns (file, every burst reply)."""
    (opened,) = c.ask(req(seq, ftp.OP_OPEN_FILE_RO, f"/{name}".encode() + b"\0"))
    assert opened.opcode == ftp.ACK and opened.size == 4 and opened.seq == seq + 1 and opened.session == 0
    size = int.from_bytes(opened.data[:4], "little")
    out, replies = b"", []
    for _ in range(1000):  # bounded
        if len(out) >= size:
            break
        seq += 2
        burst = c.ask(req(seq, ftp.OP_BURST_READ_FILE, offset=len(out), size=ftp.MAX_DATA))
        replies += burst
        for r in burst:
            if r.opcode == ftp.ACK:
                assert r.req_opcode == ftp.OP_BURST_READ_FILE and r.offset == len(out)
                out += r.data[: r.size]
    (done,) = c.ask(req(seq + 2, ftp.OP_TERMINATE_SESSION))
    assert done.opcode == ftp.ACK and done.req_opcode == ftp.OP_TERMINATE_SESSION
    return out, replies


def test_burst_download_of_both_files() -> None:
    """Bursts of at most BURST_PACKETS packets; the last of an unfinished burst has burst_complete
    (MAVSDK asks for the next burst on it); the end of the file is followed by a NAK EOF (PX4's
    MavlinkFTP::send; pymavlink's mavftp __handle_burst_read ends the read on it)."""
    st = stack()
    try:
        c = Client(st)
        for name in ("general.json", "parameter.json"):
            got, replies = _download(c, name)
            assert got == FILES[name]
            data = [r for r in replies if r.opcode == ftp.ACK]
            assert all(r.size == ftp.MAX_DATA for r in data[:-1])
            assert replies[-1].opcode == ftp.NAK and replies[-1].data[0] == ftp.ERR_EOF
            assert replies[-1].offset == len(FILES[name])
        bursts = [r for r in replies if r.burst_complete]
        assert len(bursts) == (len(FILES["parameter.json"]) - 1) // (ftp.MAX_DATA * ftp.BURST_PACKETS)
        assert all(not r.burst_complete for r in replies[-2:])
    finally:
        st.close()


def _mavsdk_path(uri: str) -> str:
    """MAVSDK MavlinkComponentMetadata::uri_is_mavlinkftp: drop "mftp://" (case-insensitive), then an optional
    "[;comp=N]"."""
    assert uri.lower().startswith("mftp://")
    path = uri[7:]
    return re.sub(r"^\[;comp=(\d+)\]", "", path)


def _qgc_path(uri: str) -> str:
    """QGC src/Vehicle/FTPManager.cc, FTPManager::_parseURI: keep the scheme's last '/' (right(len - 7 + 1)),
    then drop an optional "[;comp=N]" (its regex "^/??\\[\\;comp\\=(\\d+)\\]")."""
    path = uri[len("mftp://") - 1:] if uri.lower().startswith("mftp://") else uri
    return re.sub(r"^/??\[;comp=(\d+)\]", "", path)


def test_the_advertised_uris_open_as_both_clients_parse_them() -> None:
    """general.json's URI (COMPONENT_METADATA.uri) and parameter.json's (general.json's metadataTypes) open as
    MAVSDK ("parameter.json") and QGC ("/parameter.json") turn them into paths."""
    st = stack()
    try:
        c = Client(st)
        md = metadata.served()
        uris = [md.general_uri] + [t["uri"] for t in json.loads(FILES["general.json"])["metadataTypes"]]
        for seq, (uri, parse) in enumerate((u, f) for u in uris for f in (_mavsdk_path, _qgc_path)):
            (r,) = c.ask(req(2 * seq, ftp.OP_OPEN_FILE_RO, parse(uri).encode()))
            assert r.opcode == ftp.ACK, (uri, parse(uri))
            assert int.from_bytes(r.data[:4], "little") == len(FILES[uri.rsplit("/", 1)[-1]])
    finally:
        st.close()


def test_read_file_list_and_crc() -> None:
    """ReadFile (MAVSDK's request_next_rest for a missed piece), ListDirectory of the root (pymavlink's
    cmd_list: 'F<name>\\t<size>' entries, NAK EOF past the end) and CalcFileCRC32 (MAVSDK's are_files_identical)."""
    st = stack()
    try:
        c = Client(st)
        c.ask(req(1, ftp.OP_OPEN_FILE_RO, b"parameter.json"))
        (r,) = c.ask(req(3, ftp.OP_READ_FILE, offset=100, size=50))
        assert r.opcode == ftp.ACK and r.offset == 100 and r.data[: r.size] == FILES["parameter.json"][100:150]
        (r,) = c.ask(req(5, ftp.OP_READ_FILE, offset=len(FILES["parameter.json"]), size=50))
        assert _error(r) == ftp.ERR_EOF
        (r,) = c.ask(req(7, ftp.OP_LIST_DIRECTORY, b"/"))
        entries = r.data[: r.size].split(b"\0")[:-1]
        assert entries == [f"F{n}\t{len(FILES[n])}".encode() for n in sorted(FILES)]
        (r,) = c.ask(req(9, ftp.OP_LIST_DIRECTORY, b"/", offset=len(FILES)))
        assert _error(r) == ftp.ERR_EOF
        (r,) = c.ask(req(11, ftp.OP_CALC_FILE_CRC32, b"/general.json"))
        assert int.from_bytes(r.data[:4], "little") == metadata.mavlink_crc32(FILES["general.json"])
        (r,) = c.ask(req(13, ftp.OP_NONE))
        assert r.opcode == ftp.ACK and r.seq == 14
    finally:
        st.close()


def test_no_path_outside_the_served_files() -> None:
    """Only the two names exactly: traversal, absolute paths, other directories and non-ASCII are FileNotFound."""
    st = stack()
    try:
        c = Client(st)
        bad = [b"../general.json", b"/etc/passwd", b"//general.json", b"/./general.json", b"general.json/",
               b"/attctl/../general.json", b"\xff\xfe", b"", b"/", b"GENERAL.JSON", b"/parameter.json.xz"]
        for i, path in enumerate(bad):
            for op in (ftp.OP_OPEN_FILE_RO, ftp.OP_CALC_FILE_CRC32):
                (r,) = c.ask(req(2 * i, op, path))
                assert _error(r) == ftp.ERR_FILE_NOT_FOUND, (path, op)
        (r,) = c.ask(req(1, ftp.OP_LIST_DIRECTORY, b"/etc"))
        assert _error(r) == ftp.ERR_FILE_NOT_FOUND
        (r,) = c.ask(req(1, ftp.OP_OPEN_FILE_RO, b"general.json", size=ftp.MAX_DATA + 1))
        assert _error(r) == ftp.ERR_INVALID_DATA_SIZE
    finally:
        st.close()


def test_every_write_is_refused_and_nothing_changes() -> None:
    """CreateFile, WriteFile, RemoveFile, Create/RemoveDirectory, OpenFileWO, TruncateFile, Rename: FileProtected
    (what pymavlink's cmd_put / cmd_rm and MAVSDK's upload / remove_file get), even within an open session."""
    st = stack()
    try:
        c = Client(st)
        before = dict(st.receiver.ftp.files)
        c.ask(req(1, ftp.OP_OPEN_FILE_RO, b"general.json"))
        for op in sorted(ftp.WRITE_OPS):
            (r,) = c.ask(req(op * 2, op, b"general.json\0x.json", size=20))
            assert _error(r) == ftp.ERR_FILE_PROTECTED and r.req_opcode == op
        assert st.receiver.ftp.files == before
        got, _ = _download(c, "general.json", 40)
        assert got == FILES["general.json"]
        (r,) = c.ask(req(99, 42))
        assert _error(r) == ftp.ERR_UNKNOWN_COMMAND
    finally:
        st.close()


def test_sessions_bounded_per_peer_and_in_all() -> None:
    """One session per peer (a new OpenFileRO replaces it), at most MAX_SESSIONS in all (then
    NoSessionsAvailable, which MAVSDK retries after 3 s), freed by TerminateSession, ResetSessions (pymavlink's
    MAVFTP.__init__ sends it first) or SESSION_IDLE_S of disuse; reading without a session is InvalidSession."""
    st = stack()
    try:
        c = Client(st)
        (r,) = c.ask(req(1, ftp.OP_BURST_READ_FILE))
        assert _error(r) == ftp.ERR_INVALID_SESSION
        (r,) = c.ask(req(1, ftp.OP_TERMINATE_SESSION))
        assert _error(r) == ftp.ERR_INVALID_SESSION
        server = st.receiver.ftp
        link = st.links.by_name["gcs"]
        peers = [Peer(link, ("127.0.0.1", 40000 + i), 200, 190, True) for i in range(ftp.MAX_SESSIONS + 1)]
        open_ro = ftp.Request.parse(req(1, ftp.OP_OPEN_FILE_RO, b"general.json"))
        for p in peers[:-1]:
            (r,) = server.answer(10.0, p, open_ro)
            assert r[3] == ftp.ACK
            (r,) = server.answer(10.0, p, ftp.Request.parse(req(1, ftp.OP_OPEN_FILE_RO, b"parameter.json")))
            assert r[3] == ftp.ACK  # replaced, not a second session
        assert len(server.sessions) == ftp.MAX_SESSIONS
        (r,) = server.answer(10.0, peers[-1], open_ro)
        assert r[3] == ftp.NAK and r[12] == ftp.ERR_NO_SESSIONS_AVAILABLE
        (r,) = server.answer(10.0, peers[0], ftp.Request.parse(req(3, ftp.OP_RESET_SESSIONS)))
        assert r[3] == ftp.ACK and len(server.sessions) == ftp.MAX_SESSIONS - 1
        (r,) = server.answer(10.0, peers[-1], open_ro)
        assert r[3] == ftp.ACK
        burst = ftp.Request.parse(req(5, ftp.OP_BURST_READ_FILE))
        assert next(iter(server.answer(10.0 + ftp.SESSION_IDLE_S, peers[1], burst)))[3] == ftp.ACK  # keeps it
        (r,) = server.answer(10.0 + ftp.SESSION_IDLE_S + 0.5, peers[2], burst)  # idle too long: expired
        assert r[3] == ftp.NAK and r[12] == ftp.ERR_INVALID_SESSION
        assert set(server.sessions) == {ftp._key(peers[1])}
    finally:
        st.close()


def test_stranger_cannot_open_and_burst_respects_the_budget() -> None:
    """A sender that is neither the link's remote nor an admitted peer gets NAK Fail on OpenFileRO (its
    replies stay within its reply credit); with the link's byte budget spent a burst is one packet with
    burst_complete, so FTP never pushes a link past its data rate by more than one frame."""
    st = stack()
    try:
        s = Client(st, system=201, stranger=True)
        (r,) = s.ask(req(1, ftp.OP_OPEN_FILE_RO, b"general.json"))
        assert _error(r) == ftp.ERR_FAIL and not st.receiver.ftp.sessions
        c = Client(st)
        c.ask(req(1, ftp.OP_OPEN_FILE_RO, b"parameter.json"))
        st.links.by_name["gcs"].budget.tokens = 0.0
        st.links.by_name["gcs"].budget.t = float("inf")  # no refill: the budget stays spent during the request
        burst = c.ask(req(3, ftp.OP_BURST_READ_FILE))
        assert len(burst) == 1 and burst[0].burst_complete and burst[0].size == ftp.MAX_DATA
    finally:
        st.close()
