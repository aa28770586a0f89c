"""Rate limits for what a client can make the daemon say: STATUSTEXT notices (to every ground station)
and log lines, as PX4's commander prints a rejected mode at most once a second (`printRejectMode`).

`NoticeGate.allow(now, category, key)` is True at most once per `interval` seconds for each key (e.g.
each requested mode, each parameter), and at most `burst` times per `interval` for all the keys of a
category together, so that a flood varying the key (a hundred different modes) says no more than a
few lines a second either. Time is passed in (monotonic s).
"""

from __future__ import annotations

from collections import deque

from attctl.control.events import EventSink, Severity

#: Per key: once per INTERVAL s; per category: BURST times per INTERVAL s.
INTERVAL, BURST = 1.0, 3
#: Keys remembered at most (the oldest are forgotten; a forgotten key may speak again at once).
MAX_KEYS = 1024


class NoticeGate:
    """Per-key and per-category rate limits (module docstring); `suppressed` counts what was held back."""

    def __init__(self, interval: float = INTERVAL, burst: int = BURST) -> None:
        self.interval = interval
        self.burst = burst
        self._last: dict[tuple[str, str], float] = {}
        self._recent: dict[str, deque[float]] = {}
        self.suppressed = 0

    def allow(self, now: float, category: str, key: str = "") -> bool:
        """True when a notice of `category` / `key` may be said now (and it is counted as said)."""
        k = (category, key)
        last = self._last.get(k)
        recent = self._recent.setdefault(category, deque())
        while recent and now - recent[0] >= self.interval:
            recent.popleft()
        if (last is not None and now - last < self.interval) or len(recent) >= self.burst:
            self.suppressed += 1
            return False
        if last is None and len(self._last) >= MAX_KEYS:
            del self._last[next(iter(self._last))]
        self._last.pop(k, None)
        self._last[k] = now
        recent.append(now)
        return True

    def emit(self, events: EventSink, now: float, category: str, key: str, text: str,
             severity: Severity = Severity.WARNING) -> bool:
        """Say `text` through `events` (STATUSTEXT, log, telemetry) if the gate allows it; True when said."""
        if not self.allow(now, category, key):
            return False
        events.emit(now, text, severity)
        return True
