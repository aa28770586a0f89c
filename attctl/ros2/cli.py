"""`attctl ros2 [--sysid N] [--namespace NS]`: the ROS 2 bridge node (the `ros2` extra).

Telemetry in over Zenoh (peer mode, multicast scouting off, connecting to tcp/127.0.0.1:7447 by default, as
`attctl telemetry`); commands out over MAVLink on the daemon's offboard link (the node listens on
udpin:127.0.0.1:14540, where the daemon sends by default). Once running it prints a machine-readable line on
stderr: `attctl ros2: ready {"mavlink_port": ..., "zenoh_listen": [...], "zenoh_connect": [...],
"namespace": ...}`. Exit 0 on SIGINT / SIGTERM / --duration, 2 on usage errors (a missing extra included),
1 on failure.

rclpy from the PyPI wheels (ros-jazzy-*) needs LD_LIBRARY_PATH to name the wheels' library folders before the
process starts; their `ros_wheels_bootstrapper` sets it and re-executes the process once. This command does
that itself (importing the bootstrapper only when rclpy does not import as it is), so it also runs where that
package's site-wide .pth hook is removed (`make setup` removes it: see the Makefile); with a system ROS 2
installation (`source /opt/ros/jazzy/setup.bash`) nothing of this happens.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import math
import os
import shlex
import signal
import sys
import threading
import time
from collections.abc import Sequence

from attctl.telemetry.session import DEFAULT_ENDPOINT, error_text, open_session, zenoh_config_json
from attctl.telemetry.tool.runners import bound_locators
from attctl.telemetry.tool.sinks import Inbox, subscribe_into

PROG = "attctl ros2"
READY_PREFIX = "attctl ros2: ready "
INSTALL_HINT = "pip install 'attctl[ros2]'"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="ROS 2 bridge node: the vehicle's telemetry as standard "
                                "ROS 2 messages (REP-103/105 frames), setpoints / arming / modes / gains in, "
                                "/clock from the vehicle's time. See docs/ros2.md.")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id of the vehicle (default 1)")
    p.add_argument("--namespace", default="/attctl", help="ROS namespace of the node's topics (default /attctl)")
    p.add_argument("--mavlink", default="udpin:127.0.0.1:14540", metavar="CONN",
                   help="the offboard link to listen on (default udpin:127.0.0.1:14540, where the daemon sends; "
                        "port 0 = any free port, printed on the ready line)")
    p.add_argument("--key-prefix", default=None, metavar="PREFIX",
                   help="Zenoh key prefix of the vehicle (default attctl/<sysid>)")
    p.add_argument("--connect", nargs="+", action="extend", default=[], metavar="EP",
                   help=f"Zenoh endpoint(s) to connect to (default {DEFAULT_ENDPOINT} unless --listen is given)")
    p.add_argument("--listen", nargs="+", action="extend", default=[], metavar="EP",
                   help="Zenoh endpoint(s) to listen on, e.g. tcp/127.0.0.1:0")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--print-env", action="store_true",
                   help="print the shell lines that let any Python process of this environment import rclpy "
                        "from the PyPI wheels (eval \"$(attctl ros2 --print-env)\", as one sources ROS's "
                        "setup.bash); nothing with a system ROS 2")
    return p


def print_env() -> int:
    """`--print-env`: export lines for LD_LIBRARY_PATH as the wheels' bootstrapper computes it (its own
    `get_ros_paths`), and its guard variable, so that the bootstrapper's re-execution is not needed."""
    if importlib.util.find_spec("ros_wheels_bootstrapper") is None:
        return 0
    os.environ["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"  # importing the module then only defines its functions
    from ros_wheels_bootstrapper import get_ros_paths

    print(f"export LD_LIBRARY_PATH={shlex.quote(get_ros_paths())}")
    print("export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1")
    return 0


def _usage_error(args: argparse.Namespace) -> str:
    if not 1 <= args.sysid <= 255:
        return f"--sysid: {args.sysid} out of range [1, 255]"
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        return f"--duration: {args.duration} must be a positive number of seconds"
    ns = args.namespace
    if not ns.startswith("/") or any(not (c.isalnum() or c in "_/") for c in ns) or "//" in ns:
        return f"--namespace: {ns!r} is not a ROS namespace (e.g. /attctl, /uav2)"
    if not args.mavlink.startswith("udpin:127.") and not args.mavlink.startswith("udpin:localhost:"):
        return f"--mavlink: {args.mavlink!r} must be udpin:127.0.0.1:PORT (loopback only)"
    return ""


def rclpy_missing(reexec: bool = True) -> str:
    """Why rclpy cannot be imported ("" when it can). With the PyPI wheels and no LD_LIBRARY_PATH set yet,
    this re-executes the process once through their bootstrapper (then the import works), if `reexec`."""
    try:
        import rclpy  # noqa: F401
        return ""
    except ImportError as exc:
        first = exc
    if reexec and importlib.util.find_spec("ros_wheels_bootstrapper") is not None and \
            not os.environ.get("_ROS_WHEELS_BOOTSTRAP_COMPLETE"):
        sys.stdout.flush()
        sys.stderr.flush()
        import ros_wheels_bootstrapper  # noqa: F401  (sets LD_LIBRARY_PATH and re-executes: does not return)
    return f"rclpy cannot be imported ({first}): {INSTALL_HINT}, or source a ROS 2 installation"


def main(argv: Sequence[str] | None = None) -> int:
    argv = None if argv is None else list(argv)
    args = parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.print_env:
        return print_env()
    usage = _usage_error(args)
    if usage:
        print(f"{PROG}: {usage}", file=sys.stderr)
        return 2
    # re-execute only a process that is this command (never a caller running main() in-process, e.g. pytest)
    own = argv is None or (bool(argv) and list(sys.argv[-len(argv):]) == list(argv)) or sys.argv[1:2] == ["ros2"]
    missing = rclpy_missing(reexec=own)
    if missing:
        print(f"{PROG}: {missing}", file=sys.stderr)
        return 2
    from attctl.ros2.node import BridgeNode, run
    from attctl.ros2.vehicle import VehicleLink

    def log(text: str) -> None:
        print(f"{PROG}: {text}", file=sys.stderr, flush=True)

    key_prefix = args.key_prefix or f"attctl/{args.sysid}"
    connect = args.connect or ([] if args.listen else [DEFAULT_ENDPOINT])
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    deadline = math.inf if args.duration is None else time.monotonic() + args.duration
    vehicle = VehicleLink(args.sysid, args.mavlink, log=log)
    bridge = BridgeNode(vehicle, args.namespace, log)
    session = None
    try:
        try:
            vehicle.open()
            session = open_session(zenoh_config_json("peer", args.listen, connect, False, True))
        except Exception as exc:
            log(error_text(exc))
            return 2 if "in use" in str(exc) or "connection string" in str(exc) else 1
        inbox = Inbox(4096, 8 << 20, drop="oldest")
        sub = subscribe_into(session, f"{key_prefix}/**", inbox)
        bridge.open()
        vehicle.start()
        ready = {"mavlink_port": vehicle.port, "zenoh_listen": bound_locators(session, "peer", args.listen),
                 "zenoh_connect": connect, "namespace": args.namespace, "key_prefix": key_prefix}
        code = run(bridge, inbox, key_prefix, deadline, stop,
                   lambda: print(READY_PREFIX + json.dumps(ready), file=sys.stderr, flush=True))
        with contextlib.suppress(Exception):
            sub.undeclare()
        log(f"stopped: {bridge.published} states published ({bridge.coalesced} skipped for a newer one), "
            f"{vehicle.setpoints_sent} setpoints sent, {bridge.refused} refused, {inbox.dropped} samples dropped")
        return code
    finally:
        bridge.close()
        vehicle.close()
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
