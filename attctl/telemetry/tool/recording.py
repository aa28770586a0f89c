"""MCAP recording of the telemetry: one json channel per key, a JSON Schema per channel (`schemas`).

`McapRecorder(path)` only keeps settings; `open()` creates the file (refusing to overwrite one) and writes
the header; `write(key, payload, data, log_ns)` adds one message; `close()` writes the summary (indexes,
statistics) and the footer. Uses the `mcap` package (the `mcap` / `foxglove` extras), imported by open().

Times (MCAP's are uint64 nanoseconds):
- log_time = when the recorder received the sample (Unix time, ns) — what Foxglove's timeline shows.
- publish_time = the sample's own time (`publish_time_ns`): for `state`, its `t` × 1e9 — the control
  clock (sim time in lockstep, time since the loop started in real time), so its epoch is the start of
  the flight, not 1970; for `events`, its `wall_time` (the publisher's Unix time); keys with no time of
  their own (`loop`, `status`, ...) use the log time, as the MCAP spec asks. Each channel's metadata
  names its publish-time clock.
- sequence = the state's `seq` (mod 2³²); a per-channel counter for the other keys.

Bounds (`limits`): at most `max_channels` keys get a channel (MAX_CHANNELS, 256): samples of further
keys are dropped and counted, with one warning; an inferred schema larger than SCHEMA_MAX_BYTES is
replaced by an open object schema.

Crash safety: messages are gathered in chunks (zstd) of at most `chunk_size` bytes and a chunk is closed
at least every `flush_s` seconds; the file is written unbuffered, so everything up to the last closed
chunk is in the kernel's hands at once. A recorder killed with SIGKILL leaves a file without summary or
footer that a streaming reader reads up to its last chunk (`read_mcap` here; the `mcap` CLI's `recover`
rebuilds the index); at most `flush_s` of samples are lost.
"""

from __future__ import annotations

import io
import math
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from attctl.telemetry.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, kind_of
from attctl.telemetry.tool.limits import MAX_CHANNELS, ChannelCap, channel_schema
from attctl.telemetry.tool.terminal import warn as _stderr_warn

#: Target uncompressed chunk size, bytes (about a second of 1 kHz state).
CHUNK_SIZE = 512 * 1024
#: A chunk is closed (and so on disk) at least this often while messages arrive, s.
FLUSH_S = 1.0
#: MCAP sequence numbers are uint32.
_SEQ_MOD = 1 << 32

PUBLISH_CLOCKS = {
    "state": "control clock: state.t × 1e9 (sim time in lockstep; s since the flight's start, not Unix time)",
    "events": "publisher's wall clock: events.wall_time × 1e9 (Unix time)",
}
LOG_CLOCK = "recorder's receive time (Unix time, ns)"


def publish_time_ns(kind: str, payload: dict, log_ns: int) -> int:
    """The sample's own time in ns (module docstring); the log time when it has none usable."""
    field = "t" if kind == "state" else "wall_time" if kind == "events" else None
    if field is not None:
        v = payload.get(field)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0 <= v < 1.8e10:
            return int(round(v * 1e9))
    return log_ns


class _Unbuffered:
    """The file as the mcap writer sees it: every write goes straight to the kernel (no user-space buffer
    a SIGKILL could lose), whole, and `flush` has nothing to do."""

    def __init__(self, raw: io.FileIO) -> None:
        self.raw = raw

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        done = 0
        while done < len(view):
            done += self.raw.write(view[done:]) or 0
        return done

    def tell(self) -> int:
        return self.raw.tell()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.raw.close()


