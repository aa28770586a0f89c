"""The telemetry publisher: the control loop's side output on zenoh, never blocking, never raising.

`Telemetry(settings, log)` only builds state; `open()` opens the zenoh session, declares one publisher
per key (encoding application/json, congestion control DROP) and the `<prefix>/config` queryable, and
starts the background thread. Keys and payloads: see the package docstring (`attctl.telemetry`).

`Telemetry` is the façade that decides what happens when, and puts together the parts that do the work:
- `settings.TelemetrySettings`  the validated settings (re-exported here);
- `channels.Channels`           the key layout and the zenoh wiring (session, publishers, queryable);
- `decimation.StateDecimator`   rate limiting of `state` to `state_hz` by the tick's time;
- `outbox.Outbox`               the bounded, never-blocking queue to the background thread;
- `config_query`                the redacted answer of the config queryable (`redact`, `answer_config`).

Publishing never blocks the tick: `publish_state` decimates and appends the sample to the bounded queue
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
import contextlib
import threading
import time
import weakref
from collections.abc import Callable
from typing import Any

from attctl.telemetry.channels import CONFIG, Channels
from attctl.telemetry.config_query import REDACTED, REDACTED_KEYS, answer_config, redact
from attctl.telemetry.decimation import StateDecimator
from attctl.telemetry.encoding import encode_json
from attctl.telemetry.outbox import IDLE_POLLS, POLL_S, QUEUE_MAX, Outbox
from attctl.telemetry.session import error_text, mask_secrets
from attctl.telemetry.settings import TelemetrySettings

#: Consecutive `put` failures after which telemetry turns itself off.
MAX_CONSECUTIVE_ERRORS = 3
#: Upper bound on close(): flush + undeclare + session close, s.
CLOSE_TIMEOUT_S = 3.0

#: The names other modules import from here (some defined in the modules above, re-exported).
__all__ = ["CLOSE_TIMEOUT_S", "IDLE_POLLS", "MAX_CONSECUTIVE_ERRORS", "POLL_S", "QUEUE_MAX", "REDACTED",
           "REDACTED_KEYS", "Telemetry", "TelemetrySettings", "answer_config", "redact"]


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
        self._decimator = StateDecimator(settings.state_hz)
        self._outbox = Outbox(QUEUE_MAX)
        self._channels = Channels(settings.key_prefix)
        self._closed = False
        self._lock = threading.Lock()
        self._published = 0
        self._errors = 0
        self._consecutive_errors = 0
        self._per_key: dict[str, int] = {}
        self._warned: set[str] = set()
        self._config_fn: Callable[[], dict] | None = None
        self._thread: threading.Thread | None = None
        #: After a successful `open()`: "listen", the locators the session really listens on (bound ports,
        #: e.g. "tcp/127.0.0.1:40097" for a configured "tcp/127.0.0.1:0"), and "connect", the endpoints it
        #: connects to (with a listen endpoint found in use). Empty before, and when open() failed.
        self.endpoints: dict[str, list[str]] = {"listen": [], "connect": []}
        self._opened = False

    @property
    def _session(self) -> Any:
        """The zenoh session (None unless open): for tests that act on it directly."""
        return self._channels.session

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
                # raises naming the setting: "telemetry off: telemetry.password_file: ..."
                self.endpoints = self._channels.open(self.settings, self._log, self._on_query)
                self._thread = threading.Thread(target=self._run, name=f"telemetry[{self._prefix}]", daemon=True)
                self._thread.start()
            except Exception as exc:  # never raise because of zenoh
                self._warn(f"telemetry off: {error_text(exc)}")
                self._channels.close()
                self.endpoints = {"listen": [], "connect": []}
                return self
            self.active = True
        atexit.register(_close_at_exit, weakref.ref(self))
        return self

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
        return self.active and self._decimator.due(t)

    def publish_state(self, t: float, sample: dict) -> None:
        """Offer the tick's state sample at time t (s); published if due under `state_hz`.

        Costs a few µs. `sample` is encoded later on the telemetry thread: do not mutate it afterwards.
        """
        if self.active and self._decimator.take(t):
            self._outbox.offer("state", sample)

    def publish(self, suffix: str, payload: dict) -> None:
        """Publish `payload` on f"{key_prefix}/{suffix}" (e.g. the SITL's "truth"); not decimated.

        Like publish_state, `payload` is encoded off-thread: do not mutate it afterwards.
        """
        if self.active:
            self._outbox.offer(suffix, payload)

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
        self._outbox.offer(suffix, data)

    def set_config_provider(self, fn: Callable[[], dict]) -> None:
        """The `<prefix>/config` queryable answers fn() (called on a zenoh thread; return a snapshot)."""
        self._config_fn = fn

    def stats(self) -> dict:
        """Counters: published, dropped (queue full), errors, queued, per-key published, active flag."""
        return {
            "active": self.active,
            "published": self._published,
            "dropped": self._outbox.dropped,
            "errors": self._errors,
            "queued": len(self._outbox),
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
        self._outbox.stop()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(CLOSE_TIMEOUT_S)
            if th.is_alive():
                self._warn("telemetry: close timed out; abandoning the zenoh session")
        elif th is None:
            self._channels.close()

    def __enter__(self) -> Telemetry:
        """`with Telemetry(settings) as tel:` opens on entry (never raises) and closes on exit."""
        return self.open()

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- telemetry thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._outbox.run(self._send)
        except Exception as exc:  # pragma: no cover - defensive: the thread must not die silently
            self.active = False
            self._warn(f"telemetry off: {exc}")
        finally:
            self._channels.close()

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
            self._channels.put(suffix, data)
        except Exception as exc:
            self._errors += 1
            self._consecutive_errors += 1
            if self._consecutive_errors >= MAX_CONSECUTIVE_ERRORS or self._channels.session_closed():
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

    def _on_query(self, query: Any) -> None:
        """Answer `<prefix>/config` with the provider's dict (or an error reply); never raises."""
        fn = self._config_fn
        hide = self.settings.security.files()
        try:
            answer_config(query, self._channels.key(CONFIG), None if fn is None else lambda: redact(fn(), hide))
        except Exception as exc:
            self._warn_once("query", f"telemetry: answering a config query failed: {exc}")


def _close_at_exit(ref: weakref.ReferenceType[Telemetry]) -> None:
    tel = ref()
    if tel is not None:
        tel.close()
