"""Zenoh telemetry: the side output of the control loop, and the `attctl telemetry` subscriber.

The only module of attctl that imports zenoh (DESIGN.md, "Zenoh telemetry (contract)").

Keys (prefix `attctl/<sysid>`, configurable), all JSON with encoding `application/json`:

- `<prefix>/state`  every tick or decimated to `state_hz` (by the tick's time t, s): t (s), seq, law, armed,
  mode, attitude [φ,θ,ψ] rad, rates [p,q,r] rad/s, ref (rad), ref_rate (rad/s), z1 (rad), z2 (rad/s),
  torque [u2,u3,u4] N·m commanded, torque_applied N·m after saturation, thrust N, rotor_speed [Ω1..Ω4]
  rad/s, saturated.
- `<prefix>/loop`   1 Hz: rate_hz, ticks, overruns, lateness_us {p50,p99,max}, compute_us {p50,p99,max},
  state_age_ms.
- `<prefix>/status` on change and 1 Hz: armed, mode, failsafe (null or reason), links.
- `<prefix>/events` on event: {"text", "severity", "wall_time"}.
- `<prefix>/config` queryable: whatever the config provider returns.

Publishing never blocks the tick: `publish_state` decimates and appends the sample to a bounded deque
(a few µs; full → the sample is dropped and counted); a background thread encodes strict JSON
(non-finite floats → null, numpy arrays/scalars → lists/numbers) and `put`s it on publishers declared once
per key with congestion control DROP. Any zenoh failure, at start or later, turns telemetry off with a
warning ("telemetry off: <reason>"); it never propagates to the caller.

With default settings every vehicle on the host is reachable at tcp/127.0.0.1:7447: the first vehicle
listens there; a later one finds the port in use and connects to it instead (listening on an ephemeral
loopback port, which gossip advertises to peers that join through the first one).
"""

from __future__ import annotations

import argparse
import atexit
import collections
import contextlib
import dataclasses
import enum
import json
import math
import numbers
import os
import queue
import re
import signal
import sys
import threading
import time
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import PurePath
from typing import Any

import numpy as np

try:
    import zenoh
except ImportError as _exc:  # pragma: no cover - eclipse-zenoh is a hard dependency
    zenoh = None  # type: ignore[assignment]
    _ZENOH_IMPORT_ERROR: str = str(_exc)
else:
    _ZENOH_IMPORT_ERROR = ""

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: What a peer with no listen endpoint listens on anyway (an OS-chosen loopback port), see Telemetry._open.
EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"
JSON_ENCODING = "application/json"
MODES = ("peer", "client")

#: Items the telemetry thread may hold before new ones are dropped (a few seconds of 1 kHz state).
QUEUE_MAX = 4096
#: Consecutive `put` failures after which telemetry turns itself off.
MAX_CONSECUTIVE_ERRORS = 3
#: Queue poll period of the telemetry thread while samples flow, s (bounds the added latency).
POLL_S = 0.002
#: Empty polls after which the thread sleeps until the next enqueue wakes it.
IDLE_POLLS = 250
#: Upper bound on close(): flush + undeclare + session close, s.
CLOSE_TIMEOUT_S = 3.0


# --------------------------------------------------------------------------------------------- JSON


