"""The telemetry publisher: the control loop's side output on zenoh, never blocking, never raising.

`Telemetry(settings, log)` only builds state; `open()` opens the zenoh session, declares one publisher
per key (encoding application/json, congestion control DROP) and the `<prefix>/config` queryable, and
starts the background thread. Keys and payloads: see the package docstring (`attctl.telemetry`).

Publishing never blocks the tick: `publish_state` decimates and appends the sample to a bounded deque
(a few µs; full → the sample is dropped and counted); the background thread encodes strict JSON
(`encoding.encode_json`) and `put`s it. Any zenoh failure, in `open()` or later, turns telemetry off with
a warning ("telemetry off: <reason>") through `log`; it never propagates to the caller.

Authentication and access control (`TelemetrySettings.user/password_file/users_file/zenoh_config`, see
`session.ZenohSecurity`) are read by `open()`; a refused file turns telemetry off with a warning naming
it (`check_files()` lets a caller refuse it first). The `<prefix>/config` answer is `redact`ed: no
password, and none of those files' paths.

With default settings every vehicle on the host is reachable at tcp/127.0.0.1:7447: the first vehicle
listens there; a later one finds the port in use and connects to it instead (listening on an ephemeral
loopback port, which gossip advertises to peers that join through the first one), see
`session.open_peer`.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import math
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from attctl.telemetry.encoding import encode_json
from attctl.telemetry.session import (
    DEFAULT_ENDPOINT,
    JSON_ENCODING,
    MODES,
    ZenohSecurity,
    declare_json_publisher,
    error_text,
    mask_secrets,
    open_peer,
    secure_base,
)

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
#: Keys whose values a published document never shows (file paths of secrets, passwords): "<redacted>".
REDACTED_KEYS = frozenset({"password", "password_file", "users_file", "zenoh_config"})
REDACTED = "<redacted>"


# ------------------------------------------------------------------------------------------ settings


@dataclass(frozen=True)
class TelemetrySettings:
    """Plain values for the telemetry session (the daemon maps its config onto these).

    mode: "peer" or "client"; listen/connect: zenoh endpoints ("tcp/127.0.0.1:7447"), listen is ignored in
    client mode, and an empty listen in peer mode means an OS-chosen loopback port (zenoh peers do not
    relay for each other, so a peer must be reachable to be seen by peers that learn of it by gossip);
    multicast_scouting: UDP multicast discovery (off: nothing leaves the host unless an endpoint says so);
    gossip: peers tell each other about peers; key_prefix: e.g. "attctl/1";
    state_hz: state decimation in Hz of the tick time t (0 = publish every call);
    user, password_file, users_file, zenoh_config: zenoh authentication and access control from files
    (`session.ZenohSecurity`; read by `open()`, checked by `check_files()`).
    """

    enabled: bool = True
    mode: str = "peer"
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = True
    key_prefix: str = "attctl/1"
    state_hz: float = 100.0
    user: str | None = None
    password_file: str | None = None
    users_file: str | None = None
    zenoh_config: str | None = None

    @classmethod
    def from_config(cls, tc: Any, sysid: int = 1) -> TelemetrySettings:
        """The settings of a `telemetry` config section (attctl.config.sections.TelemetryConfig), with
        {sysid} substituted in its key prefix."""
        return cls(enabled=tc.enabled, mode=tc.mode, listen=tuple(tc.listen), connect=tuple(tc.connect),
                   multicast_scouting=tc.multicast_scouting, gossip=tc.gossip,
                   key_prefix=tc.key_prefix.format(sysid=sysid), state_hz=tc.state_hz,
                   user=getattr(tc, "user", None), password_file=getattr(tc, "password_file", None),
                   users_file=getattr(tc, "users_file", None), zenoh_config=getattr(tc, "zenoh_config", None))

    @property
    def security(self) -> ZenohSecurity:
        """The authentication and access-control settings (config keys telemetry.*)."""
        return ZenohSecurity(self.user, self.password_file, self.users_file, self.zenoh_config)

    def check_files(self) -> None:
        """Raise ValueError (session.SecretFileError) naming the setting and the fix when a file the
        security settings name is missing, malformed or accessible by others; never shows a secret."""
        if self.enabled:
            self.security.check()

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):
            value = getattr(self, name)
            if isinstance(value, str):
                value = (value,)
            value = tuple(value)
            if not all(isinstance(ep, str) and ep.strip() for ep in value):
                raise ValueError(f"telemetry.{name}: endpoints must be non-empty strings, got {value!r}")
            object.__setattr__(self, name, value)
        for name in ("user", "password_file", "users_file", "zenoh_config"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value):
                raise ValueError(f"telemetry.{name}: expected a non-empty string or null, got {type(value).__name__}")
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


# ----------------------------------------------------------------------------------------- publisher


class Telemetry:
    """Publishes the daemon's telemetry on zenoh without ever blocking or failing the caller.

    Life cycle: `Telemetry(settings, log)` (no I/O) → `open()` (session, publishers, queryable, thread;
    failures leave `active` False with a "telemetry off: …" warning) → publish_* → `close()`.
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
        self._lock = threading.Lock()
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
        #: After a successful `open()`: "listen", the locators the session really listens on (bound ports,
        #: e.g. "tcp/127.0.0.1:40097" for a configured "tcp/127.0.0.1:0"), and "connect", the endpoints it
        #: connects to (with a listen endpoint found in use). Empty before, and when open() failed.
        self.endpoints: dict[str, list[str]] = {"listen": [], "connect": []}
        self._opened = False

    # -- setup -------------------------------------------------------------------------------------

    def open(self) -> Telemetry:
        """Open the zenoh session, declare the publishers and the config queryable, start the thread.

        Never raises: any failure logs "telemetry off: <reason>" through `log` and leaves `active` False;
        the caller keeps going (publish_* are then no-ops). On success `endpoints` holds the locators the
        session listens on, with the ports it really bound. Does nothing when disabled, when already
        opened, or after close(). Returns self, so `tel = Telemetry(settings, log).open()` reads as one.
        """
        with self._lock:  # close() waits for an open() in progress
            if self._opened or self._closed or not self.settings.enabled:
                return self
            self._opened = True
            try:
                self._start()
            except Exception as exc:  # never raise because of zenoh
                self._warn(f"telemetry off: {error_text(exc)}")
                self._teardown()
                self.endpoints = {"listen": [], "connect": []}
                return self
            self.active = True
        atexit.register(_close_at_exit, weakref.ref(self))
        return self

    def _start(self) -> None:
        s = self.settings
        base = secure_base(s.security)  # raises naming the setting: "telemetry off: telemetry.password_file: ..."
        self._session, self.endpoints = open_peer(s.mode, s.listen, s.connect, s.multicast_scouting, s.gossip,
                                                  self._log, base)
        for suffix in ("state", "loop", "status", "events"):
            self._declare(suffix)
        self._queryable = self._session.declare_queryable(f"{self._prefix}/config", self._on_query)
        self._thread = threading.Thread(target=self._run, name=f"telemetry[{self._prefix}]", daemon=True)
        self._thread.start()

    def _declare(self, suffix: str) -> Any:
        pub = declare_json_publisher(self._session, f"{self._prefix}/{suffix}")
        self._pubs[suffix] = pub
        return pub

    def _warn(self, msg: str) -> None:
        with contextlib.suppress(Exception):
            self._log(mask_secrets(msg))

    def _warn_once(self, tag: str, msg: str) -> None:
        if tag not in self._warned:
            self._warned.add(tag)
            self._warn(msg)

    # -- caller side (the control tick) --------------------------------------------------------------

    def state_due(self, t: float) -> bool:
        """Whether `publish_state(t, ...)` would publish (so a caller builds the sample only then); changes
        nothing."""
        if not self.active:
            return False
        return not (self._period and self._last_t <= t < self._due)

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
        """Flush what is queued, undeclare, close the session; returns within ~3 s (CLOSE_TIMEOUT_S).

        Idempotent, and safe whether or not open() ran (or succeeded); open() after close() does nothing.
        """
        with self._lock:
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
        """`with Telemetry(settings) as tel:` opens on entry (never raises) and closes on exit."""
        return self.open()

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
                self._warn(f"telemetry off: publishing {self._prefix}/{suffix} failed: {error_text(exc)}")
                return False
            self._warn_once(f"put:{suffix}",
                            f"telemetry: publishing {self._prefix}/{suffix} failed: {error_text(exc)}")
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
        fn = self._config_fn
        hide = self.settings.security.files()
        try:
            answer_config(query, f"{self._prefix}/config", None if fn is None else lambda: redact(fn(), hide))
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


