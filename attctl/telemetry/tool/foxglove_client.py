"""One client of the Foxglove bridge (`foxglove_bridge.FoxgloveBridge`): `FoxgloveClient`, its bounded
send queue drained by its own sender thread, and its subscriptions.

The queue holds at most `budget` bytes, the message being sent included: a data message that does not
fit is dropped and counted (`dropped`; `full_since` marks when the queue filled up, so that the bridge
can disconnect a client that has taken nothing off it for too long: `stalled`); a control message that
does not fit makes `push` return False and the bridge disconnects the client. `abort()` disconnects at
once (a blocked send returns: the socket is shut down). The subscriptions are indexed both ways (id →
channel, channel → ids) so that the bridge's `write` finds a channel's subscribers without a scan.
"""

from __future__ import annotations

import collections
import contextlib
import socket
import threading
import time
from typing import Any


class FoxgloveClient:
    """One connected client (module docstring). Thread-safe: `push` from any thread, `subscribe` /
    `unsubscribe` from its handler; `thread` (the sender) is started by the bridge."""

    def __init__(self, ws: Any, number: int, budget: int) -> None:
        self.ws = ws
        self.number = number
        self.budget = budget
        self._cond = threading.Condition(threading.Lock())
        self._q: collections.deque[bytes | str] = collections.deque()
        self.queued = 0
        self.dropped = 0
        self.sent = 0
        self.closed = False
        self.full_since: float | None = None
        self.subs: dict[int, int] = {}  # subscription id -> channel id
        self.by_channel: dict[int, tuple[int, ...]] = {}  # channel id -> subscription ids
        self.thread = threading.Thread(target=self._send_loop, name=f"foxglove-client-{number}", daemon=True)

    def push(self, frame: bytes | str, control: bool = False) -> bool:
        """Queue one message; False when it does not fit (a data message is then dropped and counted; the
        caller disconnects a client a control message does not fit) or the client is gone."""
        size = len(frame)
        with self._cond:
            if self.closed:
                return False
            if self.queued + size > self.budget:
                if not control:
                    self.dropped += 1
                    if self.full_since is None:
                        self.full_since = time.monotonic()
                return False
            self._q.append(frame)
            self.queued += size
            self._cond.notify()
            return True

    def stalled(self, now: float, stall_s: float) -> bool:
        """Whether the queue has been full, with nothing sent, for longer than `stall_s`."""
        since = self.full_since
        return since is not None and now - since > stall_s

    def _send_loop(self) -> None:
        while True:
            with self._cond:
                while not self._q and not self.closed:
                    self._cond.wait()
                if self.closed:
                    return
                frame = self._q[0]
            try:
                self.ws.send(frame)
            except Exception:
                self.abort()
                return
            with self._cond:
                if self.closed:  # aborted meanwhile: the queue is already emptied
                    return
                self._q.popleft()
                self.queued -= len(frame)
                self.sent += 1
                self.full_since = None

    def subscribe(self, sub_id: int, channel_id: int) -> None:
        with self._cond:
            old = self.subs.get(sub_id)
            if old is not None:
                self._index_remove(sub_id, old)
            self.subs[sub_id] = channel_id
            self.by_channel[channel_id] = (*self.by_channel.get(channel_id, ()), sub_id)

    def unsubscribe(self, sub_id: int) -> None:
        with self._cond:
            old = self.subs.pop(sub_id, None)
            if old is not None:
                self._index_remove(sub_id, old)

    def _index_remove(self, sub_id: int, channel_id: int) -> None:
        rest = tuple(s for s in self.by_channel.get(channel_id, ()) if s != sub_id)
        if rest:
            self.by_channel[channel_id] = rest
        else:
            self.by_channel.pop(channel_id, None)

    def abort(self) -> None:
        """Disconnect at once (a blocked send returns), dropping what is queued. Idempotent."""
        with self._cond:
            if self.closed:
                return
            self.closed = True
            self._q.clear()
            self.queued = 0
            self._cond.notify_all()
        sock = getattr(self.ws, "socket", None)
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
