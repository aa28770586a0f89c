"""The container health check (the Dockerfile's HEALTHCHECK): `python -c "from attctl.demo.health import
healthcheck; ..."`. Light on purpose: no numpy, no child processes."""

from __future__ import annotations

import argparse
import contextlib
import socket
import time
from pathlib import Path

from attctl.config.schema import ConfigError, load_config
from attctl.config.sections import AttctlConfig


def _pid1_argv() -> list[str]:
    try:
        raw = Path("/proc/1/cmdline").read_bytes()
    except OSError:
        return []
    return [a.decode(errors="replace") for a in raw.split(b"\0") if a]


def _daemon_config() -> AttctlConfig | None | int:
    """PID 1's configuration when PID 1 is `attctl run` (from its -c and --set arguments); None when PID 1
    is something else, -1 when its configuration does not load."""
    argv = _pid1_argv()
    if "run" not in argv:
        return None
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("-c", "--config")
    p.add_argument("--set", action="append", default=[])
    known, _ = p.parse_known_args(argv[argv.index("run") + 1:])
    try:
        return load_config(AttctlConfig, known.config, known.set)
    except ConfigError:
        return -1


def _signing_key(cfg: AttctlConfig | None) -> bytes | None:
    """The daemon's signing key (with signing on it answers signed senders only), None when off."""
    if cfg is None or not cfg.signing.key_file:
        return None
    from attctl.mavlink.signing import signing_key_from_file

    try:
        return signing_key_from_file(cfg.signing.key_file)
    except (OSError, ValueError):
        return None


def healthcheck(port: int | None = None, timeout: float = 3.0, key: bytes | None = None) -> int:
    """The Dockerfile's HEALTHCHECK: 0 healthy, 1 not.

    When the container runs the daemon (`attctl run` as PID 1, or `port` given), send a MAVLink
    HEARTBEAT to its GCS link's local UDP port on 127.0.0.1 (`links.gcs_local_port`, default
    18570, from PID 1's `-c FILE` and `--set` arguments) and wait up to `timeout` s for the daemon's
    HEARTBEAT (it answers whoever talks to it, 1 Hz). Any other command (demo, sitl): healthy while
    it runs. With signing on (the daemon's `signing.key_file`), the probe is signed with that key, on a
    link id of its own (250): the daemon answers signed senders only."""
    cfg = None
    if port is None:
        found = _daemon_config()
        if found is None:
            return 0
        if isinstance(found, int):
            return 1
        cfg, port = found, found.links.gcs_local_port
        if port == 0:
            return 0  # an ephemeral port cannot be probed
    from attctl.mavlink.codec import MAV, MavCodec

    codec = MavCodec(255, 190, key if key is not None else _signing_key(cfg), link_id=250)
    hb = codec.encode("heartbeat", MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE)
    deadline = time.monotonic() + timeout
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))  # our own reply address, kept for the whole probe
        next_send = 0.0
        while (now := time.monotonic()) < deadline:
            if now >= next_send:
                with contextlib.suppress(OSError):
                    s.sendto(hb, ("127.0.0.1", port))
                next_send = now + 0.5
            s.settimeout(max(0.01, min(deadline, next_send) - now))
            try:
                data, _ = s.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            if any(m.get_type() == "HEARTBEAT" for m in codec.decode(data)):
                return 0
    return 1