def to_jsonable(obj: Any) -> Any:
    """A strict-JSON-ready copy of `obj`: non-finite floats → None, numpy → lists/numbers, tuples → lists.

    Dict keys become strings; Fractions and Paths become strings; dataclasses become dicts; enums their
    name; anything else its str().
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(to_jsonable(k)) if not isinstance(k, str) else k: to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, enum.Enum):
        return obj.name
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, numbers.Integral):
        return int(obj)
    if isinstance(obj, numbers.Rational):
        return str(obj)  # e.g. the exponent 1/7, exact
    if isinstance(obj, numbers.Real):
        return to_jsonable(float(obj))
    if isinstance(obj, (set, frozenset)):
        return [to_jsonable(v) for v in sorted(obj, key=str)]
    if isinstance(obj, (bytes, bytearray)):
        return obj.decode("utf-8", "replace")
    if isinstance(obj, PurePath):
        return str(obj)
    return str(obj)


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    return to_jsonable(obj)


def encode_json(obj: Any) -> bytes:
    """Strict compact JSON (UTF-8) of `obj`; never emits NaN/Infinity (see `to_jsonable`)."""
    try:
        text = json.dumps(obj, allow_nan=False, separators=(",", ":"), default=_default)
    except (ValueError, TypeError):  # a non-finite float or a non-string key: take the slow, safe path
        text = json.dumps(to_jsonable(obj), allow_nan=False, separators=(",", ":"))
    return text.encode()


# ------------------------------------------------------------------------------------------ settings


@dataclass(frozen=True)
class TelemetrySettings:
    """Plain values for the telemetry session (the daemon maps its config onto these).

    mode: "peer" or "client"; listen/connect: zenoh endpoints ("tcp/127.0.0.1:7447"), listen is ignored in
    client mode, and an empty listen in peer mode means an OS-chosen loopback port (zenoh peers do not
    relay for each other, so a peer must be reachable to be seen by peers that learn of it by gossip);
    multicast_scouting: UDP multicast discovery (off: nothing leaves the host unless an endpoint says so);
    gossip: peers tell each other about peers; key_prefix: e.g. "attctl/1";
    state_hz: state decimation in Hz of the tick time t (0 = publish every call).
    """

    enabled: bool = True
    mode: str = "peer"
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = True
    key_prefix: str = "attctl/1"
    state_hz: float = 100.0

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):
            value = getattr(self, name)
            if isinstance(value, str):
                value = (value,)
            value = tuple(value)
            if not all(isinstance(ep, str) and ep.strip() for ep in value):
                raise ValueError(f"telemetry.{name}: endpoints must be non-empty strings, got {value!r}")
            object.__setattr__(self, name, value)
        if self.mode not in MODES:
            raise ValueError(f"telemetry.mode: {self.mode!r} is not one of {', '.join(MODES)}")
        hz = self.state_hz
        if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not math.isfinite(hz) or hz < 0:
            raise ValueError(f"telemetry.state_hz: {hz!r} must be a finite number >= 0 (0 = every tick)")
        p = self.key_prefix
        if (not isinstance(p, str) or not p or p.startswith("/") or p.endswith("/") or "//" in p
                or any(c in p for c in "*$?#")):
            raise ValueError(f"telemetry.key_prefix: {p!r} must be a plain key like 'attctl/1' "
                             "(no wildcards, no leading/trailing '/')")


def zenoh_config_json(mode: str, listen: Sequence[str], connect: Sequence[str], multicast_scouting: bool,
                      gossip: bool) -> str:
    """The zenoh JSON5 configuration for these settings (client mode never listens)."""
    return json.dumps({
        "mode": mode,
        "listen": {"endpoints": list(listen) if mode == "peer" else []},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": bool(multicast_scouting)}, "gossip": {"enabled": bool(gossip)}},
    })


def _ephemeral(endpoint: str) -> str | None:
    """The same endpoint with port 0 (an OS-chosen port on the same address), or None if not host:port."""
    head, sep, tail = endpoint.partition("#")
    head, qsep, query = head.partition("?")
    addr, colon, port = head.rpartition(":")
    if not colon or not port.isdigit() or "/" not in addr or int(port) == 0:
        return None
    return f"{addr}:0{qsep}{query}{sep}{tail}"


def _reason(exc: BaseException) -> str:
    """The error text without zenoh's Rust source locations (" at /root/.cargo/...rs:61.")."""
    text = re.sub(r"\s*at /\S+?\.rs:\d+\.?", "", str(exc))
    return re.sub(r"\s+", " ", text).strip() or type(exc).__name__


def _in_use(message: str) -> bool:
    m = message.lower()
    return "in use" in m or "os error 98" in m or "eaddrinuse" in m


# ----------------------------------------------------------------------------------------- publisher


