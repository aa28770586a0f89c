"""Rate limits for what a client can make the daemon say: STATUSTEXT notices (to every ground station)
and log lines, as PX4's commander prints a rejected mode at most once a second (`printRejectMode`).

`NoticeGate.allow(now, category, key)` is True at most once per `interval` seconds for each key (e.g.
each requested mode, each parameter), and at most `burst` times per `interval` for all the keys of a
category together, so that a flood varying the key (a hundred different modes) says no more than a
few lines a second either. Time is passed in (monotonic s).

Every text said here fits one STATUSTEXT (50 bytes of UTF-8, `STATUSTEXT_LEN`): `fit` picks the first of
several wordings that does, `shorten` cuts a longer one at a clause; the full text, when it did not fit, goes to
the daemon's log (`detail`). The chunking of a longer STATUSTEXT (attctl.gcs.services.statustext_chunks) stays
for the rare text that comes from elsewhere.
"""

from __future__ import annotations

import logging
from collections import deque

from attctl.control.events import EventSink, Severity

#: Bytes of text one STATUSTEXT carries.
STATUSTEXT_LEN = 50
_LOG = logging.getLogger("attctl.gcs")


def fits(text: str) -> bool:
    """True when `text` fits one STATUSTEXT."""
    return len(text.encode("utf-8")) <= STATUSTEXT_LEN


def fit(*candidates: str) -> str:
    """The first wording that fits one STATUSTEXT, else the last one shortened (`shorten`)."""
    for text in candidates:
        if fits(text):
            return text
    return shorten(candidates[-1])


def shorten(text: str) -> str:
    """`text` if it fits one STATUSTEXT; else cut before its last clause (", ", "; ", " (", ": ") that leaves it
    fitting, else cut between characters with "…" at the end."""
    if fits(text):
        return text
    for sep in (", ", "; ", " (", ": "):
        i = len(text)
        while (i := text.rfind(sep, 0, i)) > 0:
            if fits(text[:i]):
                return text[:i]
    out = ""
    for ch in text:
        if not fits(out + ch + "…"):
            break
        out += ch
    return out + "…"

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
             severity: Severity = Severity.WARNING, detail: str | None = None) -> bool:
        """Say `text` through `events` (STATUSTEXT, log, telemetry) if the gate allows it, shortened to one
        STATUSTEXT (`shorten`); `detail` (or the full text, when it was shortened) goes to the daemon's log only.
        True when said."""
        if not self.allow(now, category, key):
            return False
        short = shorten(text)
        events.emit(now, short, severity)
        if detail is None and short != text:
            detail = text
        if detail is not None:
            _LOG.info("%s", detail)
        return True
