"""What `attctl telemetry` runs once its session is open (`cli.main` picks one): `run_query` (--query),
`run_subscriber` (print, --json, --rate), `run_sinks` (--mcap, --foxglove); with `open_retrying`, which
opens the session, and the ready line (`print_ready`) they print on stderr once subscribed.

Every runner returns the exit code (0: done or stopped, 1: failure) and leaves the session to its caller.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

from attctl.telemetry.session import address_in_use, error_text, listen_locators, open_session
from attctl.telemetry.tool.formatting import format_sample, json_line
from attctl.telemetry.tool.rates import RateTable
from attctl.telemetry.tool.sinks import Inbox, subscribe_into
from attctl.telemetry.tool.terminal import LINE_MAX, safe_text

#: The plain subscriber's inbox: samples and bytes held while stdout is slow (then the oldest go).
PRINT_INBOX_MAX = 2048
PRINT_INBOX_BYTES = 4 << 20
#: Replies printed for one --query at most.
MAX_REPLIES = 1000


#: What precedes the JSON of the ready line on stderr (attctl.procs.READY_RE matches it).
READY_PREFIX = "attctl telemetry: ready "


def print_ready(doc: dict) -> None:
    """The machine-readable ready line on stderr (see `cli`'s module docstring)."""
    print(READY_PREFIX + json.dumps(doc), file=sys.stderr, flush=True)


def bound_locators(session: Any, mode: str, listen: Sequence[str]) -> list[str]:
    """The locators the session listens on (bound ports); the configured endpoints if zenoh won't say."""
    if not listen:
        return []
    try:
        return listen_locators(session, mode)
    except Exception as exc:
        print(f"attctl telemetry: {error_text(exc)}; reporting the configured listen endpoints", file=sys.stderr)
        return list(listen)


def open_retrying(cfg_json: str, mode: str, connect: Sequence[str], deadline: float) -> Any:
    """Open a session, retrying quietly (client mode fails at once when no router answers) until deadline."""
    told = False
    while True:
        try:
            return open_session(cfg_json)
        except Exception as exc:
            if mode != "client" or address_in_use(str(exc)):
                raise
            if not told:
                print(f"attctl telemetry: waiting for a zenoh router/peer at {', '.join(connect)} ...",
                      file=sys.stderr)
                told = True
        if time.monotonic() + 1.0 > deadline:
            return None
        time.sleep(1.0)


def run_query(session: Any, selector: str, deadline: float) -> int:
    """Query until something answers (bounded by --duration, default 5 s); print replies as JSON lines."""
    end = min(deadline, time.monotonic() + 5.0) if deadline == math.inf else deadline
    while True:
        ok_n = err_n = 0
        for reply in session.get(selector, timeout=max(0.1, min(2.0, end - time.monotonic()))):
            if ok_n + err_n >= MAX_REPLIES:
                print(f"attctl telemetry: more than {MAX_REPLIES} replies: the rest ignored", file=sys.stderr)
                break
            ok = reply.ok
            if ok is not None:
                print(json_line(str(ok.key_expr), ok.payload.to_bytes()), flush=True)
                ok_n += 1
            else:
                text = safe_text(reply.err.payload.to_bytes().decode("utf-8", "replace"), LINE_MAX)
                print(f"attctl telemetry: error reply: {text}", file=sys.stderr)
                err_n += 1
        if ok_n or err_n:
            return 0 if ok_n else 1
        if time.monotonic() + 0.2 >= end:
            print(f"attctl telemetry: no reply to {selector!r}", file=sys.stderr)
            return 1
        time.sleep(0.2)


def run_sinks(session: Any, args: argparse.Namespace, deadline: float, ready_doc: dict) -> int:
    """Feed the MCAP recorder and / or the Foxglove server (`sinks.run`) until a stop; the ready line
    (with "foxglove": the ws:// URL, "mcap": the file) once subscribed."""
    from attctl.telemetry.tool import sinks

    with sinks.StopFlag() as stop:  # from here on SIGINT/SIGTERM end the loop instead of raising
        opened, ready = sinks.open_sinks(args.mcap, args.foxglove, args.foxglove_host, args.foxglove_port,
                                         args.key, max_channels=args.max_channels,
                                         max_clients=args.foxglove_max_clients)
        from attctl.telemetry.tool.foxglove_bridge import FoxgloveBridge
        from attctl.telemetry.tool.recording import McapRecorder

        for s in opened:
            if isinstance(s, FoxgloveBridge):
                ready_doc["foxglove"] = s.url
            elif isinstance(s, McapRecorder):
                ready_doc["mcap"] = str(s.path)
        return sinks.run(session, args.key, opened, ready, deadline, args.count, stop,
                         on_subscribed=lambda: print_ready(ready_doc))


def run_subscriber(session: Any, args: argparse.Namespace, deadline: float, ready_doc: dict) -> int:
    """Print (or tabulate) every sample until a stop. The zenoh callback only offers samples to a bounded
    inbox that drops the oldest when full: a slow or blocked stdout costs samples (counted, one warning,
    the total on stderr at the end), never memory."""
    inbox = Inbox(PRINT_INBOX_MAX, PRINT_INBOX_BYTES, drop="oldest")
    sub = subscribe_into(session, args.key, inbox)
    print_ready(ready_doc)
    table = RateTable(max_keys=args.max_channels) if args.rate else None
    tty = sys.stdout.isatty()
    next_table = time.monotonic() + 1.0
    received = 0
    try:
        while True:
            now = time.monotonic()
            if now >= deadline:
                break
            if table is not None and now >= next_table:
                _print_table(table, time.time(), tty)
                next_table = now + 1.0
            wait = min(deadline - now, next_table - now if table is not None else 0.5)
            item = inbox.get(max(0.0, wait))
            said = inbox.warning()
            if said:
                print(f"attctl telemetry: {said}", file=sys.stderr, flush=True)
            if item is None:
                continue
            arrived_ns, key, raw = item
            received += 1
            if table is not None:
                table.add(key, arrived_ns / 1e9)  # receive time (Unix s), stamped in the callback
            elif args.json:
                print(json_line(key, raw), flush=True)
            else:
                try:
                    payload = json.loads(raw)
                except ValueError:
                    payload = raw.decode("utf-8", "replace")
                print(format_sample(key, payload), flush=True)
            if args.count is not None and received >= args.count:
                break
    finally:  # also on Ctrl-C / SIGTERM (raised here, possibly inside a blocked print)
        with contextlib.suppress(Exception):
            sub.undeclare()
        lost = inbox.lost_text()
        if lost:
            with contextlib.suppress(Exception):
                print(f"attctl telemetry: {received} samples{lost}", file=sys.stderr, flush=True)
    if table is not None:
        _print_table(table, time.time(), tty)
    return 0


def _print_table(table: RateTable, now: float, tty: bool) -> None:
    text = table.render(now)
    if tty:
        sys.stdout.write("\x1b[H\x1b[2J" + text + "\n")
    else:
        sys.stdout.write(text + "\n\n")
    sys.stdout.flush()