class Telemetry:
    """Publishes the daemon's telemetry on zenoh without ever blocking or failing the caller.

    All publish_* methods hand the payload to a background thread (bounded queue, drop + count when
    full). `publish_state` and `publish` pass the dict by reference — the caller must not mutate it (or
    arrays in it) afterwards; build a fresh dict per call (cheap). `publish_loop/status/event` snapshot
    their argument on the caller (they run at ~1 Hz).
    """

    def __init__(self, settings: TelemetrySettings, log: Callable[[str], None] = print) -> None:
        self.settings = settings
        self.active = False
        self._log = log
        self._prefix = settings.key_prefix
        self._period = 1.0 / settings.state_hz if settings.state_hz > 0 else 0.0
        self._tol = self._period * 1e-6 + 1e-12
        self._due = -math.inf
        self._due_exact = -math.inf
        self._last_t = -math.inf
        self._q: collections.deque[tuple[str, Any]] = collections.deque()
        self._qmax = QUEUE_MAX
        self._wake = threading.Event()
        self._idle = False
        self._stop = False
        self._closed = False
        self._close_lock = threading.Lock()
        self._dropped = 0
        self._published = 0
        self._errors = 0
        self._consecutive_errors = 0
        self._per_key: dict[str, int] = {}
        self._warned: set[str] = set()
        self._config_fn: Callable[[], dict] | None = None
        self._session: Any = None
        self._pubs: dict[str, Any] = {}
        self._queryable: Any = None
        self._thread: threading.Thread | None = None
        self.endpoints: dict[str, list[str]] = {"listen": [], "connect": []}
        if not settings.enabled:
            return
        try:
            self._start()
        except Exception as exc:  # never raise because of zenoh
            self._warn(f"telemetry off: {_reason(exc)}")
            self._teardown()
            return
        self.active = True
        atexit.register(_close_at_exit, weakref.ref(self))

    # -- setup -------------------------------------------------------------------------------------

    def _start(self) -> None:
        if zenoh is None:
            raise RuntimeError(f"eclipse-zenoh is not installed ({_ZENOH_IMPORT_ERROR})")
        s = self.settings
        self._session = self._open(s)
        self._state_key = f"{self._prefix}/state"
        for suffix in ("state", "loop", "status", "events"):
            self._declare(suffix)
        self._queryable = self._session.declare_queryable(f"{self._prefix}/config", self._on_query)
        self._thread = threading.Thread(target=self._run, name=f"telemetry[{self._prefix}]", daemon=True)
        self._thread.start()

    def _open(self, s: TelemetrySettings) -> Any:
        listen = list(s.listen) if s.mode == "peer" else []
        if s.mode == "peer" and not listen:
            # zenoh peers do not relay for one another: a peer that does not listen is invisible to the
            # peers that learn of it by gossip (e.g. `attctl telemetry` connecting to the first vehicle)
            listen = [EPHEMERAL_LOOPBACK]
        connect = list(s.connect)
        for _attempt in range(len(listen) + 1):
            cfg = zenoh.Config.from_json5(zenoh_config_json(s.mode, listen, connect, s.multicast_scouting,
                                                            s.gossip))
            try:
                session = zenoh.open(cfg)
            except Exception as exc:
                msg = str(exc)
                if not (listen and _in_use(msg)):
                    raise
                busy = [ep for ep in listen if ep in msg] or [ep for ep in listen if _ephemeral(ep)]
                if not busy:
                    raise
                for ep in busy:
                    listen.remove(ep)
                    if ep not in connect:
                        connect.append(ep)
                    eph = _ephemeral(ep)
                    if eph and eph not in listen:
                        listen.append(eph)
                self._log(f"telemetry: {', '.join(busy)} already in use (another vehicle?); "
                          "connecting to it instead")
                continue
            self.endpoints = {"listen": listen, "connect": connect}
            return session
        raise RuntimeError(f"cannot listen on {', '.join(s.listen)}")

    def _declare(self, suffix: str) -> Any:
        pub = self._session.declare_publisher(
            f"{self._prefix}/{suffix}",
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self._pubs[suffix] = pub
        return pub

    def _warn(self, msg: str) -> None:
        with contextlib.suppress(Exception):
            self._log(msg)

    def _warn_once(self, tag: str, msg: str) -> None:
        if tag not in self._warned:
            self._warned.add(tag)
            self._warn(msg)

    # -- caller side (the control tick) --------------------------------------------------------------

    def publish_state(self, t: float, sample: dict) -> None:
        """Offer the tick's state sample at time t (s); published if due under `state_hz`.

        Costs a few µs. `sample` is encoded later on the telemetry thread: do not mutate it afterwards.
        """
        if not self.active:
            return
        p = self._period
        if p:
            if self._last_t <= t < self._due:
                return
            if t != t:  # NaN time: nothing sensible to decimate on
                return
            due = self._due_exact + p
            if t < self._last_t or t >= due:  # time went backwards, or a gap of more than one period
                due = t + p
            self._due_exact = due
            self._due = due - self._tol  # tolerate rounding in t = k·dt
            self._last_t = t
        q = self._q
        if len(q) >= self._qmax:
            self._dropped += 1
            return
        q.append(("state", sample))
        if self._idle:
            self._wake.set()

    def publish(self, suffix: str, payload: dict) -> None:
        """Publish `payload` on f"{key_prefix}/{suffix}" (e.g. the SITL's "truth"); not decimated.

        Like publish_state, `payload` is encoded off-thread: do not mutate it afterwards.
        """
        if not self.active:
            return
        self._enqueue(suffix, payload)

    def publish_loop(self, stats: dict) -> None:
        """Loop timing (1 Hz): rate_hz, ticks, overruns, lateness_us, compute_us, state_age_ms."""
        self._enqueue_snapshot("loop", stats)

    def publish_status(self, status: dict) -> None:
        """Vehicle status (on change and 1 Hz): armed, mode, failsafe (null or reason), links."""
        self._enqueue_snapshot("status", status)

    def publish_event(self, text: str, severity: str = "info") -> None:
        """A STATUSTEXT-worthy event."""
        self._enqueue_snapshot("events", {"text": str(text), "severity": str(severity),
                                          "wall_time": time.time()})

    def _enqueue_snapshot(self, suffix: str, payload: Any) -> None:
        if not self.active:
            return
        try:
            data = encode_json(payload)
        except Exception as exc:  # e.g. a circular structure: drop it, never raise
            self._errors += 1
            self._warn_once(f"encode:{suffix}", f"telemetry: cannot encode {suffix}: {exc}")
            return
        self._enqueue(suffix, data)

    def _enqueue(self, suffix: str, payload: Any) -> None:
        q = self._q
        if len(q) >= self._qmax:
            self._dropped += 1
            return
        q.append((suffix, payload))
        if self._idle:
            self._wake.set()

    def set_config_provider(self, fn: Callable[[], dict]) -> None:
        """The `<prefix>/config` queryable answers fn() (called on a zenoh thread; return a snapshot)."""
        self._config_fn = fn

    def stats(self) -> dict:
        """Counters: published, dropped (queue full), errors, queued, per-key published, active flag."""
        return {
            "active": self.active,
            "published": self._published,
            "dropped": self._dropped,
            "errors": self._errors,
            "queued": len(self._q),
            "keys": dict(self._per_key),
        }

    def close(self) -> None:
        """Flush what is queued, undeclare, close the session. Idempotent; returns within ~3 s."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self.active = False
        self._stop = True
        self._wake.set()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(CLOSE_TIMEOUT_S)
            if th.is_alive():
                self._warn("telemetry: close timed out; abandoning the zenoh session")
        elif th is None:
            self._teardown()

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- telemetry thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        # While samples flow the thread polls the queue every POLL_S (no wake-up call on the tick's path);
        # after IDLE_POLLS empty polls it sleeps on an Event that the next enqueue sets.
        q = self._q
        empty = 0
        try:
            while True:
                if q:
                    empty = 0
                    while q:
                        suffix, payload = q.popleft()
                        if not self._send(suffix, payload):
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
        except Exception as exc:  # pragma: no cover - defensive: the thread must not die silently
            self.active = False
            self._warn(f"telemetry off: {exc}")
        finally:
            self._idle = False
            self._teardown()

    def _send(self, suffix: str, payload: Any) -> bool:
        """Encode (if needed) and put one item; False when telemetry had to turn off."""
        if isinstance(payload, bytes):
            data = payload
        else:
            try:
                data = encode_json(payload)
            except Exception as exc:
                self._errors += 1
                self._warn_once(f"encode:{suffix}", f"telemetry: cannot encode {suffix}: {exc}")
                return True
        try:
            pub = self._pubs.get(suffix)
            if pub is None:
                pub = self._declare(suffix)
            pub.put(data)
        except Exception as exc:
            self._errors += 1
            self._consecutive_errors += 1
            if self._consecutive_errors >= MAX_CONSECUTIVE_ERRORS or self._session_closed():
                self.active = False
                self._warn(f"telemetry off: publishing {self._prefix}/{suffix} failed: {_reason(exc)}")
                return False
            self._warn_once(f"put:{suffix}",
                            f"telemetry: publishing {self._prefix}/{suffix} failed: {_reason(exc)}")
            return True
        self._consecutive_errors = 0
        self._published += 1
        self._per_key[suffix] = self._per_key.get(suffix, 0) + 1
        return True

    def _session_closed(self) -> bool:
        try:
            return bool(self._session is None or self._session.is_closed())
        except Exception:
            return True

    def _on_query(self, query: Any) -> None:
        """Answer `<prefix>/config` with the provider's dict (or an error reply); never raises."""
        try:
            fn = self._config_fn
            if fn is None:
                query.reply_err(encode_json({"error": "no config provider"}), encoding=JSON_ENCODING)
                return
            try:
                data = encode_json(fn())
            except Exception as exc:
                query.reply_err(encode_json({"error": f"config provider failed: {exc}"}),
                                encoding=JSON_ENCODING)
                return
            query.reply(f"{self._prefix}/config", data, encoding=JSON_ENCODING)
        except Exception as exc:
            self._warn_once("query", f"telemetry: answering a config query failed: {exc}")

    def _teardown(self) -> None:
        for obj in [self._queryable, *self._pubs.values()]:
            if obj is not None:
                with contextlib.suppress(Exception):
                    obj.undeclare()
        self._queryable = None
        self._pubs = {}
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()
        self._session = None


def _close_at_exit(ref: weakref.ReferenceType[Telemetry]) -> None:
    tel = ref()
    if tel is not None:
        tel.close()


# ----------------------------------------------------------------------------------------------- CLI


def _num(v: Any, fmt: str = "{:.3f}") -> str:
    if isinstance(v, bool) or v is None:
        return "-" if v is None else str(v)
    if isinstance(v, (int, float)):
        return fmt.format(v)
    return str(v)


def _vec(v: Any, fmt: str = "{:+.3f}") -> str:
    if isinstance(v, list):
        return "[" + " ".join(_num(x, fmt) for x in v) + "]"
    return _num(v, fmt)


def _pct(d: Any) -> str:
    if isinstance(d, dict):
        return "/".join(_num(d.get(k), "{:.0f}") for k in ("p50", "p99", "max"))
    return _num(d)


def _compact(v: Any, limit: int = 160) -> str:
    text = json.dumps(v, separators=(",", ":"), allow_nan=True)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def format_sample(key: str, payload: Any) -> str:
    """One readable line for a telemetry sample (state, loop, status, events; compact JSON otherwise)."""
    kind = key.rsplit("/", 1)[-1]
    if not isinstance(payload, dict):
        return f"{key} {_compact(payload)}"
    g = payload.get
    if kind == "state":
        parts = [f"t={_num(g('t'))}", f"seq={_num(g('seq'), '{}')}", f"law={_num(g('law'))}", f"mode={_num(g('mode'))}",
                 "ARMED" if g("armed") else "disarmed",
                 f"att={_vec(g('attitude'))}", f"ref={_vec(g('ref'))}", f"z1={_vec(g('z1'))}",
                 f"z2={_vec(g('z2'))}", f"torque={_vec(g('torque'), '{:+.4f}')}",
                 f"thrust={_num(g('thrust'), '{:.2f}')}", f"rotor={_vec(g('rotor_speed'), '{:.0f}')}"]
        if g("saturated"):
            parts.append("SAT")
        return f"{key} " + " ".join(parts)
    if kind == "loop":
        return (f"{key} rate={_num(g('rate_hz'), '{:.1f}')}Hz ticks={_num(g('ticks'), '{}')} "
                f"overruns={_num(g('overruns'), '{}')} lateness_us(p50/p99/max)={_pct(g('lateness_us'))} "
                f"compute_us(p50/p99/max)={_pct(g('compute_us'))} state_age={_num(g('state_age_ms'), '{:.1f}')}ms")
    if kind == "status":
        fs = g("failsafe")
        return (f"{key} {'ARMED' if g('armed') else 'disarmed'} mode={_num(g('mode'))} "
                f"failsafe={'-' if fs is None else fs} links={_compact(g('links'), 100)}")
    if kind == "events":
        return f"{key} [{g('severity', 'info')}] {g('text')}"
    fields = []
    for k, v in payload.items():
        if isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            fields.append(f"{k}={_vec(v)}")
        elif isinstance(v, (dict, list)):
            fields.append(f"{k}={_compact(v, 60)}")
        else:
            fields.append(f"{k}={_num(v)}")
    line = f"{key} " + " ".join(fields)
    return line if len(line) <= 300 else line[:297] + "..."


class RateTable:
    """Per-key message rates over a sliding window of arrival times (like `ros2 topic hz`)."""

    def __init__(self, window_s: float = 10.0) -> None:
        self.window_s = window_s
        self.arrivals: dict[str, collections.deque[float]] = {}
        self.totals: dict[str, int] = {}

    def add(self, key: str, now: float) -> None:
        d = self.arrivals.setdefault(key, collections.deque())
        d.append(now)
        self.totals[key] = self.totals.get(key, 0) + 1
        while d and now - d[0] > self.window_s:
            d.popleft()

    def render(self, now: float) -> str:
        rows = [f"{'key':<32} {'rate_hz':>9} {'avg_hz':>9} {'min_ms':>8} {'max_ms':>8} {'count':>9}"]
        for key in sorted(self.totals):
            d = self.arrivals[key]
            while d and now - d[0] > self.window_s:
                d.popleft()
            last_s = sum(1 for x in d if now - x <= 1.0)
            if len(d) >= 2:
                span = d[-1] - d[0]
                avg = (len(d) - 1) / span if span > 0 else math.inf
                gaps = np.diff(np.fromiter(d, float)) * 1e3
                mn, mx = f"{gaps.min():8.2f}", f"{gaps.max():8.2f}"
                avg_s = f"{avg:9.1f}"
            else:
                avg_s, mn, mx = f"{'-':>9}", f"{'-':>8}", f"{'-':>8}"
            rows.append(f"{key:<32} {last_s:9d} {avg_s} {mn} {mx} {self.totals[key]:9d}")
        if not self.totals:
            rows.append("(no samples yet)")
        return "\n".join(rows)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="attctl telemetry",
        description="Subscribe to attctl's Zenoh telemetry and print it. By default connects (peer mode, "
                    f"multicast scouting off) to {DEFAULT_ENDPOINT}, where every vehicle of the host is "
                    "reachable, and keeps retrying quietly until something answers.")
    p.add_argument("--key", default="attctl/**", help="key expression (default attctl/**; e.g. 'attctl/2/state', "
                   "'sitl/**')")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--rate", action="store_true", help="per-key message-rate table refreshed each second")
    out.add_argument("--json", action="store_true",
                     help='one JSON line per sample: {"key": ..., "payload": <raw JSON payload>}')
    out.add_argument("--query", metavar="SELECTOR",
                     help="query once (e.g. 'attctl/1/config'), print the replies as JSON lines, exit")
    p.add_argument("--connect", nargs="+", action="extend", default=[], metavar="EP",
                   help=f"endpoint(s) to connect to (default {DEFAULT_ENDPOINT} unless --listen is given)")
    p.add_argument("--listen", nargs="+", action="extend", default=[], metavar="EP",
                   help="endpoint(s) to listen on (peer mode), e.g. tcp/127.0.0.1:7447 to be the hub")
    p.add_argument("--mode", choices=MODES, default="peer", help="zenoh mode (default peer; client for a router)")
    p.add_argument("--multicast", action="store_true", help="enable multicast scouting (off by default)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--count", type=int, default=None, metavar="N", help="stop after N samples")
    return p


