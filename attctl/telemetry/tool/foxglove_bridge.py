"""Live Foxglove WebSocket server bridging the telemetry, with bounded memory (the `foxglove` extra).

Foxglove's WebSocket protocol (subprotocol `foxglove.sdk.v1`, and the older name `foxglove.websocket.v1`),
served with `websockets`' threaded server. `FoxgloveBridge(host, port)` only keeps settings; `open()`
binds (port 0: the OS chooses, `.port` tells) and serves from its own threads. `write(key, ...)` gives a
key a channel the first time it is seen (topic = the key, encoding json, the key's JSON Schema from
`limits.channel_schema`), advertised to every client, and queues the sample (log time = receive time)
for every client subscribed to it. A write never waits for a client.

Bounds, whatever the clients or the publishers do:
- at most `max_clients` clients (MAX_CLIENTS): more are refused (HTTP 503 before the WebSocket opens,
  close code 1013 if one slips past), counted, one warning;
- each client (`foxglove_client.FoxgloveClient`) has a send queue of at most `client_backlog` bytes
  (CLIENT_BACKLOG_BYTES), the message being sent included, and a fixed kernel send buffer
  (SOCKET_SNDBUF): a message that does not fit is dropped for that client and counted (one warning for
  all clients); a client that has taken nothing off its full queue for `stall_s` seconds (STALL_S) is
  disconnected by `tick()` (counted) so that it frees its place. Control messages (serverInfo,
  advertise, status) go through the same queue and are never dropped: a client they do not fit is
  disconnected;
- at most `max_channels` keys get a channel (`limits.ChannelCap`: further keys' samples are dropped and
  counted, one warning), so the advertisement a new client receives is bounded too;
- what a client sends is bounded: messages of at most CLIENT_MESSAGE_MAX bytes, MAX_SUBSCRIPTIONS
  subscriptions per client, no compression.

The warnings say what is dropped, never anything taken from the wire. `close()` disconnects every client
and stops the server (bounded by the handshake timeout).
"""

from __future__ import annotations

import contextlib
import http
import itertools
import json
import logging
import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from attctl.telemetry.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING
from attctl.telemetry.tool.foxglove_client import FoxgloveClient
from attctl.telemetry.tool.limits import MAX_CHANNELS, ChannelCap, channel_schema
from attctl.telemetry.tool.terminal import warn as _stderr_warn

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
#: Subprotocols accepted, in order of preference (Foxglove's current name first).
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
#: Clients served at once; `--foxglove-max-clients` changes it.
MAX_CLIENTS = 8
#: Bytes queued for one client at most (about 1.2 s of 1 kHz state), the message being sent included.
CLIENT_BACKLOG_BYTES = 1 << 20
#: The kernel's send buffer of a client's socket, bytes (Linux doubles it; fixed, so that a client that does
#: not read holds no more kernel memory either; ~2.5 MB/s at 100 ms round trip, the state stream is < 1 MB/s).
SOCKET_SNDBUF = 128 << 10
#: A client whose full queue has not moved for this long is disconnected, s.
STALL_S = 10.0
#: Largest message a client may send (subscribe, unsubscribe: a few hundred bytes), bytes.
CLIENT_MESSAGE_MAX = 64 << 10
#: Subscriptions one client may hold.
MAX_SUBSCRIPTIONS = 1024
#: A client must finish its opening handshake within this, s (also bounds `close()`).
OPEN_TIMEOUT_S = 5.0
#: WebSocket close code "try again later" (RFC 6455 registry): refused for want of room.
TRY_AGAIN_LATER = 1013
EXTRA_HINT = "pip install 'attctl[foxglove]'"

_DATA = struct.Struct("<BIQ")  # messageData: opcode 1, subscription id, log time (ns)
_LOG = logging.getLogger("attctl.telemetry.foxglove")
_LOG.addHandler(logging.NullHandler())
_LOG.propagate = False  # the server's own records (handshake failures, ...) are counted, not printed


def server_missing() -> str:
    """Why the WebSocket server cannot run ("" when it can): the `websockets` package is missing."""
    try:
        import websockets.sync.server  # noqa: F401
    except ImportError as exc:
        return f"the websockets package (not importable: {exc})"
    return ""


