"""attctl.gcs.logs: the MAVLink log protocol's bounds — ids from the last listing only, chunks of 90 bytes with a
short last one, strangers refused, the budget respected, LOG_ERASE keeping the file being written."""

from __future__ import annotations

from pathlib import Path

from attctl.gcs.links import LinkBudget, Peer
from attctl.gcs.logs import LOG_DATA_LEN, PER_CALL, LogService


class FakeLink:
    def __init__(self, rate: float = 1e9) -> None:
        self.name, self.udp = "gcs", object()
        self.budget = LinkBudget(rate)
        self.sent: list[tuple] = []

    def send(self, now: float, name: str, *args, addr=None) -> bool:
        self.sent.append((name, args, addr))
        self.budget.charge(now, 100)
        return True

    def trusts(self, addr, now) -> bool:
        return True


class FakeLinks(list):
    pass


def _service(tmp_path: Path, files: dict[str, bytes], active: str | None = None, rate: float = 1e9):
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    (tmp_path / "other.txt").write_text("not a log")
    lk = FakeLink(rate)
    logs: list[str] = []
    svc = LogService(tmp_path, lambda: tmp_path / active if active else None, FakeLinks([lk]), logs.append)
    return svc, lk, Peer(lk, ("127.0.0.1", 1), 255, 190, True), logs  # type: ignore[arg-type]


def _pump_all(svc: LogService, lk: FakeLink) -> None:
    for _ in range(1000):
        before = len(lk.sent)
        svc.pump(0.0)
        if len(lk.sent) == before:
            return


def test_list_and_download_in_chunks(tmp_path: Path) -> None:
    data = bytes(range(256)) * 2  # 512 bytes: 5 full chunks and a short one
    svc, lk, peer, _ = _service(tmp_path, {"b.ulg": data, "a.ulg": b"x" * 180})
    svc.on_request_list(0.0, peer, 0, 0xFFFF)
    _pump_all(svc, lk)
    entries = [a for n, a, _ in lk.sent if n == "log_entry"]
    assert [(e[0], e[1], e[4]) for e in entries] == [(1, 2, 180), (2, 2, 512)]  # ids by name order
    lk.sent.clear()
    svc.on_request_data(0.0, peer, 2, 0, 0xFFFFFFFF)
    _pump_all(svc, lk)
    chunks = [a for n, a, _ in lk.sent if n == "log_data"]
    assert [c[2] for c in chunks] == [90, 90, 90, 90, 90, 62]
    assert b"".join(bytes(c[3])[:c[2]] for c in chunks) == data
    assert all(len(c[3]) == LOG_DATA_LEN for c in chunks)
    assert not svc.transfers  # done: the file is closed
    lk.sent.clear()
    svc.on_request_data(0.0, peer, 1, 0, 0xFFFFFFFF)  # 180 bytes: ends with a count-0 chunk
    _pump_all(svc, lk)
    assert [a[2] for n, a, _ in lk.sent] == [90, 90, 0]


def test_unknown_id_stranger_and_budget(tmp_path: Path) -> None:
    svc, lk, peer, logs = _service(tmp_path, {"a.ulg": b"y" * 10_000}, rate=1000.0)
    svc.on_request_data(0.0, peer, 7, 0, 100)
    assert svc.counters["log_unknown_id"] == 1 and not svc.transfers
    stranger = Peer(peer.link, ("127.0.0.1", 2), 1, 1, False)
    svc.on_request_list(0.0, stranger, 0, 0xFFFF)
    svc.on_request_data(0.0, stranger, 1, 0, 100)
    assert svc.counters["log_refused"] == 2 and not svc.lists and not svc.transfers
    svc.on_request_data(0.0, peer, 1, 0, 10_000)
    svc.pump(0.0)  # a 250-byte burst with half reserved: one chunk at most
    assert 1 <= len(lk.sent) <= PER_CALL and len(lk.sent) <= 2
    svc.on_request_end(0.0, peer)
    assert not svc.transfers


def test_erase_keeps_the_file_being_written(tmp_path: Path) -> None:
    svc, lk, peer, _ = _service(tmp_path, {"a.ulg": b"1", "b.ulg": b"2"}, active="b.ulg")
    svc.on_erase(0.0, peer)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.ulg", "other.txt"]
    svc.on_request_list(0.0, peer, 0, 0xFFFF)
    _pump_all(svc, lk)
    assert [a[0] for n, a, _ in lk.sent] == [1]


def test_empty_directory_answers_one_zero_entry(tmp_path: Path) -> None:
    lk = FakeLink()
    svc = LogService(tmp_path / "none", lambda: None, FakeLinks([lk]), print)  # type: ignore[arg-type]
    svc.on_request_list(0.0, Peer(lk, ("127.0.0.1", 1), 255, 190, True), 0, 0xFFFF)  # type: ignore[arg-type]
    assert lk.sent == [("log_entry", (0, 0, 0, 0, 0), ("127.0.0.1", 1))]
