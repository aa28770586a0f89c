"""attctl.daemon.sdnotify: the systemd notification datagrams, against a real Unix datagram socket."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from attctl.daemon.sdnotify import Notifier


def _bound(tmp_path: Path) -> tuple[socket.socket, str]:
    path = str(tmp_path / "notify.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(5.0)
    return s, path


def test_ready_watchdog_stopping(tmp_path: Path) -> None:
    sock, path = _bound(tmp_path)
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "400000"})
    assert n.enabled and n.watchdog_period == 0.2
    n.open()
    n.ready("flying")
    got = sock.recv(4096).decode().split("\n")
    assert "READY=1" in got and "STATUS=flying" in got and f"MAINPID={os.getpid()}" in got
    n.watchdog(10.0)
    n.watchdog(10.1)  # not due yet: nothing sent
    n.watchdog(10.21)
    assert sock.recv(4096) == b"WATCHDOG=1" and sock.recv(4096) == b"WATCHDOG=1"
    n.stopping()
    assert sock.recv(4096) == b"STOPPING=1"
    n.close()
    sock.close()


def test_abstract_namespace_socket() -> None:
    name = f"attctl-test-{os.getpid()}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(5.0)
    n = Notifier({"NOTIFY_SOCKET": "@" + name})
    n.open()
    n.ready()
    assert b"READY=1" in s.recv(4096)
    n.close()
    s.close()


def test_without_notify_socket_nothing_happens() -> None:
    n = Notifier({})
    n.open()
    n.ready()
    n.watchdog(1.0)
    n.stopping()
    assert not n.enabled and n.errors == 0 and n.watchdog_period is None


def test_watchdog_for_another_pid_is_ignored(tmp_path: Path) -> None:
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "x"), "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"})
    assert n.watchdog_period is None or os.getpid() == 1


def test_unreachable_socket_is_counted_not_raised(tmp_path: Path) -> None:
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "missing.sock")})
    n.open()
    n.ready()
    assert n.errors == 1
