"""The rclpy side of `attctl ros2`: publishers, setpoint subscriptions, services and parameters.

Topics (relative to the node's namespace, /attctl by default), frames per REP-103/REP-105 (see `frames`):
out  `imu` sensor_msgs/Imu (base_link: orientation in ENU, angular velocity FLU), `attitude_target`
     geometry_msgs/QuaternionStamped (map: the reference attitude of base_link in ENU), `torque/commanded` and
     `torque/applied` geometry_msgs/Vector3Stamped (base_link, N·m), `rotor_speeds` sensor_msgs/JointState
     (velocity rad/s, one joint per rotor in the airframe's order), `status` diagnostic_msgs/DiagnosticStatus
     (mode, armed, failsafe, law), and `/clock` rosgraph_msgs/Clock (vehicle time: sim time in lockstep);
     header stamps are vehicle time. Sensor data best effort / keep last 5 (qos_profile_sensor_data);
     status and clock reliable.
in   `setpoint/attitude` geometry_msgs/QuaternionStamped (base_link in ENU) and `setpoint/thrust`
     std_msgs/Float32 (normalised [0, 1]), reliable: each attitude message → one SET_ATTITUDE_TARGET;
     services `arm` std_srvs/SetBool, `set_mode/offboard|hold|trajectory` std_srvs/Trigger; parameters
     ATC_LAW, ATC_K1, ... (mapping.ROS_PARAMS) ↔ PARAM_SET / PARAM_VALUE.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float32
from std_srvs.srv import SetBool, Trigger

from attctl.ros2 import frames, mapping
from attctl.ros2.vehicle import VehicleLink

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
WORLD_FRAME = "map"
BODY_FRAME = "base_link"
_MAV_RESULT = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
               5: "IN_PROGRESS", 6: "CANCELLED"}


def _set_stamp(header: Any, t_s: float) -> None:
    header.stamp.sec, header.stamp.nanosec = mapping.stamp(t_s)


def _set_quat(msg: Any, q: frames.Quat) -> None:
    msg.w, msg.x, msg.y, msg.z = (float(c) for c in q)


def _set_vec(msg: Any, v: frames.Vec3) -> None:
    msg.x, msg.y, msg.z = (float(c) for c in v)


class BridgeNode:
    """The ROS 2 node `attctl` in `namespace`, publishing what `publish_state` / `publish_status` are given
    and forwarding setpoints, services and parameters to `vehicle`."""

    def __init__(self, vehicle: VehicleLink, namespace: str, log: Callable[[str], None]) -> None:
        self.vehicle = vehicle
        self.namespace = namespace
        self.log = log
        self.node: Node | None = None
        self.executor: MultiThreadedExecutor | None = None
        self._thrust: float | None = None
        self._syncing = threading.local()
        self.refused = 0
        self.published = 0
        self.coalesced = 0  # states skipped for a newer one (run)

    # --- lifecycle ---------------------------------------------------------------------------------------
    def open(self) -> BridgeNode:
        if not rclpy.ok():  # our own SIGINT / SIGTERM handling (cli): rclpy must not shut the context down
            rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
        node = self.node = Node("attctl", namespace=self.namespace)
        group = ReentrantCallbackGroup()  # services: each waits for its answer, none blocks another
        in_order = MutuallyExclusiveCallbackGroup()  # setpoints: one at a time, in arrival order
        self.pub_imu = node.create_publisher(Imu, "imu", qos_profile_sensor_data)
        self.pub_target = node.create_publisher(QuaternionStamped, "attitude_target", qos_profile_sensor_data)
        self.pub_tcmd = node.create_publisher(Vector3Stamped, "torque/commanded", qos_profile_sensor_data)
        self.pub_tapp = node.create_publisher(Vector3Stamped, "torque/applied", qos_profile_sensor_data)
        self.pub_rotors = node.create_publisher(JointState, "rotor_speeds", qos_profile_sensor_data)
        self.pub_status = node.create_publisher(DiagnosticStatus, "status", RELIABLE)
        self.pub_clock = node.create_publisher(Clock, "/clock", RELIABLE)
        node.create_subscription(QuaternionStamped, "setpoint/attitude", self._on_attitude, RELIABLE,
                                 callback_group=in_order)
        node.create_subscription(Float32, "setpoint/thrust", self._on_thrust, RELIABLE, callback_group=in_order)
        node.create_service(SetBool, "arm", self._on_arm, callback_group=group)
        for name, (main, sub) in mapping.MODES.items():
            node.create_service(Trigger, f"set_mode/{name}", self._mode_handler(name, main, sub),
                                callback_group=group)
        for name in mapping.ROS_PARAMS:
            default: Any = 0 if name in mapping.INT_PARAMS else 0.0
            node.declare_parameter(name, default, ParameterDescriptor(
                description=f"the vehicle's MAVLink parameter {name} (read from it on contact; a change is "
                            "sent as PARAM_SET and accepted when the vehicle echoes it)"))
        node.add_on_set_parameters_callback(self._on_set_parameters)
        self.executor = MultiThreadedExecutor(num_threads=4)
        self.executor.add_node(node)
        return self

    def spin_in_background(self) -> threading.Thread:
        assert self.executor is not None
        th = threading.Thread(target=self.executor.spin, name="attctl-ros2-executor", daemon=True)
        th.start()
        return th

    def close(self) -> None:
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=2.0)
        if self.node is not None:
            self.node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()

    # --- out ---------------------------------------------------------------------------------------------
    def publish_state(self, doc: dict) -> bool:
        """Publish one state document (False when it could not be converted: no finite attitude)."""
        s = mapping.state_out(doc)
        if s is None:
            return False
        imu = Imu()
        imu.header.frame_id = BODY_FRAME
        _set_stamp(imu.header, s.t)
        _set_quat(imu.orientation, s.orientation)
        _set_vec(imu.angular_velocity, s.rates_flu)
        imu.linear_acceleration_covariance[0] = -1.0  # not provided (sensor_msgs/Imu convention)
        self.pub_imu.publish(imu)
        if s.target is not None:
            m = QuaternionStamped()
            m.header.frame_id = WORLD_FRAME
            _set_stamp(m.header, s.t)
            _set_quat(m.quaternion, s.target)
            self.pub_target.publish(m)
        for pub, v in ((self.pub_tcmd, s.torque_cmd_flu), (self.pub_tapp, s.torque_applied_flu)):
            if v is not None:
                tm = Vector3Stamped()
                tm.header.frame_id = BODY_FRAME
                _set_stamp(tm.header, s.t)
                _set_vec(tm.vector, v)
                pub.publish(tm)
        js = JointState()
        _set_stamp(js.header, s.t)
        js.name = [f"rotor_{i + 1}" for i in range(len(s.rotor_speed))]
        js.velocity = [float(w) for w in s.rotor_speed]
        self.pub_rotors.publish(js)
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = mapping.stamp(s.t)
        self.pub_clock.publish(clock)
        self.published += 1
        return True

    def publish_status(self, doc: dict) -> None:
        level, message, values = mapping.status_values(doc)
        st = DiagnosticStatus()
        st.level = bytes([level])
        st.name = "attctl"
        st.message = message
        st.hardware_id = f"sysid {self.vehicle.target}"
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        self.pub_status.publish(st)

    # --- in ----------------------------------------------------------------------------------------------
    def _on_thrust(self, msg: Float32) -> None:
        v, why = mapping.thrust_checked(msg.data)
        if v is None:
            self.refused += 1
            self.log(f"setpoint/thrust refused: {why}")
            return
        self._thrust = v

    def _on_attitude(self, msg: QuaternionStamped) -> None:
        q = msg.quaternion
        q_enu, why = frames.checked_unit_quat((q.w, q.x, q.y, q.z))
        if q_enu is None:
            self.refused += 1
            self.log(f"setpoint/attitude refused (not forwarded): {why}")
            return
        self.vehicle.send_setpoint(frames.enu_flu_to_ned_frd(q_enu), self._thrust)

    def _on_arm(self, req: SetBool.Request, resp: SetBool.Response) -> SetBool.Response:
        result = self.vehicle.arm(bool(req.data))
        resp.success = result == 0
        resp.message = self._result_text("arm" if req.data else "disarm", result)
        return resp

    def _mode_handler(self, name: str, main: int, sub: int) -> Callable[[Any, Any], Any]:
        def handle(_req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
            result = self.vehicle.set_mode(main, sub)
            resp.success = result == 0
            resp.message = self._result_text(f"mode {name.upper()}", result)
            return resp

        return handle

    @staticmethod
    def _result_text(what: str, result: int | None) -> str:
        if result is None:
            return f"{what}: no COMMAND_ACK from the vehicle (not connected?)"
        return f"{what}: {_MAV_RESULT.get(result, str(result))}"

    # --- parameters --------------------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        if getattr(self._syncing, "on", False):
            return SetParametersResult(successful=True)
        for p in params:
            if p.name not in mapping.ROS_PARAMS:
                continue
            value, why = mapping.param_value(p.name, p.value)
            if value is None:
                return SetParametersResult(successful=False, reason=why)
            echoed = self.vehicle.set_param(p.name, value)
            if echoed is None:
                return SetParametersResult(successful=False, reason=f"{p.name}: no PARAM_VALUE from the vehicle")
            if not mapping.same_param(value, echoed):
                return SetParametersResult(successful=False,
                                           reason=f"{p.name}: the vehicle refused {value} (kept {echoed})")
        return SetParametersResult(successful=True)

    def sync_parameters(self) -> int:
        """Read every mapped parameter from the vehicle into the ROS parameters; how many were read."""
        assert self.node is not None
        got = []
        for name in mapping.ROS_PARAMS:
            v = self.vehicle.read_param(name, timeout=3.0)
            if v is not None:
                got.append(Parameter(name, value=int(v) if name in mapping.INT_PARAMS else float(v)))
        self._syncing.on = True
        try:
            self.node.set_parameters(got)
        finally:
            self._syncing.on = False
        return len(got)


def _decode(raw: bytes) -> dict | None:
    try:
        doc = json.loads(raw)
    except ValueError:
        return None
    return doc if isinstance(doc, dict) else None


def run(bridge: BridgeNode, inbox: Any, key_prefix: str, deadline: float, stop: threading.Event,
        ready: Callable[[], None]) -> int:
    """Feed telemetry samples from `inbox` (attctl.telemetry.tool.sinks.Inbox) to the node until `stop` or
    `deadline` (monotonic s); re-read the parameters whenever the vehicle is (re)gained.

    Each pass drains what is waiting (at most the inbox's size) and publishes every status but only the newest
    state: when the node falls behind the state rate (a loaded host, state_hz at every tick), its messages stay
    fresh and the older states are skipped (counted in `bridge.coalesced`) instead of queueing up."""
    bridge.spin_in_background()
    ready()
    state_key, status_key = f"{key_prefix}/state", f"{key_prefix}/status"
    synced = 0
    syncer: threading.Thread | None = None
    while not stop.is_set() and time.monotonic() < deadline and rclpy.ok():
        contacts = bridge.vehicle.contacts
        if contacts != synced and (syncer is None or not syncer.is_alive()):
            synced = contacts
            syncer = threading.Thread(target=bridge.sync_parameters, name="attctl-ros2-params", daemon=True)
            syncer.start()
            bridge.log("vehicle heard on the offboard link: reading its parameters")
        item = inbox.get(0.1)
        newest: bytes | None = None
        for _ in range(inbox.maxsize):
            if item is None:
                break
            _ns, key, raw = item
            if key == state_key:
                bridge.coalesced += newest is not None
                newest = raw
            elif key == status_key:
                doc = _decode(raw)
                if doc is not None:
                    bridge.publish_status(doc)
            item = inbox.get(0.0)
        doc = None if newest is None else _decode(newest)
        if doc is not None:
            bridge.publish_state(doc)
    return 0