class McapRecorder:
    """Records telemetry samples into an MCAP file (module docstring). Not thread-safe: one writer thread."""

    def __init__(self, path: str | os.PathLike[str], chunk_size: int = CHUNK_SIZE, flush_s: float = FLUSH_S,
                 compression: str = "zstd", clock: Any = time.monotonic, max_channels: int = MAX_CHANNELS,
                 warn: Callable[[str], None] = _stderr_warn) -> None:
        self.path = Path(path)
        self.chunk_size = int(chunk_size)
        self.flush_s = float(flush_s)
        self.compression = compression
        self._clock = clock
        self._file: _Unbuffered | None = None
        self._writer: Any = None
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._pending = 0
        self._last_flush = 0.0
        self.messages = 0
        self.chunks_flushed = 0
        self.per_key: dict[str, int] = {}
        self.cap = ChannelCap("mcap", max_channels, warn)
        self.closed = False

    def open(self) -> McapRecorder:
        """Create the file (exclusive: an existing file is an error) and write the MCAP header."""
        from mcap.writer import CompressionType, Writer

        from attctl import __version__

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if self.compression not in comp:
            raise ValueError(f"compression {self.compression!r} is not one of {', '.join(comp)}")
        raw = io.FileIO(self.path, "xb")
        self._file = _Unbuffered(raw)
        try:
            self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=comp[self.compression])
            self._writer.start(profile="", library=f"attctl {__version__} (mcap-python)")
            self._writer.add_metadata("attctl", {"log_time": LOG_CLOCK, "message_encoding": MESSAGE_ENCODING,
                                                 "schema_encoding": SCHEMA_ENCODING})
        except Exception:
            raw.close()
            raise
        self._last_flush = self._clock()
        return self

    def _channel(self, key: str, payload: dict) -> int:
        kind = kind_of(key)
        name, schema = channel_schema(key, payload)
        sid = self._writer.register_schema(name=name, encoding=SCHEMA_ENCODING, data=schema)
        meta = {"zenoh_key": key, "log_time": LOG_CLOCK, "publish_time": PUBLISH_CLOCKS.get(kind, LOG_CLOCK)}
        cid = self._writer.register_channel(topic=key, message_encoding=MESSAGE_ENCODING, schema_id=sid,
                                            metadata=meta)
        self._channels[key] = cid
        return cid

    def write(self, key: str, payload: dict, data: bytes, log_ns: int) -> None:
        """Add one sample: `payload` is the decoded JSON object, `data` its JSON bytes, `log_ns` receive time.
        A key with no channel yet gets one if `cap` admits it; otherwise the sample is dropped (counted)."""
        cid = self._channels.get(key)
        if cid is None:
            if not self.cap.admit(key, len(self._channels)):
                return
            cid = self._channel(key, payload)
        kind = kind_of(key)
        if kind == "state" and isinstance(payload.get("seq"), int):
            seq = payload["seq"] % _SEQ_MOD
        else:
            seq = self._seq.get(key, 0)
            self._seq[key] = (seq + 1) % _SEQ_MOD
        self._writer.add_message(channel_id=cid, log_time=log_ns, data=data,
                                 publish_time=publish_time_ns(kind, payload, log_ns), sequence=seq)
        self.messages += 1
        self._pending += 1
        self.per_key[key] = self.per_key.get(key, 0) + 1

    def tick(self, now: float | None = None) -> None:
        """Close the open chunk if it is older than `flush_s` (call often, e.g. whenever idle)."""
        now = self._clock() if now is None else now
        if self._writer is not None and self._pending and now - self._last_flush >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and write it out (a no-op without pending messages)."""
        if self._writer is None or not self._pending:
            return
        self._writer.flush()
        self._pending = 0
        self.chunks_flushed += 1
        self._last_flush = self._clock()

    def close(self) -> None:
        """Write the last chunk, the summary and the footer; close the file. Idempotent."""
        if self.closed:
            return
        self.closed = True
        writer, f = self._writer, self._file
        self._writer = self._file = None
        try:
            if writer is not None:
                writer.finish()
        finally:
            if f is not None:
                f.close()

    def size(self) -> int:
        """Bytes on disk so far."""
        try:
            return self.path.stat().st_size
        except OSError:
            return 0

    def summary(self) -> str:
        """What was recorded (and refused for want of a channel), one line."""
        lost = f", {self.cap.refused} samples of keys beyond the channel limit dropped" if self.cap.refused else ""
        return (f"mcap: {self.path}: {self.messages} messages on {len(self._channels) or len(self.per_key)} "
                f"channels, {self.size()} bytes{lost}")


def read_mcap(path: str | os.PathLike[str]) -> Iterator[tuple[Any, Any, Any]]:
    """(schema, channel, message) of every message in file order — also of a file cut short (no summary,
    no footer, a partial last record): reading stops after its last complete record."""
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as f:
        try:
            yield from NonSeekingReader(f).iter_messages(log_time_order=False)
        except EndOfFile:
            return
