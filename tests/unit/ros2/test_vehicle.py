"""attctl.ros2.vehicle.VehicleLink over real UDP sockets on 127.0.0.1 against a stand-in vehicle (a socket and
attctl's MAVLink codec as system 1, component 1): whom it answers, the command / parameter exchanges, and a
restarted vehicle on a new port. No rclpy. Every wait is bounded."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator

import pytest
from testkit import wait_until

from attctl.mavlink import codec as mio
from attctl.ros2.vehicle import RATES_IGNORED, THRUST_IGNORED, VehicleLink, listen_endpoint


class Vehicle:
    """System 1 on its own OS-chosen port: sends HEARTBEATs to the link; answers COMMAND_LONG with an ACK of
    `result`, PARAM_SET with a PARAM_VALUE of the value (or of `kept` when refusing), PARAM_REQUEST_READ with
    its value; records every message it gets."""

    def __init__(self, link_port: int, result: int = 0, refuse: bool = False) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.to = ("127.0.0.1", link_port)
        self.codec = mio.MavCodec(1, 1)
        self.result, self.refuse = result, refuse
        self.params = {"ATC_K1": 2.0}
        self.got: list = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def heartbeat(self) -> None:
        self.sock.sendto(self.codec.encode("heartbeat", 2, 12, 0, 0, 4), self.to)

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for m in self.codec.decode(data):
                self.got.append(m)
                self._answer(m, addr)

    def _answer(self, m: mio.MAVLinkMessage, addr: tuple) -> None:
        t = m.get_type()
        if t == "COMMAND_LONG":
            self.sock.sendto(self.codec.encode("command_ack", m.command, self.result), addr)
        elif t in ("PARAM_SET", "PARAM_REQUEST_READ"):
            name = m.param_id.rstrip("\x00")
            if t == "PARAM_SET" and not self.refuse:
                self.params[name] = m.param_value
            self.sock.sendto(self.codec.encode("param_value", name.encode(), self.params[name], 9, 1, 0), addr)

    def of(self, kind: str) -> list:
        return [m for m in list(self.got) if m.get_type() == kind]

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.sock.close()


@pytest.fixture
def link() -> Iterator[VehicleLink]:
    v = VehicleLink(1, "udpin:127.0.0.1:0", log=lambda _s: None).open()
    v.start()
    yield v
    v.close()


def contact(link: VehicleLink, vehicle: Vehicle) -> None:
    def heard() -> bool:
        vehicle.heartbeat()
        return link.connected(time.monotonic())

    assert wait_until(heard), "the link never heard the vehicle"


def test_nothing_is_sent_before_the_vehicle_is_heard(link: VehicleLink) -> None:
    assert link.send_setpoint((1.0, 0.0, 0.0, 0.0), 0.5) == 0
    assert link.contacts == 0 and not link.connected(time.monotonic())


def test_setpoint_heartbeat_and_commands_go_to_the_vehicle(link: VehicleLink) -> None:
    vehicle = Vehicle(link.port)
    try:
        contact(link, vehicle)
        assert link.contacts == 1
        assert link.send_setpoint((0.9950041652780258, 0.09983341664682815, 0.0, 0.0), 0.5) == 1
        assert link.send_setpoint((1.0, 0.0, 0.0, 0.0), None) == 1
        assert wait_until(lambda: len(vehicle.of("SET_ATTITUDE_TARGET")) == 2)
        a, b = vehicle.of("SET_ATTITUDE_TARGET")
        assert a.type_mask == RATES_IGNORED and a.thrust == pytest.approx(0.5)
        assert a.q[1] == pytest.approx(0.0998334, abs=1e-6) and (a.target_system, a.target_component) == (1, 1)
        assert b.type_mask == RATES_IGNORED | THRUST_IGNORED
        assert wait_until(lambda: bool(vehicle.of("HEARTBEAT")))
        hb = vehicle.of("HEARTBEAT")[0]
        assert hb.type == mio.MAV.MAV_TYPE_ONBOARD_CONTROLLER and hb.get_srcComponent() == 191
        assert link.arm(True) == 0
        [arm] = vehicle.of("COMMAND_LONG")
        assert arm.command == mio.MAV.MAV_CMD_COMPONENT_ARM_DISARM and arm.param1 == 1.0
        assert link.set_mode(6, 0) == 0
        mode = vehicle.of("COMMAND_LONG")[-1]
        assert (mode.command, mode.param1, mode.param2, mode.param3) == (mio.MAV.MAV_CMD_DO_SET_MODE, 1.0, 6.0, 0.0)
    finally:
        vehicle.close()


def test_parameters_read_set_and_refused(link: VehicleLink) -> None:
    vehicle = Vehicle(link.port)
    try:
        contact(link, vehicle)
        assert link.read_param("ATC_K1") == pytest.approx(2.0)
        assert link.set_param("ATC_K1", 3.5) == pytest.approx(3.5)
        vehicle.refuse = True
        assert link.set_param("ATC_K1", 7.0) == pytest.approx(3.5)  # the vehicle's kept value, echoed
    finally:
        vehicle.close()


def test_no_answer_is_none_within_the_timeout(link: VehicleLink) -> None:
    t0 = time.monotonic()
    assert link.arm(True, timeout=0.5) is None
    assert link.read_param("ATC_K1", timeout=0.5) is None
    assert time.monotonic() - t0 < 5.0


def test_a_restarted_vehicle_on_a_new_port_is_taken_up(link: VehicleLink) -> None:
    first = Vehicle(link.port)
    contact(link, first)
    first.close()
    second = Vehicle(link.port, result=4)
    try:
        contact(link, second)
        assert wait_until(lambda: link.contacts == 2)
        assert link.arm(True) == 4  # answered by the new one (MAV_RESULT_FAILED there)
        assert not first.of("COMMAND_LONG")
    finally:
        second.close()


def test_other_systems_are_ignored(link: VehicleLink) -> None:
    """HEARTBEATs of system 7 (sent first, so read first) make no contact; system 1's after them does."""
    other = Vehicle(link.port)
    other.codec = mio.MavCodec(7, 1)
    vehicle = Vehicle(link.port)
    try:
        for _ in range(5):
            other.heartbeat()
        contact(link, vehicle)
        assert link.contacts == 1 and link.heard_from == vehicle.sock.getsockname()
    finally:
        other.close()
        vehicle.close()


@pytest.mark.parametrize("text", ["udpout:127.0.0.1:14540", "udpin:127.0.0.1", "udpin:127.0.0.1:x",
                                  "udpin:127.0.0.1:70000"])
def test_bad_listen_strings(text: str) -> None:
    with pytest.raises(ValueError, match="udpin:HOST:PORT"):
        listen_endpoint(text)
