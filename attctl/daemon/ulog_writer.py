"""The daemon's ULog files (the encoding is attctl.daemon.ulog's): the whole run (`record.ulog`) and one file per
flight — arming to disarming, as PX4's logger does with SDLOG_MODE 0 — in the log directory (`record.log_dir`,
null: $XDG_STATE_HOME/attctl/log-<sysid>/, named by the UTC time of arming, YYYY-MM-DD_HH_MM_SS.ulg).

Crash safety: messages are collected whole in a buffer and written with one `write` per flush (at 1 Hz, or when
FLUSH_BYTES have gathered), each flush ending with a sync message; the file descriptor is unbuffered, so a
SIGKILLed daemon leaves a file that reads to its last flushed message. Parameters: their values at the start of
a file in its definitions, every change as a 'P' message after the tick that saw it. Events (the STATUSTEXTs)
as logged strings. At most MAX_FLIGHT_LOGS files stay in the log directory: the oldest go first.
"""

from __future__ import annotations

import math
import os
import platform
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

from attctl import __version__
from attctl.control.sample import TickSample
from attctl.daemon import ulog
from attctl.params.store import default_path
from attctl.params.table import PARAMS, LiveSettings, get_param

#: Buffered bytes that make a flush before the 1 Hz one.
FLUSH_BYTES = 256 * 1024
#: Per-flight files kept in the log directory (the oldest are deleted when a new flight starts).
MAX_FLIGHT_LOGS = 100
SUFFIX = ".ulg"


def default_log_dir(sysid: int) -> Path:
    """$XDG_STATE_HOME/attctl/log-<sysid> (or ~/.local/state/attctl/log-<sysid>)."""
    return default_path(sysid).parent / f"log-{sysid}"


def _release(version: str) -> int:
    """PX4's ver_sw_release: major << 24 | minor << 16 | patch << 8 | 0xFF (a release)."""
    parts = [int(p) if p.isdigit() else 0 for p in version.split(".")[:3]] + [0, 0, 0]
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | 0xFF


def _params(live: LiveSettings) -> dict[str, float]:
    return {p.name: get_param(live, p.name) for p in PARAMS}


class ULogFile:
    """One ULog file: `open(start_us, live)` writes the definitions, `sample` / `params` / `log` add messages,
    `flush` writes what gathered (one write of whole messages), `close` flushes and closes."""

    def __init__(self, path: str | Path, n_rotors: int, thrust_max: float, hardware: str,
                 rate_hz: float = 0.0) -> None:
        """`rate_hz`: data messages at most this often in control time (0: every tick)."""
        self.path = Path(path)
        self.period = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self._next_t = -math.inf
        self.n_rotors = n_rotors
        self.hardware = hardware
        self.encoder = ulog.TickEncoder(n_rotors, thrust_max)
        self._fd: int | None = None
        self._buf = bytearray()
        self._values: dict[str, float] = {}
        self._live: LiveSettings | None = None
        self.last_us = 0
        self.bytes_written = 0

    def infos(self) -> list[tuple[str, str | int, str]]:
        return [("sys_name", "attctl", "char"), ("ver_sw", __version__, "char"),
                ("ver_sw_release", _release(__version__), "uint32_t"), ("ver_hw", self.hardware, "char"),
                ("sys_os_name", platform.system(), "char"), ("sys_os_ver", platform.release(), "char"),
                ("sys_toolchain", platform.python_implementation(), "char"),
                ("sys_toolchain_ver", platform.python_version(), "char"), ("time_ref_utc", 0, "int32_t")]

    def open(self, start_us: int, live: LiveSettings) -> None:
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._live, self._values = live, _params(live)
        self.last_us = start_us
        self._buf += ulog.definitions(start_us, self.n_rotors, self.infos(), self._values.items())
        self.flush()

    def sample(self, s: TickSample, live: LiveSettings, clock: Callable[[], float] = time.monotonic,
               force: bool = False) -> None:
        """One tick's data (when `rate_hz` lets it through, or `force`; its latency from the state's arrival by
        `clock`, monotonic s), then the parameters `live` changed since the last tick."""
        if not force and s.t < self._next_t:
            if live is not self._live:
                self.params(live)
            return
        self._next_t = s.t + self.period - 1e-9  # decimated in control time (a period is never missed by rounding)
        rx = s.state_received
        self._buf += self.encoder.encode(s, math.nan if rx is None else clock() - rx)
        self.last_us = max(self.last_us, int(round(s.t * 1e6)))
        if live is not self._live:
            self.params(live)
        if len(self._buf) >= FLUSH_BYTES:
            self.flush(sync=False)

    def params(self, live: LiveSettings) -> None:
        self._live = live
        for name, value in _params(live).items():
            if self._values.get(name) != value:
                self._values[name] = value
                self._buf += ulog.parameter(name, value)

    def log(self, level: int, text: str) -> None:
        self._buf += ulog.logged_string(level, self.last_us, text)

    def flush(self, sync: bool = True) -> None:
        if self._fd is None or not self._buf:
            return
        if sync:
            self._buf += ulog.sync()
        view = memoryview(self._buf)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self.bytes_written += len(self._buf)
        del view
        self._buf.clear()

    def close(self) -> None:
        if self._fd is not None:
            try:
                self.flush()
            finally:
                os.close(self._fd)
                self._fd = None


