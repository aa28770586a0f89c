"""Helpers for the tests (and bench/soak.py) that run the real SITL and daemon: `Harness` starts them
through attctl.procs and owns everything it started; a pymavlink ground station; readers of the
daemon's state record and final stats line.

Ports: nothing here picks a free port. The SITL binds `sim.port=0` and reports the port on its ready
line (`Harness.sitl` waits for it); a test ground station binds its own socket first (`Harness.gcs`) and
the daemon is pointed at it; links nobody reads go to sockets the harness holds; the daemon's own local
ports are OS-chosen and read from its ready line (`child.ready`). Every wait is bounded.

Importable as `testkit` from every test: tests/conftest.py lives next to it (pytest puts this directory
on sys.path when it loads that conftest); the `harness` fixture is defined there.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from attctl import procs

os.environ.setdefault("MAVLINK20", "1")

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
STOP_MARK = "stopped: rotors commanded to zero;"


def gcs_port(m: Any) -> int:
    """The UDP port a pymavlink `udpin` connection is bound to."""
    return int(m.port.getsockname()[1])


class Harness:
    """The children, ground stations and sockets of one test; `close()` stops and closes them all."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = Path(tmp)
        self.group = procs.ChildGroup(self.tmp, grace=5.0)
        self.links: list[Any] = []

    def sitl(self, *sets: str, name: str = "sitl", port: int = 0, ready: bool = True) -> procs.Child:
        """`python -m sitl` on `port` (0: OS-chosen); with `ready`, waits for its ready line
        (`child.ready["port"]` is the port it bound)."""
        argv = procs.python_argv("sitl", *procs.set_args([f"sim.port={port}", "sim.status_period=0", *sets]))
        child = self.group.start(name, argv, cwd=ROOT)
        if ready:
            child.wait_ready()
        return child

    def daemon(self, sim: procs.Child | int, gcs: Any = None, *sets: str, extra: list[str] | None = None,
               name: str = "daemon", ready: bool = True, env: dict[str, str] | None = None) -> procs.Child:
        """`attctl run` sending to `sim` (a ready SITL child or a port) and to `gcs` (a ground station from
        `gcs()`, a port, or None: a socket held here); its offboard link goes to a socket held here.
        Local ports OS-chosen; telemetry off unless `sets` say otherwise. With `ready`, waits for its
        ready line (`child.ready`: sim/gcs/offboard local ports)."""
        sim_port = sim.ready["port"] if isinstance(sim, procs.Child) else int(sim)
        if gcs is None:
            gcs = procs.port_of(self.group.udp_socket())
        gcs_target = gcs if isinstance(gcs, int) else gcs_port(gcs)
        off = procs.port_of(self.group.udp_socket())
        argv = procs.python_argv("attctl", "run", *procs.set_args([
            f"links.sim=udpout:127.0.0.1:{sim_port}", f"links.gcs=udpout:127.0.0.1:{gcs_target}",
            f"links.offboard=udpout:127.0.0.1:{off}", "links.gcs_local_port=0", "links.offboard_local_port=0",
            "telemetry.enabled=false", *sets]), *(extra or []))
        child = self.group.start(name, argv, cwd=ROOT, env=env)
        if ready:
            child.wait_ready()
        return child

    def telemetry(self, *args: str, name: str = "telemetry", ready: bool = True) -> procs.Child:
        """`attctl telemetry ARGS` (subscriber, --mcap recorder, --foxglove bridge); with `ready`, waits for
        its ready line (`child.ready`: "zenoh_listen" as bound, "zenoh_connect", "foxglove", "mcap")."""
        child = self.group.start(name, procs.python_argv("attctl", "telemetry", *args), cwd=ROOT)
        if ready:
            child.wait_ready()
        return child

    def gcs(self, source_system: int = 255, talk_to: int | None = None, **kw: Any) -> Any:
        """A pymavlink ground station on its own OS-chosen UDP port (`gcs_port(m)`), as QGC/MAVProxy
        listen where a vehicle sends. With `talk_to`, it also sends to that port (a daemon's local GCS
        port) before it has heard anything, as a ground station that speaks first does."""
        from pymavlink import mavutil

        m = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=source_system, source_component=190,
                                       **kw)
        # pymavlink's udpin sets SO_REUSEADDR before binding, and Linux may then hand bind(port 0) a port
        # another SO_REUSEADDR socket already holds (seen here: 19 of 1000 such sockets shared a port).
        # Use a socket of our own instead, bound without it.
        sock = self.group.udp_socket()
        sock.setblocking(False)
        m.port.close()
        m.port, m.fd = sock, sock.fileno()
        if talk_to is not None:  # pymavlink's udpin sends to the clients it has heard from
            m.clients.add(("127.0.0.1", talk_to))
            m.clients_last_alive[("127.0.0.1", talk_to)] = time.time()
        self.links.append(m)
        return m

    def udp_socket(self) -> Any:
        """A UDP socket on an OS-chosen loopback port, closed with the harness."""
        return self.group.udp_socket()

    def close(self) -> None:
        try:
            for m in self.links:
                m.close()
        finally:
            self.group.close()


