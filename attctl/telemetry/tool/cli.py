"""`attctl telemetry`: subscribe to attctl's Zenoh telemetry and print it (or query a key once).

Output: one readable line per sample (`format_sample`), `--json` raw JSON lines, or `--rate` a per-key
rate table (`RateTable`); `--mcap FILE` / `--foxglove` feed an MCAP recorder / a live Foxglove server
instead (`sinks`; the mcap and foxglove extras). Exit 0 on Ctrl-C / SIGTERM / --duration / --count,
2 on usage errors (a missing extra included), 1 on failure. Sessions are opened through
`attctl.telemetry.session` (peer mode, multicast scouting off by default, connecting to
tcp/127.0.0.1:7447 where every vehicle of the host is reachable).

Nothing from the wire reaches the terminal raw: every key and payload printed goes through
`terminal.safe_text` (control characters and ESC sequences shown as `\u001b`-style escapes), one sample
per line of at most `terminal.LINE_MAX` characters. The subscriber hands samples from the zenoh callback
to a bounded inbox (`sinks.Inbox`, drop="oldest": when stdout does not keep up, the oldest waiting samples
are dropped and counted, with one warning; the newest are printed), so a blocked stdout cannot grow its
memory; the rate table keeps bounded state per key and at most `limits.MAX_CHANNELS` keys.

Authentication (zenoh's user/password, `--user` + `--password-file`, `--users-file` when listening) and
any other zenoh settings (`--zenoh-config FILE`: access control, TLS) come from files: see
`attctl.telemetry.session.ZenohSecurity`. A file holding a secret that group or others may access is
refused (exit 2, naming the file and the chmod that fixes it).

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
import signal
import sys
import time
from collections.abc import Sequence
from typing import Any

from attctl.telemetry.session import (
    DEFAULT_ENDPOINT,
    MODES,
    ZenohSecurity,
    address_in_use,
    check_config,
    check_key_expr,
    error_text,
    listen_locators,
    open_session,
    secure_base,
    zenoh_config_json,
    zenoh_missing,
)
from attctl.telemetry.tool.limits import MAX_CHANNELS
from attctl.telemetry.tool.sinks import MAX_CLIENTS, Inbox, subscribe_into
from attctl.telemetry.tool.terminal import LINE_MAX, safe_text

#: The plain subscriber's inbox: samples and bytes held while stdout is slow (then the oldest go).
PRINT_INBOX_MAX = 2048
PRINT_INBOX_BYTES = 4 << 20
#: Replies printed for one --query at most.
MAX_REPLIES = 1000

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
    """One readable line for a telemetry sample (state, loop, status, events; compact JSON otherwise),
    safe for a terminal (`terminal.safe_text`: no control character or ESC sequence from the wire, at
    most LINE_MAX characters)."""
    return safe_text(_format(key, payload), LINE_MAX)


def _format(key: str, payload: Any) -> str:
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
    """Per-key message rates over a sliding window of arrivals (like `ros2 topic hz`), in bounded memory.

    Arrivals are kept per key as buckets of BUCKET_S seconds (count, first and last arrival, shortest and
    longest gap): at most window_s / BUCKET_S + 1 buckets per key whatever the rate, and at most
    `max_keys` keys; samples of further keys are only counted (`other`, shown as one row)."""

    BUCKET_S = 0.1

    def __init__(self, window_s: float = 10.0, max_keys: int = MAX_CHANNELS) -> None:
        self.window_s = window_s
        self.max_keys = int(max_keys)
        self.buckets: dict[str, collections.deque[list[float]]] = {}
        self.last: dict[str, float] = {}
        self.totals: dict[str, int] = {}
        self.other = 0

    def add(self, key: str, now: float) -> None:
        """One arrival of `key` at `now` (s)."""
        if key not in self.totals and len(self.totals) >= self.max_keys:
            self.other += 1
            return
        d = self.buckets.setdefault(key, collections.deque())
        prev = self.last.get(key)
        gap = now - prev if prev is not None else math.nan
        idx = math.floor(now / self.BUCKET_S)
        if d and d[-1][0] == idx:
            b = d[-1]
            b[1] += 1
            b[3] = now
            if gap == gap:
                b[4] = min(b[4], gap)
                b[5] = max(b[5], gap)
        else:
            d.append([idx, 1, now, now, gap if gap == gap else math.inf, gap if gap == gap else -math.inf])
        self.last[key] = now
        self.totals[key] = self.totals.get(key, 0) + 1
        self._prune(d, now)

    def _prune(self, d: collections.deque[list[float]], now: float) -> None:
        while d and now - d[0][3] > self.window_s:
            d.popleft()

    def _row(self, key: str, now: float) -> str:
        d = self.buckets[key]
        self._prune(d, now)
        n = sum(int(b[1]) for b in d)
        last_s = sum(int(b[1]) for b in d if now - b[3] <= 1.0)
        gaps = [g for b in d for g in (b[4], b[5]) if math.isfinite(g)]
        if n >= 2 and gaps:
            span = d[-1][3] - d[0][2]
            avg = (n - 1) / span if span > 0 else math.inf
            avg_s, mn, mx = f"{avg:9.1f}", f"{min(gaps) * 1e3:8.2f}", f"{max(gaps) * 1e3:8.2f}"
        else:
            avg_s, mn, mx = f"{'-':>9}", f"{'-':>8}", f"{'-':>8}"
        return f"{safe_text(key, 120):<32} {last_s:9d} {avg_s} {mn} {mx} {self.totals[key]:9d}"

    def render(self, now: float) -> str:
        """The table: one row per key, sorted; keys and everything else safe for a terminal."""
        rows = [f"{'key':<32} {'rate_hz':>9} {'avg_hz':>9} {'min_ms':>8} {'max_ms':>8} {'count':>9}"]
        rows += [self._row(key, now) for key in sorted(self.totals)]
        if self.other:
            rows.append(f"(+{self.other} samples of keys beyond the first {self.max_keys})")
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
    rec.add_argument("--foxglove-max-clients", type=int, default=MAX_CLIENTS, metavar="N",
                     help=f"Foxglove clients served at once (default {MAX_CLIENTS}; more are refused)")
    rec.add_argument("--max-channels", type=int, default=MAX_CHANNELS, metavar="N",
                     help=f"keys given an MCAP / Foxglove channel (default {MAX_CHANNELS}; samples of further "
                          "keys are dropped and counted)")
    sec = p.add_argument_group("authentication and access control (zenoh's own; secrets from private files only)")
    sec.add_argument("--user", metavar="NAME", help="zenoh user to authenticate as (needs --password-file)")
    sec.add_argument("--password-file", metavar="FILE",
                     help="file whose first line is that user's password; refused if group or others may "
                          "access it (chmod 600)")
    sec.add_argument("--users-file", metavar="FILE",
                     help="'user:password' lines: the peers allowed to connect when this listens (zenoh's "
                          "dictionary_file); private like --password-file")
    sec.add_argument("--zenoh-config", metavar="FILE",
                     help="zenoh JSON5 configuration merged under these options (access_control, "
                          "transport.link.tls, ...); no inline password or private key")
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
    if args.max_channels < 1 or args.foxglove_max_clients < 1:
        return 2, "--max-channels and --foxglove-max-clients must be >= 1"
    return 0, ""


def _security(args: argparse.Namespace) -> ZenohSecurity:
    """The authentication and access-control options, named as on the command line in messages."""
    return ZenohSecurity(args.user, args.password_file, args.users_file, args.zenoh_config, what_user="--user",
                         what_password_file="--password-file", what_users_file="--users-file",
                         what_zenoh_config="--zenoh-config")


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
        base = secure_base(_security(args))
    except ValueError as exc:  # SecretFileError included: names the file and the fix, never a secret
        print(f"attctl telemetry: {error_text(exc)}", file=err)
        return 2
    try:
        cfg_json = zenoh_config_json(args.mode, args.listen, connect, args.multicast, True, base)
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
        print(f"attctl telemetry: {safe_text(error_text(exc), LINE_MAX)}", file=err)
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
            if ok_n + err_n >= MAX_REPLIES:
                print(f"attctl telemetry: more than {MAX_REPLIES} replies: the rest ignored", file=sys.stderr)
                break
            ok = reply.ok
            if ok is not None:
                print(_json_line(str(ok.key_expr), ok.payload.to_bytes()), flush=True)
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


def _json_line(key: str, raw: bytes) -> str:
    """{"key": ..., "payload": <the payload's JSON>} on one line (a payload that is not JSON is carried as
    a string), with every unsafe character as a JSON escape: the line means the same and cannot drive a
    terminal (`terminal.safe_text`)."""
    text = raw.decode("utf-8", "replace")
    try:
        json.loads(text)
    except ValueError:
        text = json.dumps(text)  # not JSON: carry it as a string
    return safe_text('{"key":' + json.dumps(key) + ',"payload":' + text + "}")


def _run_subscriber(session: Any, args: argparse.Namespace, deadline: float, ready_doc: dict) -> int:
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
                print(_json_line(key, raw), flush=True)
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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
