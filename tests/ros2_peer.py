"""A separate ROS 2 peer for tests/integration/test_ros2.py: a real rclpy node, written only against the topics,
services and parameters that docs/ros2.md documents (no attctl import except for starting rclpy from the PyPI
wheels), run as its own process.

`python tests/ros2_peer.py OUT.json --phase fly|again [--namespace NS] [--timeout S]` writes what it saw
and did to OUT.json (messages as plain lists: stamps in ns, quaternions x, y, z, w as ROS carries them) and
exits 0 when every step finished, 1 (with "failed: ..." in the JSON) otherwise. Every wait is bounded.

fly:   subscribe to every topic (recorded throughout) until each has delivered; parameters: read ATC_K1, set it
       to a new value (read back), try an out-of-range one (must be refused); fly: stream attitude setpoints
       (+ thrust) at 50 Hz, call set_mode/offboard and arm, step the roll to STEP_ROLL rad and wait until the
       IMU shows it; a NaN setpoint is published once too (the node must drop it).
again: (after the daemon restarted) wait for fresh imu messages, call set_mode/hold, and wait until the ATC_K1
       parameter is the restarted vehicle's value (--k1): read from it again.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from attctl.ros2.cli import rclpy_missing  # re-executes this process once with the wheels' LD_LIBRARY_PATH

STEP_ROLL = 0.2  # rad, about the body x axis (the same in FRD and FLU)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--phase", choices=("fly", "again"), default="fly")
    ap.add_argument("--namespace", default="/attctl")
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--k1", type=float, default=0.0, help="again: the ATC_K1 the restarted vehicle has")
    args = ap.parse_args()
    missing = rclpy_missing()
    if missing:
        print(missing, file=sys.stderr)
        return 2
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.parameter import Parameter as RclParameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, JointState
    from std_msgs.msg import Float32
    from std_srvs.srv import SetBool, Trigger

    rclpy.init()
    node = rclpy.create_node("attctl_test_peer", parameter_overrides=[RclParameter("use_sim_time", value=True)])
    ns = args.namespace.rstrip("/")
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    seen: dict[str, list] = {k: [] for k in ("imu", "attitude_target", "torque_commanded", "torque_applied",
                                             "rotor_speeds", "status", "clock")}
    out: dict = {"seen": seen, "steps": []}

    def ns_of(stamp) -> int:
        return stamp.sec * 1_000_000_000 + stamp.nanosec

    def keep(name: str, item) -> None:
        seen[name].append(item)
        if len(seen[name]) > 6000:  # bounded: the oldest go
            del seen[name][:1000]

    node.create_subscription(Imu, f"{ns}/imu", lambda m: keep("imu", [
        ns_of(m.header.stamp), m.header.frame_id, [m.orientation.x, m.orientation.y, m.orientation.z,
                                                   m.orientation.w],
        [m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]]), qos_profile_sensor_data)
    node.create_subscription(QuaternionStamped, f"{ns}/attitude_target", lambda m: keep("attitude_target", [
        ns_of(m.header.stamp), m.header.frame_id,
        [m.quaternion.x, m.quaternion.y, m.quaternion.z, m.quaternion.w]]), qos_profile_sensor_data)
    for topic, name in (("torque/commanded", "torque_commanded"), ("torque/applied", "torque_applied")):
        node.create_subscription(Vector3Stamped, f"{ns}/{topic}", lambda m, name=name: keep(name, [
            ns_of(m.header.stamp), m.header.frame_id, [m.vector.x, m.vector.y, m.vector.z]]),
            qos_profile_sensor_data)
    node.create_subscription(JointState, f"{ns}/rotor_speeds", lambda m: keep("rotor_speeds", [
        ns_of(m.header.stamp), list(m.name), list(m.velocity)]), qos_profile_sensor_data)
    node.create_subscription(DiagnosticStatus, f"{ns}/status", lambda m: keep("status", [
        time.monotonic(), {kv.key: kv.value for kv in m.values}]), reliable)
    node.create_subscription(Clock, "/clock", lambda m: keep("clock", [ns_of(m.clock), time.monotonic()]),
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))

    def spin_until(cond, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
            if cond():
                return
        raise TimeoutError(f"{what}: not within {timeout} s")

    def call(client, request, what: str):
        spin_until(lambda: client.wait_for_service(timeout_sec=0.0), args.timeout, f"service for {what}")
        fut = client.call_async(request)
        spin_until(fut.done, args.timeout, what)
        out["steps"].append(what)
        return fut.result()

    try:
        node_name = f"{ns}/attctl"
        get = node.create_client(GetParameters, f"{node_name}/get_parameters")

        def read_k1() -> float:
            return call(get, GetParameters.Request(names=["ATC_K1"]), "get ATC_K1").values[0].double_value

        if args.phase == "again":
            spin_until(lambda: len(seen["imu"]) >= 20, args.timeout, "imu after the restart")
            r = call(node.create_client(Trigger, f"{ns}/set_mode/hold"), Trigger.Request(), "set_mode/hold")
            out["hold"] = [r.success, r.message]
            # the parameters are read again from the restarted vehicle
            spin_until(lambda: math.isclose(read_k1(), args.k1, rel_tol=1e-6), args.timeout, f"ATC_K1 = {args.k1}")
            out["k1"] = read_k1()
            return 0
        spin_until(lambda: all(seen[k] for k in seen), args.timeout, "a message on every topic")
        t_rec = time.monotonic() + 1.0
        spin_until(lambda: time.monotonic() >= t_rec, 10.0, "a second of messages")
        out["sim_now_ns"] = [node.get_clock().now().nanoseconds, seen["clock"][-1][0]]

        # parameters, through the node's standard parameter services
        setp = node.create_client(SetParameters, f"{node_name}/set_parameters")

        def set_k1(v: float):
            p = Parameter(name="ATC_K1", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v))
            return call(setp, SetParameters.Request(parameters=[p]), f"set ATC_K1={v}").results[0]

        spin_until(lambda: read_k1() > 0.0, args.timeout, "ATC_K1 read from the vehicle")
        k1_before = read_k1()
        k1_new = round(k1_before * 1.25 + 0.5, 3)
        res = set_k1(k1_new)
        res_bad = set_k1(-5.0)
        out["params"] = {"before": k1_before, "new": k1_new, "set": [res.successful, res.reason],
                         "after": read_k1(), "bad": [res_bad.successful, res_bad.reason], "after_bad": read_k1()}

        # fly: setpoints at 50 Hz (north-facing: yaw +pi/2 in ENU), OFFBOARD, arm, a roll step
        sp_pub = node.create_publisher(QuaternionStamped, f"{ns}/setpoint/attitude", reliable)
        th_pub = node.create_publisher(Float32, f"{ns}/setpoint/thrust", reliable)
        roll = [0.0]

        def send_setpoint() -> None:
            th_pub.publish(Float32(data=0.5))
            m = QuaternionStamped()
            m.header.frame_id = "map"
            c, s = math.cos(roll[0] / 2), math.sin(roll[0] / 2)  # qz(pi/2) * qx(roll), ENU / FLU
            h = math.sqrt(0.5)
            m.quaternion.w, m.quaternion.x, m.quaternion.y, m.quaternion.z = h * c, h * s, h * s, h * c
            sp_pub.publish(m)

        node.create_timer(0.02, send_setpoint)
        spin_until(lambda: sp_pub.get_subscription_count() > 0, args.timeout, "the setpoint subscription")
        t_sp = time.monotonic() + 0.5
        spin_until(lambda: time.monotonic() >= t_sp, 5.0, "setpoints streaming")
        r = call(node.create_client(Trigger, f"{ns}/set_mode/offboard"), Trigger.Request(), "set_mode/offboard")
        out["offboard"] = [r.success, r.message]
        r = call(node.create_client(SetBool, f"{ns}/arm"), SetBool.Request(data=True), "arm")
        out["arm"] = [r.success, r.message]
        bad = QuaternionStamped()
        bad.quaternion.w = float("nan")
        sp_pub.publish(bad)  # refused by the node, never forwarded
        roll[0] = STEP_ROLL
        out["step_wall"] = time.monotonic()

        def rolled() -> bool:
            x, y, z, w = seen["imu"][-1][2]
            # back to NED/FRD roll: q_ned = NED_ENU_Q * q_enu * AIRCRAFT_BASELINK_Q; roll = atan2(...)
            from attctl.ros2.frames import enu_flu_to_euler_ned_frd
            return abs(enu_flu_to_euler_ned_frd((w, x, y, z))[0] - STEP_ROLL) < 0.02

        spin_until(rolled, args.timeout, "the roll step on the imu")
        out["steps"].append("rolled")
        spin_until(lambda: seen["status"][-1][1].get("mode") == "OFFBOARD" and
                   seen["status"][-1][1].get("armed") == "true", args.timeout, "status OFFBOARD armed")
        out["status_last"] = seen["status"][-1][1]
        return 0
    except Exception as exc:
        out["failed"] = f"{type(exc).__name__}: {exc}"
        return 1
    finally:
        Path(args.out).write_text(json.dumps(out))
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
