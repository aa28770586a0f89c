"""`attctl bench --ros2`: the ROS 2 bridge's figures (the ros2 extra): latency from a vehicle state on Zenoh to
its ROS 2 `imu` message (median, p99, max; ms), the rate each topic holds, and the extra's install size.

Runs the SITL (lockstep, 1x), the daemon (telemetry on, state at 100 Hz and, in a second run, at every tick of its
1 kHz loop; connecting to the bridge), `attctl ros2`
(listening on an OS-chosen loopback port) and `python -m attctl.ros2.latency` (the measuring rclpy + Zenoh
process) as child processes (attctl.procs) in a temporary directory, with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
and a ROS_DOMAIN_ID no other process of the host holds (attctl.ros2.domain); every child is stopped before it
returns.
"""

from __future__ import annotations

import contextlib
import json
import re
import signal
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

from attctl import procs
from attctl.ros2.domain import DomainLock

READY = re.compile(r"attctl ros2: ready (\{.*\})")
#: The distributions the ros2 extra brings (ROS wheels and the few Python packages they need).
_ROS_DIST = re.compile(r"^ros[-_]|^(empy|lark-parser|lark_parser)$", re.I)


def install_size_mb() -> dict[str, Any]:
    """Installed size of the ros2 extra's distributions (the files in their RECORDs), MB, and their count."""
    total, n = 0, 0
    for dist in metadata.distributions():
        name = dist.metadata["Name"] or ""
        if not _ROS_DIST.search(name):
            continue
        n += 1
        for f in dist.files or ():
            with contextlib.suppress(OSError):
                total += Path(str(dist.locate_file(f))).stat().st_size
    return {"mb": round(total / 1e6, 1), "distributions": n}


#: The daemon's telemetry.state_hz of each run: the default, and every tick of the 1 kHz loop.
STATE_HZ = (100, 1000)


def ros2_figures(duration: float) -> dict[str, Any]:
    """{"state_hz_<N>": the figures of a run at that state rate, ..., "install": ...} (RuntimeError with the
    reason when a part did not start)."""
    lock = DomainLock()
    lock.acquire()
    try:
        doc: dict[str, Any] = {f"state_hz_{hz}": _figures(duration, hz, lock.env()) for hz in STATE_HZ}
    finally:
        lock.release()
    doc["install"] = install_size_mb()
    return doc


def _figures(duration: float, state_hz: int, env: dict[str, str]) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="attctl-bench-ros2-") as tmp, \
            procs.ChildGroup(Path(tmp), grace=5.0, sig=signal.SIGTERM) as group:
        bridge = group.start("ros2", procs.python_argv("attctl", "ros2", "--mavlink", "udpin:127.0.0.1:0",
                                                       "--listen", "tcp/127.0.0.1:0"), env=env)
        m = bridge.wait_for(READY, timeout=90.0)
        if m is None:
            raise RuntimeError("attctl ros2 did not start:\n" + bridge.tail(20))
        ready = json.loads(m.group(1))
        sitl = group.start("sitl", procs.python_argv("attctl", "sitl", *procs.set_args(
            ["sim.port=0", "sim.status_period=0", "sim.speed=1.0"])))
        port = sitl.wait_ready()["port"]
        gcs = group.udp_socket()
        group.start("daemon", procs.python_argv("attctl", "run", *procs.set_args([
            f"links.sim=udpout:127.0.0.1:{port}", f"links.gcs=udpout:127.0.0.1:{procs.port_of(gcs)}",
            "links.gcs_local_port=0", "links.offboard_local_port=0", "params.store=false",
            f"links.offboard=udpout:127.0.0.1:{ready['mavlink_port']}", "mode=TRAJECTORY", "safety.auto_arm=true",
            "record.flight_logs=false", "telemetry.enabled=true", "telemetry.listen=[]",
            f"telemetry.state_hz={state_hz}", f"telemetry.connect=[{ready['zenoh_listen'][0]}]"]))).wait_ready()
        probe = group.start("latency", procs.python_argv("attctl.ros2.latency", "--connect", ready["zenoh_listen"][0],
                                                          "--duration", f"{duration:g}"), env=env)
        code = probe.wait(timeout=duration + 120.0)
        lines = [ln for ln in probe.text().splitlines() if ln.startswith("{")]
        if code != 0 or not lines:
            raise RuntimeError(f"the latency probe failed (exit {code}):\n" + probe.tail(20))
        return dict(json.loads(lines[-1]))
