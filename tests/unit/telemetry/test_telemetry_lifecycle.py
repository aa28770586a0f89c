"""The telemetry publisher's life cycle: the constructor does no I/O, `open()` does, `close()` is always safe.

Real zenoh sessions on loopback with explicit endpoints and multicast scouting off; every wait is on an
event or a condition with a generous bound, never a fixed sleep. Publishers listen on port 0 and report the
port zenoh bound (`Telemetry.endpoints`); the kernel's view of this process's listening sockets
(`procs.listening_tcp_ports`) checks that report and that nothing listens before `open()`.
"""

from __future__ import annotations

import errno
import os
import socket
import threading
import time
from collections.abc import Callable

import zenoh
from testkit import refusing_tcp_socket

from attctl import procs
from attctl.telemetry import EPHEMERAL_LOOPBACK, Telemetry, TelemetrySettings, zenoh_config_json


def listening() -> set[int]:
    """The TCP ports this process listens on (the kernel's view)."""
    return set(procs.listening_tcp_ports(os.getpid()))


def port_of(ep: str) -> int:
    return int(ep.rsplit(":", 1)[1])


def port_taken(port: int) -> bool:
    """Whether something listens on 127.0.0.1:port (SO_REUSEADDR: connections in TIME_WAIT do not count)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return True
            raise
    return False


def zenoh_client(ep: str) -> zenoh.Session:
    """A zenoh client session connected to `ep`; a client fails at once when nothing answers there."""
    return zenoh.open(zenoh.Config.from_json5(zenoh_config_json("client", [], [ep], False, True)))


def telemetry_threads(prefix: str) -> list[threading.Thread]:
    return [th for th in threading.enumerate() if th.name == f"telemetry[{prefix}]"]


def until(cond: Callable[[], bool], timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(0.02)
    return True


def test_constructor_opens_nothing_until_open() -> None:
    before = listening()
    logs: list[str] = []
    tel = Telemetry(TelemetrySettings(listen=(EPHEMERAL_LOOPBACK,), key_prefix="attctl/8", state_hz=0.0),
                    log=logs.append)
    try:
        # built, not opened: no listener, no session, no thread, publishing is a silent no-op
        assert not tel.active and tel.endpoints == {"listen": [], "connect": []}
        assert listening() - before == set()
        assert telemetry_threads("attctl/8") == []
        tel.publish_state(0.0, {"t": 0.0})
        tel.publish_event("not yet")
        assert tel.stats() == {"active": False, "published": 0, "dropped": 0, "errors": 0, "queued": 0,
                               "keys": {}}
        assert logs == []

        assert tel.open() is tel
        [ep] = tel.endpoints["listen"]  # the locator zenoh bound, not the configured port 0
        port = port_of(ep)
        assert tel.active and ep == f"tcp/127.0.0.1:{port}" and port > 0
        assert listening() - before == {port}  # the one new listener is the one reported
        assert port_taken(port)
        assert len(telemetry_threads("attctl/8")) == 1
        tel.open()  # idempotent: one session, one thread
        assert len(telemetry_threads("attctl/8")) == 1

        got = threading.Event()
        session = zenoh_client(ep)  # something listens on the endpoint now
        try:
            session.declare_subscriber("attctl/8/events", lambda _s: got.set())
            end = time.monotonic() + 10.0
            while not got.is_set() and time.monotonic() < end:
                tel.publish_event("probe")  # until the subscription has propagated to the publisher
                got.wait(0.05)
            assert got.is_set(), "no event reached a subscriber connected to the opened endpoint"
        finally:
            session.close()
    finally:
        tel.close()
    assert not tel.active
    assert until(lambda: not telemetry_threads("attctl/8"))
    assert until(lambda: not port_taken(port))
    assert logs == []


def test_close_is_safe_without_open_and_open_after_close_does_nothing() -> None:
    before = listening()
    tel = Telemetry(TelemetrySettings(listen=(EPHEMERAL_LOOPBACK,), key_prefix="attctl/9"))
    tel.close()
    tel.close()
    assert tel.open() is tel and not tel.active
    assert tel.endpoints == {"listen": [], "connect": []}
    assert listening() - before == set() and telemetry_threads("attctl/9") == []

    disabled = Telemetry(TelemetrySettings(enabled=False, key_prefix="attctl/12"))
    assert not disabled.open().active and telemetry_threads("attctl/12") == []
    disabled.close()


def test_open_failure_warns_and_leaves_it_off() -> None:
    logs: list[str] = []
    held = refusing_tcp_socket()  # nothing answers there, and the port stays ours
    dead = f"tcp/127.0.0.1:{held.getsockname()[1]}"
    tel = Telemetry(TelemetrySettings(mode="client", connect=(dead,), key_prefix="attctl/10"), log=logs.append)
    assert logs == []  # the constructor tried nothing
    tel.open()  # never raises
    try:
        assert not tel.active and len(logs) == 1 and logs[0].startswith("telemetry off:")
        assert telemetry_threads("attctl/10") == []
        tel.publish_state(0.0, {"t": 0.0})
        assert tel.endpoints == {"listen": [], "connect": []}
    finally:
        tel.close()
        held.close()


def test_with_block_opens_and_closes() -> None:
    with Telemetry(TelemetrySettings(listen=(EPHEMERAL_LOOPBACK,), key_prefix="attctl/11")) as tel:
        port = port_of(tel.endpoints["listen"][0])
        assert tel.active and port_taken(port)
    assert not tel.active
    assert until(lambda: not port_taken(port))
