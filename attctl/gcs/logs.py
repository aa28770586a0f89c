"""The MAVLink log protocol (mavlink.io/en/services/log.html; PX4's mavlink_log_handler.cpp counterpart): the
flight logs of the log directory, listed and downloaded.

- LOG_REQUEST_LIST: the directory's ``*.ulg`` files (regular files only, no symlinks; the newest MAX_LOGS), ids
  1..n in name order (= time order), are listed anew; LOG_ENTRY for each id in [start, end] (end 0xFFFF: to the
  last) with its size and time (the file's mtime, UTC s), to the requester only; none: one LOG_ENTRY of zeros
  (id 0, num_logs 0), as PX4 sends.
- LOG_REQUEST_DATA (id, ofs, count): LOG_DATA of LOG_DATA_LEN bytes from ofs until count bytes or the end of the
  file; the last one is shorter (count 0 when the file ends on a chunk boundary or ofs is past it), as PX4 and the
  ground stations (MAVProxy, QGroundControl, MAVSDK) expect. A new request of the same requester replaces its
  transfer; LOG_REQUEST_END ends it.
- LOG_ERASE: every listed file but the one being written is deleted (PX4 deletes all; its logger's open file
  stays, so does ours).

An id names an entry of the last listing: no name or path from the network is ever opened. Only a ground
station of the link (its remote or an admitted peer) is answered: a stranger's request is refused and counted
(`log_refused`), a log being many times any request's size. Pacing: `pump` (with the streams' paced work) sends
at most PER_CALL messages per link per call, and only while the link's byte budget holds RESERVE_SHARE of its
burst besides the message (the streams keep their share); at most MAX_TRANSFERS requesters per link are served
(a new one displaces the oldest), each with one open file.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from attctl.gcs.links import GcsLink, GcsLinks, Peer

LOG_DATA_LEN = 90
#: Bytes of one LOG_DATA / LOG_ENTRY datagram at most (MAVLink 2 header and CRC, 13 more signed).
LOG_DATA_BYTES, LOG_ENTRY_BYTES = 97 + 12 + 13, 14 + 12 + 13
#: Messages one `pump` call sends per link at most.
PER_CALL = 32
#: Share of a link's budget burst that must remain after a log message (what the streams may still use).
RESERVE_SHARE = 0.5
#: Requesters served at once per link; files listed at most (the newest).
MAX_TRANSFERS, MAX_LOGS = 2, 1000
LOG_SUFFIX = ".ulg"


@dataclass
class Transfer:
    """One requester's download: the entry id, its open file, the next offset and where the request ends."""

    log_id: int
    file: BinaryIO
    ofs: int
    end: int


@dataclass
class Listing:
    """One requester's LOG_ENTRY list still owed: the next id and the last."""

    next_id: int
    last_id: int


