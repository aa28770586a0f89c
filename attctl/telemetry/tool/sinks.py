"""`attctl telemetry --mcap FILE` / `--foxglove`: the subscriber feeding an MCAP recorder and/or a live
Foxglove server.

The zenoh callback only stamps the sample (receive time, Unix ns) and offers it to a bounded `Inbox`: it
never blocks, holds at most INBOX_MAX samples and INBOX_MAX_BYTES bytes, refuses samples larger than
SAMPLE_MAX_BYTES, and when full drops the newest (counted, one warning on stderr). The main thread
drains the inbox, decodes each payload once (a non-object is carried as {"value": ...}, non-JSON bytes
as {"text": ...}) and hands it to every sink (`recording.McapRecorder`, `foxglove_bridge.FoxgloveBridge`).
It stops on --duration, --count, Ctrl-C or SIGTERM — all four close the sinks the same way (MCAP summary
and footer written) — and says what it recorded (and lost) on stderr. Ready lines on stdout:
"mcap: recording KEY to FILE" and "foxglove: serving KEY on ws://HOST:PORT" (the bound port, also with
--foxglove-port 0).
"""

from __future__ import annotations

import collections
import contextlib
import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

from attctl.telemetry.encoding import encode_json, to_jsonable
from attctl.telemetry.tool.foxglove_bridge import MAX_CLIENTS
from attctl.telemetry.tool.limits import MAX_CHANNELS
from attctl.telemetry.tool.terminal import warn

#: Samples the inbox holds before it drops (about 16 s of 1 kHz state)...
INBOX_MAX = 16384
#: ... and bytes of keys + payloads (about 8 s of 1 kHz state; a flood of large samples stops here).
INBOX_MAX_BYTES = 8 << 20
#: Largest sample taken, bytes (attctl's are below 4 KiB); a larger one is dropped and counted.
SAMPLE_MAX_BYTES = 256 << 10
#: Longest wait for a sample before the stop flags and periodic flushes are looked at, s.
POLL_S = 0.1


class Sink(Protocol):
    def write(self, key: str, payload: dict, data: bytes, log_ns: int) -> None: ...
    def tick(self, now: float | None = None) -> None: ...
    def close(self) -> None: ...
    def summary(self) -> str: ...


