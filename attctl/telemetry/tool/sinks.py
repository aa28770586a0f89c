"""`attctl telemetry --mcap FILE` / `--foxglove`: the subscriber feeding an MCAP recorder and/or a live
Foxglove server.

The zenoh callback only stamps the sample (receive time, Unix ns) and offers it to a bounded `Inbox`
(never blocks; a full inbox drops and counts). The main thread drains the inbox, decodes each payload
once (a non-object is carried as {"value": ...}, non-JSON bytes as {"text": ...}) and hands it to every
sink (`recording.McapRecorder`, `foxglove_bridge.FoxgloveBridge`). It stops on --duration, --count,
Ctrl-C or SIGTERM — all four close the sinks the same way (MCAP summary and footer written) — and says
what it recorded on stderr. Ready lines on stdout: "mcap: recording KEY to FILE" and
"foxglove: serving KEY on ws://HOST:PORT" (the bound port, also with --foxglove-port 0).
"""

from __future__ import annotations

import contextlib
import json
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

from attctl.telemetry.encoding import encode_json, to_jsonable

#: Samples the inbox holds before it drops (about 16 s of 1 kHz state).
INBOX_MAX = 16384
#: Longest wait for a sample before the stop flags and periodic flushes are looked at, s.
POLL_S = 0.1


class Sink(Protocol):
    def write(self, key: str, payload: dict, data: bytes, log_ns: int) -> None: ...
    def tick(self, now: float | None = None) -> None: ...
    def close(self) -> None: ...
    def summary(self) -> str: ...


class Inbox:
    """A bounded hand-over from the zenoh callback thread: `offer` never blocks; full → dropped, counted."""

    def __init__(self, maxsize: int = INBOX_MAX) -> None:
        self._q: queue.Queue[tuple[int, str, bytes]] = queue.Queue(maxsize)
        self.dropped = 0
        self.offered = 0

    def offer(self, log_ns: int, key: str, data: bytes) -> None:
        self.offered += 1
        try:
            self._q.put_nowait((log_ns, key, data))
        except queue.Full:
            self.dropped += 1

    def get(self, timeout: float) -> tuple[int, str, bytes] | None:
        try:
            return self._q.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None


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
    from attctl.telemetry.tool.foxglove_bridge import EXTRA_HINT, sdk_missing

    if foxglove:
        why = sdk_missing()
        if why:
            return f"--foxglove needs {why}: {EXTRA_HINT}"
    if mcap:
        try:
            import mcap.writer  # noqa: F401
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


def run(session: Any, key: str, sinks: Sequence[Sink], ready: Sequence[str], deadline: float,
        count: int | None, stop: StopFlag, inbox: Inbox | None = None,
        on_subscribed: Callable[[], None] | None = None) -> int:
    """Subscribe to `key` and feed every sample to `sinks` (already opened) until a stop; close them.
    Once subscribed: the `ready` lines on stdout, then `on_subscribed()` (the CLI's ready line)."""
    inbox = inbox or Inbox()
    err = sys.stderr
    received = 0

    def on_sample(sample: Any) -> None:
        with contextlib.suppress(Exception):
            inbox.offer(time.time_ns(), str(sample.key_expr), sample.payload.to_bytes())

    sub = None
    try:
        sub = session.declare_subscriber(key, on_sample)
        for line in ready:
            print(line, flush=True)
        if on_subscribed is not None:
            on_subscribed()
        while not stop.event.is_set():
            now = time.monotonic()
            if now >= deadline:
                break
            item = inbox.get(min(POLL_S, deadline - now))
            if item is not None:
                log_ns, k, raw = item
                payload, data = decode(raw)
                for s in sinks:
                    s.write(k, payload, data, log_ns)
                received += 1
            for s in sinks:
                s.tick()
            if count is not None and received >= count:
                break
    finally:
        if sub is not None:
            with contextlib.suppress(Exception):
                sub.undeclare()
        rc = _close_all(sinks)
    lost = f", {inbox.dropped} dropped (inbox full)" if inbox.dropped else ""
    print(f"attctl telemetry: {received} samples{lost}", file=err)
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


def open_sinks(mcap_path: str | None, foxglove: bool, host: str, port: int, key: str) -> tuple[list, list[str]]:
    """Open the requested sinks; returns (sinks, ready lines). Closes what it opened if one fails."""
    from attctl.telemetry.tool.foxglove_bridge import FoxgloveBridge
    from attctl.telemetry.tool.recording import McapRecorder

    sinks: list = []
    ready: list[str] = []
    try:
        if foxglove:  # first: a port in use then leaves no empty MCAP file behind
            br = FoxgloveBridge(host, port).open()
            sinks.append(br)
            ready.append(f"foxglove: serving {key} on {br.url}")
        if mcap_path:
            sinks.append(McapRecorder(mcap_path).open())
            ready.append(f"mcap: recording {key} to {mcap_path}")
    except Exception:
        _close_all(sinks)
        raise
    return sinks, ready