def redact(doc: Any, hide: tuple[str, ...] = ()) -> Any:
    """A copy of `doc` fit to publish: the value of every key in REDACTED_KEYS (unless null) and every
    string that contains one of `hide` (the secret files' paths) or a password this process read become
    "<redacted>"."""
    if isinstance(doc, dict):
        return {k: (REDACTED if k in REDACTED_KEYS and v is not None else redact(v, hide)) for k, v in doc.items()}
    if isinstance(doc, (list, tuple)):
        return [redact(v, hide) for v in doc]
    if isinstance(doc, str):
        return REDACTED if any(h in doc for h in hide) or mask_secrets(doc) != doc else doc
    return doc


def answer_config(query: Any, key: str, fn: Callable[[], dict] | None) -> None:
    """Reply to one zenoh query on `key` with the JSON of fn(), or an error reply when there is no
    provider or it fails (its message in {"error": ...}). Raises only if replying itself fails."""
    if fn is None:
        query.reply_err(encode_json({"error": "no config provider"}), encoding=JSON_ENCODING)
        return
    try:
        data = encode_json(fn())
    except Exception as exc:
        query.reply_err(encode_json({"error": f"config provider failed: {exc}"}), encoding=JSON_ENCODING)
        return
    query.reply(key, data, encoding=JSON_ENCODING)
