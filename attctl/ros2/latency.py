"""`python -m attctl.ros2.latency --connect EP [--duration S] [--namespace NS]`: how late and how often the
bridge's messages arrive (the rclpy side of `attctl bench --ros2`, see attctl.bench.ros2).

One process holds a Zenoh subscriber on `attctl/<sysid>/state` and rclpy subscribers on the bridge's topics;
both callbacks stamp arrivals with the same clock (time.monotonic_ns). For each state sample (matched by its
vehicle time `t` = the header stamp), latency = arrival of the ROS `imu` message − arrival of the state on
Zenoh: what the bridge adds (Zenoh receive, JSON decode, frame conversion, DDS publish and delivery). Rates:
messages per second of each topic over the window, beside the state documents' rate. Prints one JSON object
on stdout: {"latency_ms": {median, p99, max, n}, "rates_hz": {...}, "window_s": ...}.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from attctl.ros2.cli import rclpy_missing
from attctl.telemetry.session import open_session, zenoh_config_json


def _spread_ms(ns: list[int]) -> dict[str, float]:
    xs = sorted(v / 1e6 for v in ns)
    if not xs:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    return {"median": xs[len(xs) // 2], "p99": xs[min(len(xs) - 1, int(0.99 * len(xs)))], "max": xs[-1],
            "n": len(xs)}


class Probe:
    """Arrival stamps (time.monotonic_ns) of the state on Zenoh and of `imu` on ROS, by vehicle time (ns), and
    message counts per topic, while `measuring` is set. Callbacks run on zenoh's and rclpy's threads."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.zenoh_at: dict[int, int] = {}
        self.ros_at: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self.measuring = threading.Event()
        self.first_imu = threading.Event()

    def count(self, name: str) -> None:
        if self.measuring.is_set():
            with self.lock:
                self.counts[name] = self.counts.get(name, 0) + 1

    def on_state(self, sample: Any) -> None:
        now = time.monotonic_ns()
        try:
            t = json.loads(sample.payload.to_bytes())["t"]
        except (ValueError, KeyError, TypeError):
            return
        if self.measuring.is_set():
            with self.lock:
                self.zenoh_at[round(float(t) * 1e9)] = now
        self.count("state (zenoh)")

    def on_imu(self, m: Any) -> None:
        now = time.monotonic_ns()
        self.first_imu.set()
        if self.measuring.is_set():
            with self.lock:
                self.ros_at[m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec] = now
        self.count("imu")

    def result(self, window_s: float) -> dict[str, Any]:
        with self.lock:
            lat = [self.ros_at[t] - self.zenoh_at[t] for t in self.ros_at if t in self.zenoh_at]
            rates = {k: v / window_s for k, v in sorted(self.counts.items())}
        return {"latency_ms": _spread_ms(lat), "rates_hz": rates, "window_s": window_s}


def _subscribe(node: Any, probe: Probe, ns: str) -> None:
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, JointState

    node.create_subscription(Imu, f"{ns}/imu", probe.on_imu, qos_profile_sensor_data)
    for topic, kind in (("attitude_target", QuaternionStamped), ("torque/commanded", Vector3Stamped),
                        ("torque/applied", Vector3Stamped), ("rotor_speeds", JointState)):
        node.create_subscription(kind, f"{ns}/{topic}", lambda _m, t=topic: probe.count(t), qos_profile_sensor_data)
    node.create_subscription(DiagnosticStatus, f"{ns}/status", lambda _m: probe.count("status"),
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    node.create_subscription(Clock, "/clock", lambda _m: probe.count("/clock"), qos_profile_sensor_data)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m attctl.ros2.latency")
    p.add_argument("--connect", required=True, metavar="EP", help="Zenoh endpoint where the state is published")
    p.add_argument("--sysid", type=int, default=1)
    p.add_argument("--namespace", default="/attctl")
    p.add_argument("--duration", type=float, default=10.0, help="measuring window once messages flow, s")
    p.add_argument("--timeout", type=float, default=60.0, help="longest wait for the first messages, s")
    args = p.parse_args(argv)
    missing = rclpy_missing()
    if missing:
        print(missing, file=sys.stderr)
        return 2
    import rclpy

    probe = Probe()
    session = open_session(zenoh_config_json("peer", [], [args.connect], False, True))
    rclpy.init(args=[])
    node = rclpy.create_node("attctl_latency")
    ns = args.namespace.rstrip("/")
    try:
        session.declare_subscriber(f"attctl/{args.sysid}/state", probe.on_state)
        _subscribe(node, probe, ns)
        end = time.monotonic() + args.timeout
        while not probe.first_imu.is_set() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
        if not probe.first_imu.is_set():
            print(f"no {ns}/imu message within {args.timeout:g} s", file=sys.stderr)
            return 1
        probe.measuring.set()
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.duration:
            rclpy.spin_once(node, timeout_sec=0.05)
        probe.measuring.clear()
        print(json.dumps(probe.result(time.monotonic() - t0)))
        return 0
    finally:
        node.destroy_node()
        rclpy.shutdown()
        session.close()


if __name__ == "__main__":
    sys.exit(main())
