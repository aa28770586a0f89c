"""`attctl telemetry`: subscribe to attctl's Zenoh telemetry and print it (or query a key once).

Output: one readable line per sample (`format_sample`), `--json` raw JSON lines, or `--rate` a per-key
rate table (`RateTable`); `--mcap FILE` / `--foxglove` feed an MCAP recorder / a live Foxglove server
instead (`sinks`; the mcap and foxglove extras). Exit 0 on Ctrl-C / SIGTERM / --duration / --count,
2 on usage errors (a missing extra included), 1 on failure. Sessions are opened through
`attctl.telemetry.session` (peer mode, multicast scouting off by default, connecting to
tcp/127.0.0.1:7447 where every vehicle of the host is reachable).

Once subscribed (subscriber, --mcap, --foxglove), a machine-readable line goes to stderr, like the
daemon's and the SITL's: `attctl telemetry: ready {"key": ..., "zenoh_listen": [...], "zenoh_connect":
[...]}` (plus "foxglove": the ws:// URL, "mcap": the file, when serving / recording). `zenoh_listen` holds
the locators really bound, so `--listen tcp/127.0.0.1:0` tells whoever started it where to connect.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import math
import os
import queue
import signal
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from attctl.telemetry.session import (
    DEFAULT_ENDPOINT,
    MODES,
    address_in_use,
    check_config,
    check_key_expr,
    error_text,
    listen_locators,
    open_session,
    zenoh_config_json,
    zenoh_missing,
)

# ------------------------------------------------------------------------------------------- format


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


# ---------------------------------------------------------------------------------------- command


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
    rec = p.add_argument_group("recording and live view (extras: pip install 'attctl[foxglove]')")
    rec.add_argument("--mcap", metavar="FILE",
                     help="record every key matched by --key into a new MCAP file (json + jsonschema channels, "
                          "one per key); closed cleanly on --duration, --count, Ctrl-C or SIGTERM")
    rec.add_argument("--foxglove", action="store_true",
                     help="serve the telemetry live to Foxglove (WebSocket, protocol foxglove.sdk.v1)")
    rec.add_argument("--foxglove-port", type=int, default=8765, metavar="PORT",
                     help="WebSocket port (default 8765; 0 = any free port, printed on the ready line)")
    rec.add_argument("--foxglove-host", default="127.0.0.1", metavar="HOST",
                     help="address the WebSocket server binds (default 127.0.0.1)")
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


#: What precedes the JSON of the ready line on stderr (attctl.procs.READY_RE matches it).
READY_PREFIX = "attctl telemetry: ready "


def print_ready(doc: dict) -> None:
    """The machine-readable ready line on stderr (see the module docstring)."""
    print(READY_PREFIX + json.dumps(doc), file=sys.stderr, flush=True)


def _bound(session: Any, mode: str, listen: Sequence[str]) -> list[str]:
    """The locators the session listens on (bound ports); the configured endpoints if zenoh won't say."""
    if not listen:
        return []
    try:
        return listen_locators(session, mode)
    except Exception as exc:
        print(f"attctl telemetry: {error_text(exc)}; reporting the configured listen endpoints", file=sys.stderr)
        return list(listen)


def _usage_error(args: argparse.Namespace) -> tuple[int, str]:
    """(exit code, message) of what is wrong with the arguments, (0, "") when nothing is."""
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        return 2, f"--duration: {args.duration} must be a positive number of seconds"
    if args.count is not None and args.count < 1:
        return 2, f"--count: {args.count} must be >= 1"
    usage = _check_sinks(args)
    if usage:
        return 2, usage
    missing = zenoh_missing()
    if missing:
        return 1, missing
    selector = args.query or args.key
    try:
        check_key_expr(selector.split("?", 1)[0])
    except Exception as exc:
        return 2, f"invalid key expression {selector!r}: {exc}"
    if args.listen and args.mode == "client":
        return 2, "--listen needs --mode peer (a client does not listen)"
    return 0, ""


def main(argv: Sequence[str] | None = None) -> int:
    """`attctl telemetry`: exit 0 on Ctrl-C / --duration / --count, 2 on usage errors, 1 on failure."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    err = sys.stderr
    code, message = _usage_error(args)
    if code:
        print(f"attctl telemetry: {message}", file=err)
        return code
    connect = args.connect or ([] if args.listen else [DEFAULT_ENDPOINT])
    try:
        cfg_json = zenoh_config_json(args.mode, args.listen, connect, args.multicast, True)
        check_config(cfg_json)
    except Exception as exc:
        print(f"attctl telemetry: bad endpoint or setting: {error_text(exc)}", file=err)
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
        ready = {"key": args.key, "zenoh_listen": _bound(session, args.mode, args.listen),
                 "zenoh_connect": list(connect)}
        if args.mcap or args.foxglove:
            return _run_sinks(session, args, deadline, ready)
        return _run_subscriber(session, args, deadline, ready)
    except (KeyboardInterrupt, _Stop):
        return 0
    except BrokenPipeError:
        with contextlib.suppress(Exception):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:
        print(f"attctl telemetry: {error_text(exc)}", file=err)
        return 1
    finally:
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(signal.SIGTERM, old_term)


def _check_sinks(args: argparse.Namespace) -> str:
    """Usage errors of --mcap / --foxglove ("" when fine), before anything is opened."""
    if not (args.mcap or args.foxglove):
        return ""
    if args.json or args.rate or args.query:
        return "--mcap/--foxglove cannot be combined with --json, --rate or --query"
    if not 0 <= args.foxglove_port <= 65535:
        return f"--foxglove-port: {args.foxglove_port} is not a port (0-65535)"
    from attctl.telemetry.tool.sinks import check_mcap_path, missing_extras

    return missing_extras(bool(args.mcap), args.foxglove) or (check_mcap_path(args.mcap) if args.mcap else "")


def _run_sinks(session: Any, args: argparse.Namespace, deadline: float, ready_doc: dict) -> int:
    from attctl.telemetry.tool import sinks

    with sinks.StopFlag() as stop:  # from here on SIGINT/SIGTERM end the loop instead of raising
        opened, ready = sinks.open_sinks(args.mcap, args.foxglove, args.foxglove_host, args.foxglove_port,
                                         args.key)
        from attctl.telemetry.tool.foxglove_bridge import FoxgloveBridge
        from attctl.telemetry.tool.recording import McapRecorder

        for s in opened:
            if isinstance(s, FoxgloveBridge):
                ready_doc["foxglove"] = s.url
            elif isinstance(s, McapRecorder):
                ready_doc["mcap"] = str(s.path)
        return sinks.run(session, args.key, opened, ready, deadline, args.count, stop,
                         on_subscribed=lambda: print_ready(ready_doc))


def _open_retrying(cfg_json: str, mode: str, connect: Sequence[str], deadline: float) -> Any:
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


def _run_subscriber(session: Any, args: argparse.Namespace, deadline: float, ready_doc: dict) -> int:
    inbox: queue.SimpleQueue[tuple[float, str, bytes]] = queue.SimpleQueue()

    def on_sample(sample: Any) -> None:
        with contextlib.suppress(Exception):
            inbox.put((time.monotonic(), str(sample.key_expr), sample.payload.to_bytes()))

    sub = session.declare_subscriber(args.key, on_sample)
    print_ready(ready_doc)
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