class Inbox:
    """A bounded hand-over from the zenoh callback thread: `offer` never blocks, and the inbox never holds
    more than `maxsize` samples nor `max_bytes` bytes of keys and payloads.

    When full, `drop="newest"` drops the sample offered (what is kept is an unbroken prefix: recording)
    and `drop="oldest"` drops the oldest held (the newest wins: a live view whose reader fell behind).
    Either way `dropped` counts them; `oversize` counts samples above `sample_max` bytes, dropped at once.
    `warning()` says, once, why samples are being lost (for the reader's thread to print).
    """

    def __init__(self, maxsize: int = INBOX_MAX, max_bytes: int = INBOX_MAX_BYTES, drop: str = "newest",
                 sample_max: int = SAMPLE_MAX_BYTES) -> None:
        if drop not in ("newest", "oldest"):
            raise ValueError(f"drop: {drop!r} is not newest or oldest")
        self.maxsize = int(maxsize)
        self.max_bytes = int(max_bytes)
        self.sample_max = int(sample_max)
        self.drop = drop
        self._q: collections.deque[tuple[int, str, bytes]] = collections.deque()
        self._cond = threading.Condition(threading.Lock())
        self.bytes = 0
        self.peak_bytes = 0
        self.dropped = 0
        self.oversize = 0
        self.offered = 0
        self._warned = False

    @staticmethod
    def size_of(key: str, data: bytes) -> int:
        """What one sample counts against `max_bytes`: its key and payload, plus 100 bytes of overhead."""
        return len(key) + len(data) + 100

    def too_big(self, nbytes: int) -> bool:
        """Whether a payload of `nbytes` is dropped unread (counted in `oversize`); lets a caller skip
        copying it."""
        if nbytes > self.sample_max:
            with self._cond:
                self.offered += 1
                self.oversize += 1
            return True
        return False

    def offer(self, log_ns: int, key: str, data: bytes) -> bool:
        """Hand one sample over; False when it (or, with drop="oldest", an older one) was dropped."""
        size = self.size_of(key, data)
        with self._cond:
            self.offered += 1
            if len(data) > self.sample_max:
                self.oversize += 1
                return False
            q = self._q
            lost = False
            if self.drop == "newest":
                if len(q) >= self.maxsize or self.bytes + size > self.max_bytes:
                    self.dropped += 1
                    return False
            else:
                while q and (len(q) >= self.maxsize or self.bytes + size > self.max_bytes):
                    _, k, d = q.popleft()
                    self.bytes -= self.size_of(k, d)
                    self.dropped += 1
                    lost = True
            q.append((log_ns, key, data))
            self.bytes += size
            self.peak_bytes = max(self.peak_bytes, self.bytes)
            self._cond.notify()
            return not lost

    def get(self, timeout: float) -> tuple[int, str, bytes] | None:
        """The oldest sample held, waiting up to `timeout` s for one; None when none came."""
        with self._cond:
            if not self._q:
                self._cond.wait(max(0.0, timeout))
            if not self._q:
                return None
            item = self._q.popleft()
            self.bytes -= self.size_of(item[1], item[2])
            return item

    def __len__(self) -> int:
        return len(self._q)

    def warning(self) -> str:
        """The first time samples have been lost: a sentence saying so ("" otherwise, and ever after)."""
        if self._warned or not (self.dropped or self.oversize):
            return ""
        self._warned = True
        if self.dropped:
            which = "the oldest held" if self.drop == "oldest" else "the new ones"
            return (f"falling behind: inbox full ({self.maxsize} samples / {self.max_bytes >> 20} MiB), dropping "
                    f"{which} (counted; the total is said at the end)")
        return f"dropping samples larger than {self.sample_max >> 10} KiB (counted; the total is said at the end)"

    def lost_text(self) -> str:
        """", N dropped (inbox full), M too large" for the closing line ("" when nothing was lost)."""
        parts = []
        if self.dropped:
            parts.append(f"{self.dropped} dropped (inbox full, {self.drop} first)")
        if self.oversize:
            parts.append(f"{self.oversize} too large (> {self.sample_max} bytes)")
        return "".join(f", {p}" for p in parts)


def decode(data: bytes) -> tuple[dict, bytes]:
    """(payload object, its strict JSON bytes): a JSON object passes unchanged; anything else is wrapped,
    and NaN/Infinity literals (not JSON; attctl never sends them) become null."""
    loose: list[str] = []

    def constant(name: str) -> float:
        loose.append(name)
        return float("nan")

    try:
        payload = json.loads(data, parse_constant=constant)
    except ValueError:
        payload = {"text": data.decode("utf-8", "replace")}
        return payload, encode_json(payload)
    if isinstance(payload, dict) and not loose:
        return payload, data
    if not isinstance(payload, dict):
        payload = {"value": payload}
    payload = to_jsonable(payload)
    return payload, encode_json(payload)


def missing_extras(mcap: bool, foxglove: bool) -> str:
    """An error message naming the extra to install ("" when what the options need is importable)."""
    from attctl.telemetry.tool.foxglove_bridge import EXTRA_HINT, server_missing

    if foxglove:
        why = server_missing()
        if why:
            return f"--foxglove needs {why}: {EXTRA_HINT}"
    if mcap:
        try:
            import mcap.writer
        except ImportError as exc:
            return f"--mcap needs the mcap package ({exc}): pip install 'attctl[mcap]' (or 'attctl[foxglove]')"
    return ""


def check_mcap_path(path: str) -> str:
    """Why `path` cannot be a new MCAP file ("" when it can)."""
    p = Path(path)
    if p.exists():
        return f"--mcap: {path} already exists (remove it or choose another name)"
    if not p.parent.is_dir():
        return f"--mcap: directory {p.parent} does not exist"
    return ""