class _Stop(Exception):
    pass


def main(argv: Sequence[str] | None = None) -> int:
    """`attctl telemetry`: exit 0 on Ctrl-C / --duration / --count, 2 on usage errors, 1 on failure."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    err = sys.stderr
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print(f"attctl telemetry: --duration: {args.duration} must be a positive number of seconds", file=err)
        return 2
    if args.count is not None and args.count < 1:
        print(f"attctl telemetry: --count: {args.count} must be >= 1", file=err)
        return 2
    if zenoh is None:
        print(f"attctl telemetry: eclipse-zenoh is not installed ({_ZENOH_IMPORT_ERROR})", file=err)
        return 1
    selector = args.query or args.key
    try:
        zenoh.KeyExpr(selector.split("?", 1)[0])
    except Exception as exc:
        print(f"attctl telemetry: invalid key expression {selector!r}: {exc}", file=err)
        return 2
    if args.listen and args.mode == "client":
        print("attctl telemetry: --listen needs --mode peer (a client does not listen)", file=err)
        return 2
    connect = args.connect or ([] if args.listen else [DEFAULT_ENDPOINT])
    try:
        cfg_json = zenoh_config_json(args.mode, args.listen, connect, args.multicast, True)
        zenoh.Config.from_json5(cfg_json)
    except Exception as exc:
        print(f"attctl telemetry: bad endpoint or setting: {_reason(exc)}", file=err)
        return 2

    deadline = math.inf if args.duration is None else time.monotonic() + args.duration
    old_term = signal.getsignal(signal.SIGTERM)

    def _on_term(_sig: int, _frm: Any) -> None:
        raise _Stop

    with contextlib.suppress(ValueError):  # not the main thread: leave SIGTERM alone
        signal.signal(signal.SIGTERM, _on_term)
    session = None
    try:
        session = _open_retrying(cfg_json, args.mode, connect, deadline)
        if session is None:
            return 0
        if args.query:
            return _run_query(session, args.query, deadline)
        return _run_subscriber(session, args, deadline)
    except (KeyboardInterrupt, _Stop):
        return 0
    except BrokenPipeError:
        with contextlib.suppress(Exception):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:
        print(f"attctl telemetry: {_reason(exc)}", file=err)
        return 1
    finally:
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(signal.SIGTERM, old_term)


def _open_retrying(cfg_json: str, mode: str, connect: Sequence[str], deadline: float) -> Any:
    """zenoh.open, retrying quietly (client mode fails at once when no router answers) until deadline."""
    told = False
    while True:
        try:
            return zenoh.open(zenoh.Config.from_json5(cfg_json))
        except Exception as exc:
            if mode != "client" or _in_use(str(exc)):
                raise
            if not told:
                print(f"attctl telemetry: waiting for a zenoh router/peer at {', '.join(connect)} ...",
                      file=sys.stderr)
                told = True
        if time.monotonic() + 1.0 > deadline:
            return None
        time.sleep(1.0)


def _run_query(session: Any, selector: str, deadline: float) -> int:
    """Query until something answers (bounded by --duration, default 5 s); print replies as JSON lines."""
    end = min(deadline, time.monotonic() + 5.0) if deadline == math.inf else deadline
    while True:
        ok_n = err_n = 0
        for reply in session.get(selector, timeout=max(0.1, min(2.0, end - time.monotonic()))):
            ok = reply.ok
            if ok is not None:
                print(_json_line(str(ok.key_expr), ok.payload.to_bytes()), flush=True)
                ok_n += 1
            else:
                print(f"attctl telemetry: error reply: {reply.err.payload.to_string()}", file=sys.stderr)
                err_n += 1
        if ok_n or err_n:
            return 0 if ok_n else 1
        if time.monotonic() + 0.2 >= end:
            print(f"attctl telemetry: no reply to {selector!r}", file=sys.stderr)
            return 1
        time.sleep(0.2)


def _json_line(key: str, raw: bytes) -> str:
    text = raw.decode("utf-8", "replace")
    try:
        json.loads(text)
    except ValueError:
        text = json.dumps(text)  # not JSON: carry it as a string
    return '{"key":' + json.dumps(key) + ',"payload":' + text + "}"


def _run_subscriber(session: Any, args: argparse.Namespace, deadline: float) -> int:
    inbox: queue.SimpleQueue[tuple[float, str, bytes]] = queue.SimpleQueue()

    def on_sample(sample: Any) -> None:
        with contextlib.suppress(Exception):
            inbox.put((time.monotonic(), str(sample.key_expr), sample.payload.to_bytes()))

    sub = session.declare_subscriber(args.key, on_sample)
    table = RateTable() if args.rate else None
    tty = sys.stdout.isatty()
    next_table = time.monotonic() + 1.0
    received = 0
    try:
        while True:
            now = time.monotonic()
            if now >= deadline:
                break
            if table is not None and now >= next_table:
                _print_table(table, now, tty)
                next_table = now + 1.0
            wait = min(deadline - now, next_table - now if table is not None else 0.5)
            try:
                arrived, key, raw = inbox.get(timeout=max(0.0, wait))
            except queue.Empty:
                continue
            received += 1
            if table is not None:
                table.add(key, arrived)
            elif args.json:
                print(_json_line(key, raw), flush=True)
            else:
                try:
                    payload = json.loads(raw)
                except ValueError:
                    payload = raw.decode("utf-8", "replace")
                print(format_sample(key, payload), flush=True)
            if args.count is not None and received >= args.count:
                break
    finally:
        with contextlib.suppress(Exception):
            sub.undeclare()
    if table is not None:
        _print_table(table, time.monotonic(), tty)
    return 0


def _print_table(table: RateTable, now: float, tty: bool) -> None:
    text = table.render(now)
    if tty:
        sys.stdout.write("\x1b[H\x1b[2J" + text + "\n")
    else:
        sys.stdout.write(text + "\n\n")
    sys.stdout.flush()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
