"""`attctl telemetry`'s command line: the argument parser (`parser`), the usage checks made before anything
is opened (`usage_error`, `check_sinks`), and the security options as `session.ZenohSecurity` (`security`).
"""

from __future__ import annotations

import argparse
import math

from attctl.telemetry.session import DEFAULT_ENDPOINT, MODES, ZenohSecurity, check_key_expr, zenoh_missing
from attctl.telemetry.tool.limits import MAX_CHANNELS
from attctl.telemetry.tool.sinks import MAX_CLIENTS


def parser() -> argparse.ArgumentParser:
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


def usage_error(args: argparse.Namespace) -> tuple[int, str]:
    """(exit code, message) of what is wrong with the arguments, (0, "") when nothing is."""
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        return 2, f"--duration: {args.duration} must be a positive number of seconds"
    if args.count is not None and args.count < 1:
        return 2, f"--count: {args.count} must be >= 1"
    usage = check_sinks(args)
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


def security(args: argparse.Namespace) -> ZenohSecurity:
    """The authentication and access-control options, named as on the command line in messages."""
    return ZenohSecurity(args.user, args.password_file, args.users_file, args.zenoh_config, what_user="--user",
                         what_password_file="--password-file", what_users_file="--users-file",
                         what_zenoh_config="--zenoh-config")


def check_sinks(args: argparse.Namespace) -> str:
    """Usage errors of --mcap / --foxglove ("" when fine), before anything is opened."""
    if not (args.mcap or args.foxglove):
        return ""
    if args.json or args.rate or args.query:
        return "--mcap/--foxglove cannot be combined with --json, --rate or --query"
    if not 0 <= args.foxglove_port <= 65535:
        return f"--foxglove-port: {args.foxglove_port} is not a port (0-65535)"
    from attctl.telemetry.tool.sinks import check_mcap_path, missing_extras

    return missing_extras(bool(args.mcap), args.foxglove) or (check_mcap_path(args.mcap) if args.mcap else "")
