"""Bounds shared by the `attctl telemetry` sinks (MCAP recorder, Foxglove bridge), so that nothing a
publisher sends can grow the tool's memory or what it sends to every client without limit.

- `MAX_CHANNELS`: keys given a channel; samples of further keys are dropped and counted (one warning).
- `KEY_MAX_CHARS`: longer keys get no channel either (a topic is sent to every client).
- `SCHEMA_MAX_BYTES`: a schema inferred from a key's first sample (keys attctl does not know) larger than
  this is replaced by an open object schema (`channel_schema`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from attctl.telemetry.schemas import DRAFT, schema_bytes, schema_for

#: Keys a sink gives a channel (64 vehicles' four keys); `--max-channels` changes it.
MAX_CHANNELS = 256
#: Longest key given a channel, characters.
KEY_MAX_CHARS = 256
#: Largest inferred schema kept, bytes (attctl's own schemas are at most 3.5 KiB).
SCHEMA_MAX_BYTES = 8 << 10


class ChannelCap:
    """Which new keys a sink may give a channel: at most `max_channels` in all, none longer than
    KEY_MAX_CHARS. `refused` counts the samples turned away; the first refusal is said once through `warn`
    ("<what>: ..."), naming neither the key nor anything else from the wire."""

    def __init__(self, what: str, max_channels: int = MAX_CHANNELS,
                 warn: Callable[[str], None] | None = None) -> None:
        self.what = what
        self.max_channels = int(max_channels)
        self.refused = 0
        self._warn = warn
        self._warned = False

    def admit(self, key: str, open_channels: int) -> bool:
        """Whether a sample of `key`, which has no channel yet, may open one (`open_channels` are open)."""
        if len(key) <= KEY_MAX_CHARS and open_channels < self.max_channels:
            return True
        self.refused += 1
        if not self._warned and self._warn is not None:
            self._warned = True
            why = (f"a key longer than {KEY_MAX_CHARS} characters" if len(key) > KEY_MAX_CHARS
                   else f"more than {self.max_channels} keys")
            self._warn(f"{self.what}: {why}: samples of keys without a channel are dropped (counted; see "
                       "--max-channels)")
        return False


def channel_schema(key: str, payload: Any) -> tuple[str, bytes]:
    """(schema name, schema bytes) of `key`'s channel: `schemas.schema_for`, or an open object schema
    when that comes out larger than SCHEMA_MAX_BYTES."""
    name, schema = schema_for(key, payload)
    data = schema_bytes(schema)
    if len(data) > SCHEMA_MAX_BYTES:
        data = schema_bytes({"$schema": DRAFT, "title": name, "type": "object", "additionalProperties": True,
                             "description": "inferred schema too large: any object"})
    return name, data
