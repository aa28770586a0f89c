"""Logging for the daemon: one logger ("attctl"), levels, a text or a JSON-lines format on stderr.

Text (the default): `[attctl HH:MM:SS] message`, the lines users and tests read (`ready {json}`,
`stopped: rotors commanded to zero; {json}`). JSON: one object per line,
`{"ts": <unix s>, "level": "info", "logger": "attctl", "msg": "..."}` — for journald/Loki/ELK.
Events keep their severity: a STATUSTEXT of severity WARNING is logged at WARNING, CRITICAL at
CRITICAL (MAV_SEVERITY → logging level by `level_of`).
"""

from __future__ import annotations

import json
import logging
import sys
import time

LOGGER = logging.getLogger("attctl")
LEVELS = ("debug", "info", "warning", "error", "critical")
FORMATS = ("text", "json")


class _TextFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"[attctl {time.strftime('%H:%M:%S', time.localtime(record.created))}] {record.getMessage()}"


class _JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return json.dumps({"ts": round(record.created, 6), "level": record.levelname.lower(),
                           "logger": record.name, "msg": record.getMessage()}, ensure_ascii=False)


class _StderrHandler(logging.StreamHandler):
    """A StreamHandler on whatever sys.stderr is at the time of each record (as print does), so that a
    redirected or replaced stderr (tests, `contextlib.redirect_stderr`) is honoured."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property  # type: ignore[override]
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value: object) -> None:
        pass


def setup_logging(level: str = "info", fmt: str = "text") -> None:
    """Send the attctl logger to stderr at `level` in `fmt` (replacing an earlier setup)."""
    if level not in LEVELS:
        raise ValueError(f"log level {level!r}: choose one of {', '.join(LEVELS)}")
    if fmt not in FORMATS:
        raise ValueError(f"log format {fmt!r}: choose one of {', '.join(FORMATS)}")
    handler = _StderrHandler()
    handler.setFormatter(_JsonFormatter() if fmt == "json" else _TextFormatter())
    LOGGER.handlers[:] = [handler]
    LOGGER.setLevel(level.upper())
    LOGGER.propagate = False


def level_of(mav_severity: int) -> int:
    """MAV_SEVERITY (0 emergency … 7 debug) → a logging level."""
    if mav_severity <= 2:
        return logging.CRITICAL
    return {3: logging.ERROR, 4: logging.WARNING, 5: logging.INFO, 6: logging.INFO}.get(mav_severity, logging.DEBUG)


def log(msg: str, level: int = logging.INFO) -> None:
    """One log line (set up on first use with the defaults)."""
    if not LOGGER.handlers:
        setup_logging()
    LOGGER.log(level, msg)
    for h in LOGGER.handlers:
        h.flush()
