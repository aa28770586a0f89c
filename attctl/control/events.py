"""Events, severities and command results: what the daemon's parts report, as plain values.

Pure (no I/O, no pymavlink): the numbers are MAVLink's (`MAV_SEVERITY`, `MAV_RESULT`), so the
adapters pass them through unchanged. `EventSink` rate-limits by key and hands each event to
one output callable (the service fans it out: log line, STATUSTEXT, Zenoh event); time is
passed in.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import IntEnum
from typing import NamedTuple


class Severity(IntEnum):
    """MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class Result(IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


class Notice(NamedTuple):
    """One STATUSTEXT-worthy event: text and severity; `key`/`min_interval` (s) rate-limit a flood."""

    text: str
    severity: Severity = Severity.INFO
    key: str | None = None
    min_interval: float = 0.0


class EventSink:
    """Rate-limited events to one output: `emit(now, text, ...)` drops an event whose `key` fired less
    than `min_interval` seconds ago (on the same clock `now`); everything else goes to `out(text, severity)`."""

    def __init__(self, out: Callable[[str, Severity], None] | None = None) -> None:
        self.out = out
        self._last: dict[str, float] = {}
        self.suppressed = 0

    def emit(self, now: float, text: str, severity: Severity = Severity.INFO, key: str | None = None,
             min_interval: float = 0.0) -> None:
        if key is not None:
            if now - self._last.get(key, -1e18) < min_interval:
                self.suppressed += 1
                return
            self._last[key] = now
        if self.out is not None:
            self.out(text, severity)

    def notice(self, now: float, n: Notice) -> None:
        self.emit(now, n.text, n.severity, n.key, n.min_interval)


class InjectedFault(RuntimeError):
    """Raised by the daemon's test-only fault hook (ATTCTL_TEST_FAULT), to test the safe stop."""