class FlightLogs:
    """The daemon's ULogs (module docstring): `run_path` for the whole run (None: none), `log_dir` for one file per
    flight (None: none). `record(sample, live)` per tick, `log(severity, text)` per event, `flush()` at 1 Hz."""

    def __init__(self, run_path: str | Path | None, log_dir: str | Path | None, n_rotors: int, thrust_max: float,
                 hardware: str, clock: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time, rate_hz: float = 0.0) -> None:
        self.run_path = None if run_path is None else Path(run_path)
        self.log_dir = None if log_dir is None else Path(log_dir)
        self.args = (n_rotors, thrust_max, hardware, rate_hz)
        self.clock, self.wall = clock, wall
        self.run: ULogFile | None = None
        self.flight: ULogFile | None = None
        self._live: LiveSettings | None = None

    def open(self, live: LiveSettings) -> None:
        """Create the log directory; open the whole-run file (OSError when either cannot be)."""
        self._live = live
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        if self.run_path is not None:
            self.run = ULogFile(self.run_path, *self.args)
            self.run.open(0, live)

    def active(self) -> Path | None:
        """The per-flight file being written (None between flights)."""
        return None if self.flight is None else self.flight.path

    def _new_flight(self, s: TickSample, live: LiveSettings) -> None:
        assert self.log_dir is not None
        stamp = datetime.fromtimestamp(self.wall(), timezone.utc).strftime("%Y-%m-%d_%H_%M_%S")
        path, i = self.log_dir / f"{stamp}{SUFFIX}", 0
        while path.exists():
            i += 1
            path = self.log_dir / f"{stamp}_{i}{SUFFIX}"
        old = sorted(self.log_dir.glob("*" + SUFFIX))
        for p in old[:max(0, len(old) - MAX_FLIGHT_LOGS + 1)]:
            p.unlink(missing_ok=True)
        self.flight = ULogFile(path, *self.args)
        self.flight.open(max(0, int(round(s.t * 1e6))), live)

    def record(self, s: TickSample, live: LiveSettings) -> None:
        self._live = live
        run, flight, armed = self.run, self.flight, s.status.armed
        if flight is None and armed and self.log_dir is not None:
            self._new_flight(s, live)
            flight = self.flight
        if run is not None:
            run.sample(s, live, self.clock, not armed and flight is not None)
        if flight is not None:
            flight.sample(s, live, self.clock, not armed)
            if not armed:  # the disarming tick ends the flight's file
                flight.close()
                self.flight = None

    def log(self, severity: int, text: str) -> None:
        for f in (self.run, self.flight):
            if f is not None:
                f.log(severity, text)

    def flush(self) -> None:
        for f in (self.run, self.flight):
            if f is not None:
                f.flush()

    def close(self) -> None:
        for f in (self.run, self.flight):
            if f is not None:
                f.close()
        self.flight = None
