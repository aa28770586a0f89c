"""Live Foxglove WebSocket server bridging the telemetry (Foxglove's own `foxglove-sdk`, the `foxglove` extra).

`FoxgloveBridge(host, port)` only keeps settings; `open()` starts the SDK's WebSocket server (protocol
`foxglove.sdk.v1`, also answering `foxglove.websocket.v1` clients) on its own context, so several bridges
can live in one process; `port` 0 lets the OS choose, and `.port` tells the bound one. `write(key, ...)`
advertises a channel the first time a key is seen (topic = the key, encoding json, the key's JSON Schema
from `schemas`) and logs the sample with log time = receive time; the SDK queues it per client
(`BACKLOG` messages, the oldest dropped when a client is slow) and sends it from its own threads, so a
write never waits for a client. `close()` stops the server.

A client subscribing the instant a new channel is advertised can be refused with a status "Unknown
channel ID: N": foxglove-sdk (0.30) queues the advertisement before it records the channel for that
client. The channel is known a moment later; subscribing again succeeds (the tests' client does).
"""

from __future__ import annotations

import contextlib
from typing import Any

from attctl.telemetry.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, schema_bytes, schema_for

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
#: Messages the SDK buffers per client before it drops the oldest.
BACKLOG = 4096
EXTRA_HINT = "pip install 'attctl[foxglove]'"


def sdk_missing() -> str:
    """Why the Foxglove SDK cannot be used ("" when it can): missing, or another package named foxglove."""
    try:
        import foxglove
    except ImportError as exc:
        return f"the Foxglove SDK (foxglove-sdk) is not installed ({exc})"
    if not hasattr(foxglove, "start_server") or not hasattr(foxglove, "Channel"):
        return "the installed 'foxglove' module is not Foxglove's SDK (pip package foxglove-sdk)"
    return ""


class FoxgloveBridge:
    """The live WebSocket side of `attctl telemetry --foxglove` (module docstring). One writer thread."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, name: str = "attctl",
                 backlog: int = BACKLOG) -> None:
        self.host = host
        self.requested_port = int(port)
        self.name = name
        self.backlog = int(backlog)
        self.port: int | None = None
        self._fg: Any = None
        self._ctx: Any = None
        self._server: Any = None
        self._channels: dict[str, Any] = {}
        self.messages = 0
        self.closed = False

    def open(self) -> FoxgloveBridge:
        """Start the WebSocket server (raises what the SDK raises, e.g. port in use)."""
        import foxglove

        self._fg = foxglove
        self._ctx = foxglove.Context()
        self._server = foxglove.start_server(name=self.name, host=self.host, port=self.requested_port,
                                             context=self._ctx, message_backlog_size=self.backlog)
        self.port = int(self._server.port)
        return self

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def write(self, key: str, payload: dict, data: bytes, log_ns: int) -> None:
        """Forward one sample (advertising its channel first if the key is new)."""
        ch = self._channels.get(key)
        if ch is None:
            name, schema = schema_for(key, payload)
            sch = self._fg.Schema(name=name, encoding=SCHEMA_ENCODING, data=schema_bytes(schema))
            ch = self._fg.Channel(key, schema=sch, message_encoding=MESSAGE_ENCODING, context=self._ctx,
                                  metadata={"zenoh_key": key})
            self._channels[key] = ch
        ch.log(data, log_time=log_ns)
        self.messages += 1

    def tick(self, now: float | None = None) -> None:
        """Nothing periodic to do (the SDK sends from its own threads)."""

    def close(self) -> None:
        """Stop the server (idempotent)."""
        if self.closed:
            return
        self.closed = True
        for ch in self._channels.values():
            with contextlib.suppress(Exception):  # closing is best effort
                ch.close()
        if self._server is not None:
            self._server.stop()
        self._server = None

    def summary(self) -> str:
        return f"foxglove: {self.messages} messages forwarded on {len(self._channels)} channels"