class FoxgloveBridge:
    """The live WebSocket side of `attctl telemetry --foxglove` (module docstring). `write`, `tick`,
    `close` from one thread; clients are served from the server's threads."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, name: str = "attctl",
                 max_clients: int = MAX_CLIENTS, client_backlog: int = CLIENT_BACKLOG_BYTES,
                 max_channels: int = MAX_CHANNELS, stall_s: float = STALL_S,
                 warn: Callable[[str], None] = _stderr_warn) -> None:
        self.host = host
        self.requested_port = int(port)
        self.name = name
        self.max_clients = int(max_clients)
        self.client_backlog = int(client_backlog)
        self.stall_s = float(stall_s)
        self.port: int | None = None
        self.cap = ChannelCap("foxglove", max_channels, warn)
        self._warn = warn
        self._warned: set[str] = set()
        self._server: Any = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._channels: dict[str, dict[str, Any]] = {}  # key -> advertised channel
        self._ids = itertools.count(1)
        self._numbers = itertools.count(1)
        self._clients: tuple[FoxgloveClient, ...] = ()
        self._dropped_gone = 0  # messages dropped for clients since disconnected
        self.messages = 0
        self.refused = 0
        self.disconnected = 0
        self.session_id = str(time.time_ns())
        self.closed = False

    # -- life cycle ---------------------------------------------------------------------------------

    def open(self) -> FoxgloveBridge:
        """Bind and start serving (raises what binding raises, e.g. OSError: port in use)."""
        from websockets.sync.server import serve

        self._server = serve(self._handle, self.host, self.requested_port, subprotocols=list(SUBPROTOCOLS),
                             process_request=self._admit, compression=None, max_size=CLIENT_MESSAGE_MAX,
                             max_queue=4, open_timeout=OPEN_TIMEOUT_S, close_timeout=2.0, ping_interval=20.0,
                             ping_timeout=20.0, server_header=None, logger=_LOG)
        self.port = int(self._server.socket.getsockname()[1])
        self._thread = threading.Thread(target=self._server.serve_forever, name="foxglove-server", daemon=True)
        self._thread.start()
        return self

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def close(self) -> None:
        """Disconnect every client and stop the server (idempotent)."""
        if self.closed:
            return
        self.closed = True
        with self._lock:
            clients = self._clients
        for c in clients:
            c.abort()
        if self._server is not None:
            with contextlib.suppress(Exception):
                self._server.shutdown()
        if self._thread is not None:
            self._thread.join(OPEN_TIMEOUT_S + 5.0)
        self._server = None

    # -- the writer's side --------------------------------------------------------------------------

    def write(self, key: str, payload: dict, data: bytes, log_ns: int) -> None:
        """Forward one sample to the clients subscribed to its channel (advertising the channel first if
        the key is new and the channel limit admits it; otherwise the sample is dropped and counted)."""
        ch = self._channels.get(key)
        if ch is None:
            if not self.cap.admit(key, len(self._channels)):
                return
            ch = self._add_channel(key, payload)
        cid = ch["id"]
        for c in self._clients:
            subs = c.by_channel.get(cid)
            if subs:
                for sid in subs:
                    if not c.push(_DATA.pack(1, sid, log_ns) + data):
                        self._warn_once("slow", f"foxglove: a client is not reading fast enough: messages for it "
                                                f"are dropped (its queue of {self.client_backlog >> 10} KiB is full; "
                                                "counted)")
        self.messages += 1

    def _add_channel(self, key: str, payload: dict) -> dict[str, Any]:
        name, schema = channel_schema(key, payload)
        with self._lock:
            ch = {"id": next(self._ids), "topic": key, "encoding": MESSAGE_ENCODING, "schemaName": name,
                  "schemaEncoding": SCHEMA_ENCODING, "schema": schema.decode(), "metadata": {"zenoh_key": key}}
            self._channels[key] = ch
            advert = json.dumps({"op": "advertise", "channels": [ch]})
            for c in self._clients:
                self._control(c, advert)
        return ch

    def tick(self, now: float | None = None) -> None:
        """Disconnect the clients whose full queue has not moved for `stall_s` seconds."""
        now = time.monotonic() if now is None else now
        for c in self._clients:
            if c.stalled(now, self.stall_s):
                self._warn_once("stall", f"foxglove: disconnected a client that read nothing for {self.stall_s:g} s")
                self.disconnected += 1
                c.abort()

    # -- the server's side (its threads) ------------------------------------------------------------

    def _admit(self, connection: Any, _request: Any) -> Any:
        """Refuse the WebSocket upgrade (HTTP 503) while `max_clients` clients are connected."""
        if len(self._clients) >= self.max_clients:
            self._refuse()
            return connection.respond(http.HTTPStatus.SERVICE_UNAVAILABLE, "too many Foxglove clients\n")
        return None

    def _refuse(self) -> None:
        with self._lock:
            self.refused += 1
        self._warn_once("clients", f"foxglove: {self.max_clients} clients connected, the limit: refusing more "
                                   "(counted; see --foxglove-max-clients)")

    def _control(self, c: FoxgloveClient, text: str) -> None:
        """Queue a control message; a client it does not fit is disconnected (counted)."""
        if not c.push(text, control=True) and not c.closed:
            self._warn_once("control", "foxglove: disconnected a client whose queue is full")
            self.disconnected += 1
            c.abort()

    def _handle(self, ws: Any) -> None:
        with self._lock:
            full = len(self._clients) >= self.max_clients or self.closed
            if not full:
                c = FoxgloveClient(ws, next(self._numbers), self.client_backlog)
                self._clients = (*self._clients, c)
                self._control(c, json.dumps({"op": "serverInfo", "name": self.name, "capabilities": [],
                                             "supportedEncodings": [], "metadata": {},
                                             "sessionId": self.session_id}))
                if self._channels:
                    self._control(c, json.dumps({"op": "advertise", "channels": list(self._channels.values())}))
        if not full:
            with contextlib.suppress(OSError, AttributeError):
                ws.socket.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_SNDBUF)
        if full:
            self._refuse()
            with contextlib.suppress(Exception):
                ws.close(TRY_AGAIN_LATER, "too many clients")
            return
        c.thread.start()
        try:
            for message in ws:
                self._on_message(c, message)
        except Exception:  # the connection failed or was aborted: nothing to tell the client
            pass
        finally:
            c.abort()
            with self._lock:
                self._clients = tuple(x for x in self._clients if x is not c)
                self._dropped_gone += c.dropped
            c.thread.join(5.0)

    def _on_message(self, c: FoxgloveClient, message: str | bytes) -> None:
        """subscribe / unsubscribe; anything else gets a status (never echoing what was sent)."""
        if isinstance(message, bytes):
            self._status(c, "binary client messages are not supported")
            return
        try:
            doc = json.loads(message)
            op = doc["op"] if isinstance(doc, dict) else None
        except (ValueError, KeyError):
            self._status(c, "Invalid message: not a JSON object with an op")
            return
        if op == "subscribe":
            ids = {ch["id"] for ch in self._channels.values()}
            for sub in doc.get("subscriptions") or []:
                sid, cid = (sub.get("id"), sub.get("channelId")) if isinstance(sub, dict) else (None, None)
                if not (_u32(sid) and _u32(cid)):
                    self._status(c, "Invalid subscription")
                elif cid not in ids:
                    self._status(c, f"Unknown channel ID: {cid}")
                elif sid not in c.subs and len(c.subs) >= MAX_SUBSCRIPTIONS:
                    self._status(c, f"Too many subscriptions (at most {MAX_SUBSCRIPTIONS})")
                else:
                    c.subscribe(sid, cid)
        elif op == "unsubscribe":
            for sid in doc.get("subscriptionIds") or []:
                if _u32(sid):
                    c.unsubscribe(sid)
        else:
            self._status(c, "Unsupported operation")

    def _status(self, c: FoxgloveClient, text: str, level: int = 2) -> None:
        self._control(c, json.dumps({"op": "status", "level": level, "message": text}))

    def _warn_once(self, tag: str, message: str) -> None:
        if tag not in self._warned:
            self._warned.add(tag)
            self._warn(message)

    # -- figures ------------------------------------------------------------------------------------

    @property
    def clients(self) -> int:
        """Clients connected now."""
        return len(self._clients)

    @property
    def dropped(self) -> int:
        """Messages dropped for clients whose queue was full (connected or gone)."""
        return self._dropped_gone + sum(c.dropped for c in self._clients)

    @property
    def queued_bytes(self) -> int:
        """Bytes queued for all clients now."""
        return sum(c.queued for c in self._clients)

    def summary(self) -> str:
        """What was forwarded and what was refused or dropped, one line."""
        extra = [f"{n} {what}" for n, what in ((self.dropped, "messages dropped for slow clients"),
                                                (self.refused, "clients refused (limit)"),
                                                (self.disconnected, "clients disconnected (not reading)"),
                                                (self.cap.refused, "samples of keys beyond the channel limit dropped"))
                 if n]
        return (f"foxglove: {self.messages} messages forwarded on {len(self._channels)} channels"
                + "".join(f", {e}" for e in extra))


def _u32(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 1 << 32
