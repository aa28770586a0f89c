"""systemd's service notification protocol (sd_notify), without a dependency.

With `Type=notify` systemd passes `NOTIFY_SOCKET` (a Unix datagram socket path, or `@name` for
the abstract namespace) and, with `WatchdogSec=`, `WATCHDOG_USEC`. The daemon sends `READY=1`
once its loop runs, `WATCHDOG=1` from the loop at half the watchdog interval (a hung loop stops
sending and systemd restarts it), `STATUS=...` lines and `STOPPING=1` at shutdown. Without
`NOTIFY_SOCKET` every call does nothing. Send errors are counted, never raised.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping


class Notifier:
    """sd_notify for one process; `open()` connects when NOTIFY_SOCKET is set (constructor: no I/O)."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        self.address = env.get("NOTIFY_SOCKET") or None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        watchdog_for_us = usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid()))
        #: seconds between WATCHDOG=1 pings (half the interval systemd waits for), None without a watchdog
        self.watchdog_period = int(usec) / 2e6 if watchdog_for_us else None
        self.errors = 0
        self._sock: socket.socket | None = None
        self._next_watchdog = 0.0

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def open(self) -> None:
        if self.address is None or self._sock is not None:
            return
        addr = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            sock.connect(addr)
            sock.setblocking(False)
            self._sock = sock
        except OSError:
            self.errors += 1

    def notify(self, *fields: str) -> None:
        """Send `KEY=value` fields in one datagram."""
        if self._sock is None:
            return
        try:
            self._sock.send("\n".join(fields).encode())
        except OSError:
            self.errors += 1

    def ready(self, status: str = "") -> None:
        self.notify("READY=1", *((f"STATUS={status}",) if status else ()), f"MAINPID={os.getpid()}")

    def watchdog(self, now: float) -> None:
        """Ping the watchdog when due (`now`: monotonic s)."""
        if self.watchdog_period is None or now < self._next_watchdog:
            return
        self._next_watchdog = now + self.watchdog_period
        self.notify("WATCHDOG=1")

    def stopping(self) -> None:
        self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
