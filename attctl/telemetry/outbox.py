"""The publisher's hand-off from the caller to its thread: `Outbox`, a bounded queue that never blocks.

The caller (the control tick) `offer`s (key suffix, payload) pairs: an append to a deque, or a drop
counted in `dropped` when `QUEUE_MAX` items wait already. The telemetry thread `run`s the drain loop:
while items flow it polls every POLL_S (no wake-up call on the tick's path); after IDLE_POLLS empty polls
it sleeps on an Event that the next `offer` sets. `stop()` ends the loop once what is queued is sent.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from typing import Any

#: Items the telemetry thread may hold before new ones are dropped (a few seconds of 1 kHz state).
QUEUE_MAX = 4096
#: Queue poll period of the telemetry thread while samples flow, s (bounds the added latency).
POLL_S = 0.002
#: Empty polls after which the thread sleeps until the next enqueue wakes it.
IDLE_POLLS = 250


class Outbox:
    """Bounded FIFO of (suffix, payload) from any caller to one draining thread (module docstring)."""

    def __init__(self, maxlen: int = QUEUE_MAX) -> None:
        self.maxlen = maxlen
        self.dropped = 0
        self._q: collections.deque[tuple[str, Any]] = collections.deque()
        self._wake = threading.Event()
        self._idle = False
        self._stop = False

    def __len__(self) -> int:
        return len(self._q)

    def offer(self, suffix: str, payload: Any) -> bool:
        """Queue one item; False (dropped and counted) when full. Never blocks."""
        q = self._q
        if len(q) >= self.maxlen:
            self.dropped += 1
            return False
        q.append((suffix, payload))
        if self._idle:
            self._wake.set()
        return True

    def stop(self) -> None:
        """Ask `run` to return once the queue is empty (wakes it if asleep)."""
        self._stop = True
        self._wake.set()

    def run(self, send: Callable[[str, Any], bool]) -> None:
        """Drain the queue into `send(suffix, payload)` until `stop()` (after what is queued) or until
        `send` returns False (the rest is left queued). Raises what `send` raises."""
        q = self._q
        empty = 0
        try:
            while True:
                if q:
                    empty = 0
                    while q:
                        suffix, payload = q.popleft()
                        if not send(suffix, payload):
                            return
                if self._stop:
                    return
                if empty < IDLE_POLLS:
                    empty += 1
                    if self._wake.wait(POLL_S):
                        self._wake.clear()
                    continue
                self._idle = True
                if not q and not self._stop:
                    self._wake.wait(1.0)
                self._wake.clear()
                self._idle = False
                empty = 0
        finally:
            self._idle = False
