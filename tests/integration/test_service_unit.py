"""Running under systemd (issue 15): a real daemon + SITL with `NOTIFY_SOCKET` and `WATCHDOG_USEC` set, as a
`Type=notify` unit with `WatchdogSec=` gets them. The notification socket here is a real Unix datagram socket
held by the test: READY=1 once the loop runs, WATCHDOG=1 pings at about half the interval while it flies,
STOPPING=1 at shutdown; `--log-format json` gives one JSON object per line on stderr. And the service's start-up
split (constructors do no I/O): `Daemon(...)` reads no file, `open()` reads the signing key file first."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import pytest
from testkit import Harness, recv

from attctl import procs
from attctl.config.schema import ConfigError, load_config
from attctl.config.sections import AttctlConfig
from attctl.daemon.service import Daemon
from attctl.mavlink.signing import signing_key_from_file

NOTIFY_TIMEOUT = 30.0


def _datagrams(sock: socket.socket, until: float) -> list[list[str]]:
    """Every notification received before `until` (monotonic s), each split into its KEY=value fields."""
    out = []
    while (left := until - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            out.append(sock.recv(4096).decode().split("\n"))
        except TimeoutError:
            break
    return out


def _wait_for(sock: socket.socket, field: str, timeout: float = NOTIFY_TIMEOUT) -> list[list[str]]:
    """Notifications up to and including the first that carries `field`; fails after `timeout` s."""
    seen: list[list[str]] = []
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            fields = sock.recv(4096).decode().split("\n")
        except TimeoutError:
            break
        seen.append(fields)
        if field in fields:
            return seen
    raise AssertionError(f"no {field} within {timeout} s; got {seen}")


def test_notify_socket_ready_watchdog_stopping_and_json_logs(harness: Harness, tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    try:
        sitl = harness.sitl("sim.speed=1.0")
        gcs = harness.gcs()
        d = harness.daemon(sitl, gcs, "mode=TRAJECTORY", "safety.auto_arm=true", extra=["--log-format", "json"],
                           env={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "400000"})
        before = _wait_for(sock, "READY=1")
        ready = before[-1]
        assert any(f.startswith("MAINPID=") and f[8:].isdigit() for f in ready), ready
        assert "WATCHDOG=1" not in sum(before[:-1], []), "watchdog pinged before READY"
        # it flies: the heartbeat says armed while the pings keep coming every ~0.2 s (WatchdogSec/2)
        assert recv(gcs, "HEARTBEAT", timeout=10, cond=lambda h: h.base_mode & 128) is not None
        pings = [f for f in _datagrams(sock, time.monotonic() + 1.5) if "WATCHDOG=1" in f]
        assert len(pings) >= 3, f"{len(pings)} WATCHDOG=1 in 1.5 s with WATCHDOG_USEC=400000"
        assert d.stop() == 0
        _wait_for(sock, "STOPPING=1", timeout=5.0)
    finally:
        sock.close()
    lines = [ln for ln in d.text().splitlines() if ln.startswith("{")]
    docs = [json.loads(ln) for ln in lines]
    assert docs, d.text()[-1500:]
    assert all({"ts", "level", "logger", "msg"} <= set(doc) for doc in docs)
    assert any("stopped" in doc["msg"] for doc in docs), [doc["msg"] for doc in docs][-5:]


def test_no_notify_socket_no_notifications(harness: Harness, tmp_path: Path) -> None:
    """Outside systemd (no NOTIFY_SOCKET) the daemon runs as ever: nothing is sent, the ready line is there."""
    sitl = harness.sitl("sim.speed=1.0")
    d = harness.daemon(sitl, None, env={"NOTIFY_SOCKET": ""})
    assert d.ready and d.stop() == 0


# ------------------------------------------------------------------ the signing key is read by open(), not built
def _daemon_cfg(sim: socket.socket, gcs: socket.socket, off: socket.socket, *sets: str) -> AttctlConfig:
    """A daemon's configuration sending to these held sockets; its own ports OS-chosen; no telemetry."""
    ends = (("sim", sim), ("gcs", gcs), ("offboard", off))
    links = [f"links.{n}=udpout:127.0.0.1:{procs.port_of(s)}" for n, s in ends]
    return load_config(AttctlConfig, None, [*links, "links.gcs_local_port=0", "links.offboard_local_port=0",
                                            "telemetry.enabled=false", "params.store=false", *sets])


def test_daemon_constructor_reads_no_key_file_open_refuses_a_missing_one(tmp_path: Path) -> None:
    """Constructors do no I/O: a Daemon whose signing.key_file does not exist is built without error; open()
    refuses it with the message the daemon has always given (ConfigError "signing.key_file: ...", exit 2)
    before it binds anything, and shutdown() then has nothing to stop."""
    missing = tmp_path / "no-such.key"
    with pytest.raises(OSError) as direct:
        signing_key_from_file(missing)
    with procs.udp_socket() as sim, procs.udp_socket() as gcs, procs.udp_socket() as off:
        d = Daemon(_daemon_cfg(sim, gcs, off, f"signing.key_file={missing}"))  # no error: nothing read
        assert d.key is None and not d.gcs.signing
        with pytest.raises(ConfigError) as opened:
            d.open()
        assert str(opened.value) == f"signing.key_file: {direct.value}"
        assert d.sim.link is None and all(lk.udp is None for lk in d.gcs)  # nothing bound
        d.shutdown()
        assert not d.opened


def test_daemon_open_reads_the_key_and_signs_every_link(tmp_path: Path) -> None:
    """The key read by open() signs the GCS links and the sim link: one signing state, a link id each."""
    key = bytes(range(32))
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(key)
    key_file.chmod(0o600)
    with procs.udp_socket() as sim, procs.udp_socket() as gcs, procs.udp_socket() as off:
        d = Daemon(_daemon_cfg(sim, gcs, off, f"signing.key_file={key_file}"))
        assert d.key is None and not d.sim.signed
        try:
            d.open()
            assert d.key == key and d.gcs.signing and d.gcs.signing_state is not None
            assert d.sim.signed and d.sim.codec.signing is d.gcs.signing_state  # one stream table for all links
            assert d.tick.sink is d.sim and d.reporter.sim is d.sim
            assert all(lk.codec.signing is d.gcs.signing_state for lk in d.gcs)
            assert len({lk.codec.link_id for lk in d.gcs} | {d.sim.codec.link_id}) == 3  # a link id each
        finally:
            d.shutdown()