def final_stats(text: str) -> dict:
    """The JSON of the daemon's final 'stopped:' line."""
    for line in text.splitlines()[::-1]:
        if STOP_MARK in line:
            return json.loads(line.split(STOP_MARK, 1)[1])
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


def recv(m: Any, mtype: str | list[str], timeout: float = 3.0, cond: Any = None) -> Any:
    """Next message of `mtype` (str or list) satisfying `cond`, or None after `timeout` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = m.recv_match(type=mtype, blocking=True, timeout=max(0.01, end - time.monotonic()))
        if msg is not None and (cond is None or cond(msg)):
            return msg
    return None


def main_mode(hb: Any) -> tuple[int, int]:
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def latest(m: Any, mtype: str, window: float = 0.3) -> Any:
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


def last_queued(m: Any, mtype: str) -> Any:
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


# ---------------------------------------------------------------------------------------------- zenoh
def zenoh_endpoint(child: procs.Child) -> str:
    """The loopback tcp endpoint a child's zenoh peer listens on, from its ready line (`zenoh_listen`: the
    locators really bound, reported by the daemon, the SITL with `truth.zenoh` and `attctl telemetry`)."""
    listen = child.ready.get("zenoh_listen", [])
    tcp = [ep for ep in listen if ep.startswith("tcp/127.0.0.1:")]
    assert tcp, f"{child.name}: no loopback tcp endpoint in its ready line's zenoh_listen {listen}"
    assert not tcp[0].endswith(":0"), f"{child.name}: reported {tcp[0]}, not the port it bound"
    return tcp[0]


def open_zenoh_listener(connect: tuple[str, ...] = ()) -> tuple[Any, str]:
    """A zenoh peer session of this process listening on an OS-chosen loopback port: (session, endpoint).

    The port is the one the session bound, read back from it (no port is picked beforehand)."""
    import zenoh

    from attctl.telemetry import session as zs

    session = zenoh.open(zenoh.Config.from_json5(zs.zenoh_config_json("peer", ["tcp/127.0.0.1:0"], list(connect),
                                                                      False, True)))
    try:
        return session, next(loc for loc in zs.listen_locators(session, "peer") if loc.startswith("tcp/127.0.0.1:"))
    except BaseException:
        session.close()
        raise


def reopen_zenoh_listener(endpoint: str) -> Any:
    """A zenoh peer session listening on `endpoint` again (the same port a session of this test held
    before: a peer coming back where it was)."""
    import zenoh

    from attctl import telemetry as tm

    return zenoh.open(zenoh.Config.from_json5(tm.zenoh_config_json("peer", [endpoint], [], False, True)))


def refusing_tcp_socket() -> socket.socket:
    """A loopback TCP socket bound to an OS-chosen port and not listening: a connection to it is refused
    (ECONNREFUSED), and nobody else can listen there while the caller holds it. "An endpoint where nothing
    answers", without picking a port and closing it."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind(("127.0.0.1", 0))
    except OSError:
        s.close()
        raise
    return s


class LateTcpListener:
    """A loopback TCP port held from the start that refuses connections until `forward_to(port)`; from
    then on it accepts them and relays each, both ways, to 127.0.0.1:port (e.g. a zenoh listener bound
    on port 0). For tests where a client starts before its server: the port exists before the server
    does, and nobody else can take it in between (nothing is picked and closed)."""

    def __init__(self) -> None:
        self.sock = refusing_tcp_socket()
        self.port = procs.port_of(self.sock)
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self._target: int | None = None
        self._closed = threading.Event()
        self._conns: list[socket.socket] = []
        self._lock = threading.Lock()
        self.relayed = 0

    def forward_to(self, port: int) -> None:
        """Start listening; every connection accepted from now on is relayed to 127.0.0.1:port."""
        self._target = port
        self.sock.listen(16)
        self.sock.settimeout(0.1)  # the accept loop checks for close() this often
        threading.Thread(target=self._accept, name=f"relay:{self.port}", daemon=True).start()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                down, _ = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                up = socket.create_connection(("127.0.0.1", self._target), timeout=10.0)
            except OSError:
                down.close()
                continue
            for c in (down, up):
                c.settimeout(None)
            with self._lock:
                if self._closed.is_set():
                    down.close()
                    up.close()
                    return
                self._conns += [down, up]
                self.relayed += 1
            for a, b in ((down, up), (up, down)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        finally:
            with contextlib.suppress(OSError):
                dst.shutdown(socket.SHUT_WR)

    def close(self) -> None:
        """Stop accepting, cut every relayed connection, release the port."""
        self._closed.set()
        with self._lock:
            conns, self._conns = self._conns, []
        for c in conns:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)
            c.close()
        self.sock.close()

    def __enter__(self) -> LateTcpListener:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def crc32part_reference(data: bytes, crc: int) -> int:
    """PX4's `crc32part` (NuttX) / QGC's `QGC::crc32` written bit by bit, independent of attctl's: the reflected
    CRC-32 polynomial 0xEDB88320, no initial or final inversion."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


def wait_until(cond: Callable[[], bool], timeout: float = 10.0, poll: float = 0.01) -> bool:
    """Poll `cond` every `poll` s until it holds (True) or `timeout` s have passed (its last value)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(poll)
    return cond()
