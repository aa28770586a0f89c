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

This module is the command's entry point (`main`: parse, check, open, dispatch, clean up); the parts live
beside it: `arguments` (the parser and the usage checks), `runners` (opening the session, --query, the
subscriber, the sinks, the ready line), `formatting` (`format_sample`, the --json line) and `rates`
(`RateTable`). Their public names are re-exported here.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import time
from collections.abc import Sequence
from typing import Any

from attctl.telemetry.session import DEFAULT_ENDPOINT, check_config, error_text, secure_base, zenoh_config_json
from attctl.telemetry.tool.arguments import parser, security, usage_error
from attctl.telemetry.tool.formatting import format_sample, json_line
from attctl.telemetry.tool.rates import RateTable
from attctl.telemetry.tool.runners import (
    MAX_REPLIES,
    PRINT_INBOX_BYTES,
    PRINT_INBOX_MAX,
    READY_PREFIX,
    bound_locators,
    open_retrying,
    print_ready,
    run_query,
    run_sinks,
    run_subscriber,
)
from attctl.telemetry.tool.terminal import LINE_MAX, safe_text

#: The --json line's former, private name (tests call it).
_json_line = json_line

__all__ = ["MAX_REPLIES", "PRINT_INBOX_BYTES", "PRINT_INBOX_MAX", "READY_PREFIX", "RateTable", "format_sample",
           "json_line", "main", "print_ready"]


class _Stop(Exception):
    pass


def main(argv: Sequence[str] | None = None) -> int:
    """`attctl telemetry`: exit 0 on Ctrl-C / --duration / --count, 2 on usage errors, 1 on failure."""
    args = parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    err = sys.stderr
    code, message = usage_error(args)
    if code:
        print(f"attctl telemetry: {message}", file=err)
        return code
    connect = args.connect or ([] if args.listen else [DEFAULT_ENDPOINT])
    try:
        base = secure_base(security(args))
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
        session = open_retrying(cfg_json, args.mode, connect, deadline)
        if session is None:
            return 0
        if args.query:
            return run_query(session, args.query, deadline)
        ready = {"key": args.key, "zenoh_listen": bound_locators(session, args.mode, args.listen),
                 "zenoh_connect": list(connect)}
        if args.mcap or args.foxglove:
            return run_sinks(session, args, deadline, ready)
        return run_subscriber(session, args, deadline, ready)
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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