class LogService:
    """Answers the log protocol on the GCS links from the files of `directory` (None: no logs); `active()` names
    the file being written (never erased)."""

    def __init__(self, directory: str | Path | None, active: Callable[[], Path | None], links: GcsLinks,
                 log: Callable[[str], None]) -> None:
        self.directory = None if directory is None else Path(directory)
        self.active = active
        self.links = links
        self.log = log
        self.counters: Counter[str] = Counter()
        self.entries: list[Path] | None = None
        self.lists: dict[tuple[str, tuple], Listing] = {}
        self.transfers: dict[tuple[str, tuple], Transfer] = {}

    def table(self) -> dict[str, tuple[Callable[[float, Peer, Any], None], bool]]:
        """The receiver's dispatch entries (attctl.gcs.receiver.GcsReceiver.table): type → (handler, targeted)."""
        return {
            "LOG_REQUEST_LIST": (lambda now, peer, m: self.on_request_list(now, peer, m.start, m.end), True),
            "LOG_REQUEST_DATA": (lambda now, peer, m: self.on_request_data(now, peer, m.id, m.ofs, m.count), True),
            "LOG_REQUEST_END": (lambda now, peer, m: self.on_request_end(now, peer), True),
            "LOG_ERASE": (lambda now, peer, m: self.on_erase(now, peer), True),
        }

    # -- the directory -------------------------------------------------------------------------------------

    def refresh(self) -> list[Path]:
        """List the directory anew: its regular ``*.ulg`` files in name order, the newest MAX_LOGS."""
        found: list[Path] = []
        if self.directory is not None and self.directory.is_dir():
            found = sorted(p for p in self.directory.glob("*" + LOG_SUFFIX) if p.is_file() and not p.is_symlink())
        self.entries = found[-MAX_LOGS:]
        return self.entries

    def _entry(self, log_id: int) -> Path | None:
        entries = self.entries if self.entries is not None else self.refresh()
        return entries[log_id - 1] if 1 <= log_id <= len(entries) else None

    # -- requests ------------------------------------------------------------------------------------------

    def _refused(self, peer: Peer, what: str) -> bool:
        if peer.admitted:
            return False
        self.counters["log_refused"] += 1
        self.log(f"{what} from {peer.addr[0]}:{peer.addr[1]} refused: not a ground station of this link")
        return True

    @staticmethod
    def _bounded(table: dict, key: tuple, value: object) -> None:
        table.pop(key, None)
        if len(table) >= MAX_TRANSFERS * 2:  # both links' requesters together
            del table[next(iter(table))]
        table[key] = value

    def on_request_list(self, now: float, peer: Peer, start: int, end: int) -> None:
        if self._refused(peer, "LOG_REQUEST_LIST"):
            return
        n = len(self.refresh())
        if n == 0:
            peer.reply(now, "log_entry", 0, 0, 0, 0, 0)
            return
        last = n if end >= 0xFFFF or end > n else int(end)
        first = max(1, int(start))
        if first <= last:
            self._bounded(self.lists, (peer.link.name, peer.addr), Listing(first, last))

    def on_request_data(self, now: float, peer: Peer, log_id: int, ofs: int, count: int) -> None:
        if self._refused(peer, "LOG_REQUEST_DATA"):
            return
        self._end(peer.link.name, peer.addr)
        path = self._entry(int(log_id))
        if path is None:
            self.counters["log_unknown_id"] += 1
            return
        try:
            f = open(path, "rb")  # noqa: SIM115 — kept open for the transfer, closed by _end
        except OSError as exc:
            self.counters["log_open_failed"] += 1
            self.log(f"log {log_id}: cannot open: {exc}")
            return
        key = (peer.link.name, peer.addr)
        if len(self.transfers) >= MAX_TRANSFERS * 2:
            self._end(*next(iter(self.transfers)))
        self.transfers[key] = Transfer(int(log_id), f, int(ofs), int(ofs) + int(count))

    def on_request_end(self, now: float, peer: Peer) -> None:
        self._end(peer.link.name, peer.addr)
        self.lists.pop((peer.link.name, peer.addr), None)

    def on_erase(self, now: float, peer: Peer) -> None:
        if self._refused(peer, "LOG_ERASE"):
            return
        for key in list(self.transfers):
            self._end(*key)
        self.lists.clear()
        active = self.active()
        kept = 0
        for p in self.refresh():
            if active is not None and p.resolve() == active.resolve():
                kept += 1
                continue
            try:
                p.unlink()
                self.counters["log_erased"] += 1
            except OSError as exc:
                self.log(f"LOG_ERASE: {p.name}: {exc}")
        self.entries = None
        self.log(f"LOG_ERASE: flight logs deleted{' (the one being written kept)' if kept else ''}")

    def _end(self, link_name: str, addr: tuple) -> None:
        t = self.transfers.pop((link_name, addr), None)
        if t is not None:
            t.file.close()

    # -- sending -------------------------------------------------------------------------------------------

    def pump(self, now: float) -> None:
        """Send what is owed (entries first, then data), PER_CALL messages per link at most, within budget."""
        if not self.lists and not self.transfers:
            return
        for lk in self.links:
            if lk.udp is None:
                continue
            reserve = lk.budget.cap * RESERVE_SHARE
            for _ in range(PER_CALL):
                if not (self._entry_one(now, lk, reserve) or self._data_one(now, lk, reserve)):
                    break

    def _entry_one(self, now: float, lk: GcsLink, reserve: float) -> bool:
        key = next((k for k in self.lists if k[0] == lk.name), None)
        if key is None or not lk.budget.available(now, LOG_ENTRY_BYTES + reserve):
            return False
        listing = self.lists[key]
        entries = self.entries or []
        i = listing.next_id
        if i >= listing.last_id or i >= len(entries):
            del self.lists[key]
        else:
            listing.next_id = i + 1
        if i > len(entries):
            return True
        try:
            st = entries[i - 1].stat()
            size, mtime = st.st_size, int(st.st_mtime)
        except OSError:
            size, mtime = 0, 0
        lk.send(now, "log_entry", i, len(entries), len(entries), mtime, size, addr=key[1])
        return True

    def _data_one(self, now: float, lk: GcsLink, reserve: float) -> bool:
        key = next((k for k in self.transfers if k[0] == lk.name), None)
        if key is None or not lk.budget.available(now, LOG_DATA_BYTES + reserve):
            return False
        t = self.transfers[key]
        if not lk.trusts(key[1], now):  # the requester has gone
            self._end(*key)
            return True
        want = max(0, min(LOG_DATA_LEN, t.end - t.ofs))
        t.file.seek(t.ofs)
        chunk = t.file.read(want)
        lk.send(now, "log_data", t.log_id, t.ofs, len(chunk), chunk.ljust(LOG_DATA_LEN, b"\0"), addr=key[1])
        t.ofs += len(chunk)
        if len(chunk) < LOG_DATA_LEN or t.ofs >= t.end:
            self._end(*key)
        return True

    def close(self) -> None:
        for key in list(self.transfers):
            self._end(*key)
