"""Shared helpers for the daemon tests: free ports, real subprocesses, a pymavlink GCS.

Everything targets 127.0.0.1; every wait is bounded; processes are always killed.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A child process with its stderr captured to a file."""

    def __init__(self, args: list[str], log: Path, cwd: Path = ROOT) -> None:
        self.log_path = log
        self._log = open(log, "w")  # noqa: SIM115
        self.p = subprocess.Popen(args, cwd=cwd, stdout=self._log, stderr=subprocess.STDOUT,
                                  start_new_session=True)

    def alive(self) -> bool:
        return self.p.poll() is None

    def text(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait_for(self, needle: str, timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if needle in self.text():
                return True
            if not self.alive():
                return needle in self.text()
            time.sleep(0.05)
        return False

    def interrupt(self, timeout: float = 5.0) -> int:
        if self.alive():
            self.p.send_signal(signal.SIGINT)
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            return -9

    def kill(self) -> None:
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait(5)

    def close(self) -> None:
        self.kill()
        self._log.close()


def start_sitl(tmp: Path, port: int, *sets: str, name: str = "sitl") -> Proc:
    args = [PY, "-m", "sitl", "--set", f"sim.port={port}", "--set", "sim.status_period=0"]
    for s in sets:
        args += ["--set", s]
    return Proc(args, tmp / f"{name}.log")


def start_daemon(tmp: Path, sim_port: int, gcs_port: int, *sets: str, extra: list[str] | None = None,
                 name: str = "daemon") -> Proc:
    args = [PY, "-m", "attctl", "run",
            "--set", f"links.sim=udpout:127.0.0.1:{sim_port}",
            "--set", f"links.gcs=udpout:127.0.0.1:{gcs_port}",
            "--set", f"links.offboard=udpout:127.0.0.1:{free_udp_port()}",
            "--set", "links.gcs_local_port=0", "--set", "links.offboard_local_port=0",
            "--set", "telemetry.enabled=false"]
    for s in sets:
        args += ["--set", s]
    args += extra or []
    return Proc(args, tmp / f"{name}.log")


def final_stats(text: str) -> dict:
    """The JSON of the daemon's final 'stopped:' line."""
    for line in text.splitlines()[::-1]:
        if "stopped: rotors commanded to zero;" in line:
            return json.loads(line.split("stopped: rotors commanded to zero;", 1)[1])
    raise AssertionError("no final stats line in daemon output:\n" + text[-2000:])


def read_state(path: Path) -> dict[str, list]:
    """The daemon's state record as columns (floats, 'mode' as str)."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    cols: dict[str, list] = {k: [] for k in rows[0]} if rows else {}
    for r in rows:
        for k, v in r.items():
            cols[k].append(v if k == "mode" else float(v))
    return cols


def gcs(port: int, source_system: int = 255, **kw):
    """A pymavlink ground station listening where the daemon sends (as QGC/MAVProxy do)."""
    from pymavlink import mavutil

    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=source_system,
                                      source_component=190, **kw)


def recv(m, mtype, timeout: float = 3.0, cond=None):
    """Next message of `mtype` (str or list) satisfying `cond`, or None after `timeout` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = m.recv_match(type=mtype, blocking=True, timeout=max(0.01, end - time.monotonic()))
        if msg is not None and (cond is None or cond(msg)):
            return msg
    return None


def main_mode(hb) -> tuple[int, int]:
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def latest(m, mtype: str, window: float = 0.3):
    """Drain what is queued, then return the newest `mtype` seen within `window` s (None if none)."""
    while m.recv_match(blocking=False) is not None:
        pass
    found = None
    end = time.monotonic() + window
    while time.monotonic() < end:
        msg = m.recv_match(type=mtype, blocking=True, timeout=max(0.01, end - time.monotonic()))
        if msg is not None:
            found = msg
    return found


def last_queued(m, mtype: str):
    """The newest `mtype` among the messages already received (reads the queue without waiting)."""
    found = None
    while True:
        msg = m.recv_match(blocking=False)
        if msg is None:
            return found
        if msg.get_type() == mtype:
            found = msg


def sim_time(path: Path) -> float:
    """Sim time of the last complete row of the daemon's state record (0 if none yet)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - 4096))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return 0.0
    for line in reversed(lines[:-1] if len(lines) > 1 else lines):
        try:
            return float(line.split(",", 1)[0])
        except ValueError:
            continue
    return 0.0


def wait_sim_time(path: Path, t: float, timeout: float = 60.0) -> bool:
    """Wait (bounded) until the state record reaches sim time `t` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if sim_time(path) >= t:
            return True
        time.sleep(0.05)
    return False


# ---------------------------------------------------------------- reliability-suite helpers (added)
def sitl_client_port(sitl: Proc, timeout: float = 10.0) -> int:
    """The daemon's sim-link (ephemeral) UDP port: the SITL's newest `sitl: client 127.0.0.1:PORT` line."""
    import re

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = re.findall(r"sitl: client 127\.0\.0\.1:(\d+)", sitl.text())
        if found:
            return int(found[-1])
        time.sleep(0.05)
    raise AssertionError("the SITL never reported a client:\n" + sitl.text()[-1500:])


def daemon_local_ports(d: Proc, timeout: float = 10.0) -> tuple[int, int]:
    """(GCS, offboard) local UDP ports of the daemon, from its start-up line."""
    import re

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        mt = re.search(r"GCS \S+ \(local (\d+)\), offboard \S+ \(local (\d+)\)", d.text())
        if mt:
            return int(mt.group(1)), int(mt.group(2))
        if not d.alive():
            break
        time.sleep(0.05)
    raise AssertionError("no daemon start-up line:\n" + d.text()[-1500:])


def sitl_counters(text: str, prefix: str = "sitl: exit") -> dict[str, int]:
    """The counters of the SITL's last `prefix` line (`sitl: exit t=…s name=value …`)."""
    for line in text.splitlines()[::-1]:
        if line.startswith(prefix):
            return {k: int(v) for k, v in (f.split("=", 1) for f in line.split()[3:]) if v.lstrip("-").isdigit()}
    raise AssertionError(f"no {prefix!r} line in SITL output:\n" + text[-1500:])


def read_csv_columns(path: Path) -> dict[str, list[float]]:
    """A numeric CSV (e.g. the SITL truth record) as float columns."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) for r in rows] for k in (rows[0] if rows else {})}
