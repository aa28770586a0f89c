"""`attctl telemetry --rate`: `RateTable`, per-key message rates in bounded memory. Pure: no I/O."""

from __future__ import annotations

import collections
import math

from attctl.telemetry.tool.limits import MAX_CHANNELS
from attctl.telemetry.tool.terminal import safe_text


class RateTable:
    """Per-key message rates over a sliding window of arrivals (like `ros2 topic hz`), in bounded memory.

    Arrivals are kept per key as buckets of BUCKET_S seconds (count, first and last arrival, shortest and
    longest gap): at most window_s / BUCKET_S + 1 buckets per key whatever the rate, and at most
    `max_keys` keys; samples of further keys are only counted (`other`, shown as one row)."""

    BUCKET_S = 0.1

    def __init__(self, window_s: float = 10.0, max_keys: int = MAX_CHANNELS) -> None:
        self.window_s = window_s
        self.max_keys = int(max_keys)
        self.buckets: dict[str, collections.deque[list[float]]] = {}
        self.last: dict[str, float] = {}
        self.totals: dict[str, int] = {}
        self.other = 0

    def add(self, key: str, now: float) -> None:
        """One arrival of `key` at `now` (s)."""
        if key not in self.totals and len(self.totals) >= self.max_keys:
            self.other += 1
            return
        d = self.buckets.setdefault(key, collections.deque())
        prev = self.last.get(key)
        gap = now - prev if prev is not None else math.nan
        idx = math.floor(now / self.BUCKET_S)
        if d and d[-1][0] == idx:
            b = d[-1]
            b[1] += 1
            b[3] = now
            if gap == gap:
                b[4] = min(b[4], gap)
                b[5] = max(b[5], gap)
        else:
            d.append([idx, 1, now, now, gap if gap == gap else math.inf, gap if gap == gap else -math.inf])
        self.last[key] = now
        self.totals[key] = self.totals.get(key, 0) + 1
        self._prune(d, now)

    def _prune(self, d: collections.deque[list[float]], now: float) -> None:
        while d and now - d[0][3] > self.window_s:
            d.popleft()

    def _row(self, key: str, now: float) -> str:
        d = self.buckets[key]
        self._prune(d, now)
        n = sum(int(b[1]) for b in d)
        last_s = sum(int(b[1]) for b in d if now - b[3] <= 1.0)
        gaps = [g for b in d for g in (b[4], b[5]) if math.isfinite(g)]
        if n >= 2 and gaps:
            span = d[-1][3] - d[0][2]
            avg = (n - 1) / span if span > 0 else math.inf
            avg_s, mn, mx = f"{avg:9.1f}", f"{min(gaps) * 1e3:8.2f}", f"{max(gaps) * 1e3:8.2f}"
        else:
            avg_s, mn, mx = f"{'-':>9}", f"{'-':>8}", f"{'-':>8}"
        return f"{safe_text(key, 120):<32} {last_s:9d} {avg_s} {mn} {mx} {self.totals[key]:9d}"

    def render(self, now: float) -> str:
        """The table: one row per key, sorted; keys and everything else safe for a terminal."""
        rows = [f"{'key':<32} {'rate_hz':>9} {'avg_hz':>9} {'min_ms':>8} {'max_ms':>8} {'count':>9}"]
        rows += [self._row(key, now) for key in sorted(self.totals)]
        if self.other:
            rows.append(f"(+{self.other} samples of keys beyond the first {self.max_keys})")
        if not self.totals:
            rows.append("(no samples yet)")
        return "\n".join(rows)
