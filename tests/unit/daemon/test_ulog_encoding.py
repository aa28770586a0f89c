"""attctl.daemon.ulog / ulog_writer: the bytes as PX4's ULog spec lays them out, read back by pyulog; a file cut
anywhere reads to its last whole message; per-flight files from arming to disarming."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from attctl.config.sections import AttctlConfig
from attctl.control.commander import Status
from attctl.control.sample import idle_sample
from attctl.daemon import ulog
from attctl.daemon.ulog_writer import FlightLogs, ULogFile
from attctl.params.table import LiveSettings, set_param

pyulog = pytest.importorskip("pyulog")


def _samples(n: int, armed=lambda i: True):
    return [idle_sample(i * 1e-3, "nftbsc", Status(armed=armed(i)), 4)._replace(seq=i) for i in range(n)]


def test_layout() -> None:
    h = ulog.file_header(1234)
    assert h[:7] == b"ULog\x01\x12\x35" and h[7] == 1 and struct.unpack("<Q", h[8:]) == (1234,)
    b = ulog.flag_bits()
    assert struct.unpack("<HB", b[:3]) == (40, ord("B"))
    assert ulog.sync()[3:] == bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))
    p = ulog.parameter("ATC_K1", 2.0)
    assert p[3] == len(b"float ATC_K1") and p[4:16] == b"float ATC_K1" and struct.unpack("<f", p[16:]) == (2.0,)
    for t in ulog.topics(6):
        assert t.fields[0] == ("uint64_t", "timestamp", 0)
        assert t.format_message()[3:].startswith(f"{t.name}:uint64_t timestamp;".encode())


def test_cut_file_reads_to_its_last_message(tmp_path: Path) -> None:
    live = LiveSettings.from_config(AttctlConfig())
    path = tmp_path / "a.ulg"
    f = ULogFile(path, 4, 10.0, "paper")
    f.open(0, live)
    for s in _samples(50):
        f.sample(s, live)
    f.params(set_param(live, "ATC_K1", 3.0))
    f.log(4, "warning here")
    f.close()
    data = path.read_bytes()
    u = pyulog.ULog(str(path))
    assert len(u.get_dataset("attctl_state").data["timestamp"]) == 50
    assert u.changed_parameters[-1][1:] == ("ATC_K1", 3.0)
    assert u.logged_messages[0].log_level_str() == "WARNING"
    for cut in (len(data) - 1, len(data) - 60, len(data) // 2):
        (tmp_path / "cut.ulg").write_bytes(data[:cut])
        pyulog.ULog(str(tmp_path / "cut.ulg"))  # no exception: reads to the last whole message


def test_flight_files_from_arming_to_disarming(tmp_path: Path) -> None:
    live = LiveSettings.from_config(AttctlConfig())
    wall = iter(range(1_700_000_000, 1_700_000_100, 50))
    logs = FlightLogs(None, tmp_path, 4, 10.0, "paper", wall=lambda: float(next(wall)))
    logs.open(live)
    for s in _samples(40, armed=lambda i: 5 <= i < 15 or 25 <= i < 30):
        logs.record(s, live)
        assert (logs.active() is not None) == s.status.armed
    logs.close()
    files = sorted(tmp_path.glob("*.ulg"))
    assert len(files) == 2
    sizes = [len(pyulog.ULog(str(p)).get_dataset("attctl_state").data["timestamp"]) for p in files]
    assert sizes == [11, 6]  # the armed ticks and the disarming one


def test_data_decimated_to_ulog_hz_in_control_time(tmp_path: Path) -> None:
    """record.ulog_hz = 100 at 1 kHz ticks: every 10th tick's data (PX4's logger rates), parameters at once."""
    live = LiveSettings.from_config(AttctlConfig())
    path = tmp_path / "d.ulg"
    f = ULogFile(path, 4, 30.0, "paper_plus", rate_hz=100.0)
    f.open(0, live)
    for i, s in enumerate(_samples(1000)):
        if i == 505:
            live = set_param(live, "ATC_K1", 2.5)  # between two logged ticks
        f.sample(s, live)
    f.close()
    log = pyulog.ULog(str(path))
    ts = log.get_dataset("vehicle_attitude").data["timestamp"]
    assert len(ts) == 100 and list(ts[:3]) == [0, 10000, 20000]
    assert ("ATC_K1", 2.5) in [(name, value) for _, name, value in log.changed_parameters]