class StopFlag:
    """SIGINT and SIGTERM set a flag instead of raising, so no write is cut in the middle."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(ValueError):  # not the main thread: leave signals alone
                self._old[sig] = signal.signal(sig, self._set)
        return self

    def _set(self, sig: int, _frame: Any) -> None:
        self.signal = sig
        self.event.set()

    def __exit__(self, *_exc: object) -> None:
        for sig, old in self._old.items():
            with contextlib.suppress(ValueError, TypeError):
                signal.signal(sig, old)


def subscribe_into(session: Any, key: str, inbox: Inbox) -> Any:
    """Declare a subscriber on `key` whose callback only stamps each sample (receive time, Unix ns) and
    offers it to `inbox` (a payload above its size limit is counted and never copied); never blocks."""

    def on_sample(sample: Any) -> None:
        with contextlib.suppress(Exception):
            if not inbox.too_big(len(sample.payload)):
                inbox.offer(time.time_ns(), str(sample.key_expr), sample.payload.to_bytes())

    return session.declare_subscriber(key, on_sample)


def _feed_one(inbox: Inbox, sinks: Sequence[Sink], timeout: float) -> int:
    """Hand the next sample (waiting up to `timeout` s) to every sink, then let each tick; 1 if one came."""
    item = inbox.get(timeout)
    said = inbox.warning()
    if said:
        warn(said)
    if item is not None:
        log_ns, k, raw = item
        payload, data = decode(raw)
        for s in sinks:
            s.write(k, payload, data, log_ns)
    for s in sinks:
        s.tick()
    return int(item is not None)


def run(session: Any, key: str, sinks: Sequence[Sink], ready: Sequence[str], deadline: float,
        count: int | None, stop: StopFlag, inbox: Inbox | None = None,
        on_subscribed: Callable[[], None] | None = None) -> int:
    """Subscribe to `key` and feed every sample to `sinks` (already opened) until a stop; close them.
    Once subscribed: the `ready` lines on stdout, then `on_subscribed()` (the CLI's ready line)."""
    inbox = inbox or Inbox()
    err = sys.stderr
    received = 0
    sub = None
    try:
        sub = subscribe_into(session, key, inbox)
        for line in ready:
            print(line, flush=True)
        if on_subscribed is not None:
            on_subscribed()
        while not stop.event.is_set():
            now = time.monotonic()
            if now >= deadline:
                break
            received += _feed_one(inbox, sinks, min(POLL_S, deadline - now))
            if count is not None and received >= count:
                break
    finally:
        if sub is not None:
            with contextlib.suppress(Exception):
                sub.undeclare()
        rc = _close_all(sinks)
    print(f"attctl telemetry: {received} samples{inbox.lost_text()}", file=err)
    for s in sinks:
        print(s.summary(), file=err)
    return rc


def _close_all(sinks: Sequence[Sink]) -> int:
    rc = 0
    for s in sinks:
        try:
            s.close()
        except Exception as exc:
            print(f"attctl telemetry: closing {type(s).__name__} failed: {exc}", file=sys.stderr)
            rc = 1
    return rc


def open_sinks(mcap_path: str | None, foxglove: bool, host: str, port: int, key: str,
               max_channels: int = MAX_CHANNELS, max_clients: int = MAX_CLIENTS) -> tuple[list, list[str]]:
    """Open the requested sinks (each giving at most `max_channels` keys a channel; the bridge serving at
    most `max_clients`); returns (sinks, ready lines). Closes what it opened if one fails."""
    from attctl.telemetry.tool.foxglove_bridge import FoxgloveBridge
    from attctl.telemetry.tool.recording import McapRecorder

    sinks: list = []
    ready: list[str] = []
    try:
        if foxglove:  # first: a port in use then leaves no empty MCAP file behind
            br = FoxgloveBridge(host, port, max_clients=max_clients, max_channels=max_channels).open()
            sinks.append(br)
            ready.append(f"foxglove: serving {key} on {br.url}")
        if mcap_path:
            sinks.append(McapRecorder(mcap_path, max_channels=max_channels).open())
            ready.append(f"mcap: recording {key} to {mcap_path}")
    except Exception:
        _close_all(sinks)
        raise
    return sinks, ready

