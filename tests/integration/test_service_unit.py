"""Running under systemd (issue 15): a real daemon + SITL with `NOTIFY_SOCKET` and `WATCHDOG_USEC` set, as a
`Type=notify` unit with `WatchdogSec=` gets them. The notification socket here is a real Unix datagram socket
held by the test: READY=1 once the loop runs, WATCHDOG=1 pings at about half the interval while it flies,
STOPPING=1 at shutdown; `--log-format json` gives one JSON object per line on stderr."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

from testkit import Harness, recv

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
