"""The tcp sim link (attctl.daemon.px4_link) against an in-process simulator socket, and the tick's
variable-step rule (attctl.control.vehicle.classify_variable_step)."""

from __future__ import annotations

import time

import pytest

from attctl.control.events import EventSink
from attctl.control.vehicle import RejectedState, VehicleState, classify_variable_step
from attctl.core.angles import euler_to_quat_scalar
from attctl.daemon.px4_link import Px4SimLink, make_sim_link
from attctl.daemon.sim_link import SimLink
from attctl.mavlink.codec import FastDecoder, FastEncoder
from attctl.mavlink.tcp import FrameSplitter, TcpServer


def test_classify_variable_step() -> None:
    assert classify_variable_step(None, 5) == "first"
    assert classify_variable_step(0, 4000) == "ok"
    assert classify_variable_step(0, 100_000) == "ok"
    assert classify_variable_step(0, 100_001) == "refused"
    assert classify_variable_step(4000, 4000) == "refused"
    assert classify_variable_step(4000, 3000) == "refused"
    assert classify_variable_step(5_000_000, 0) == "restart"


def test_make_sim_link_picks_by_scheme() -> None:
    ev = EventSink(lambda *_: None)
    assert type(make_sim_link("udpout:127.0.0.1:4560", 1, 1, True, 0.05, 50.0, ev, None, None, 3)) is SimLink
    assert isinstance(make_sim_link("tcp:127.0.0.1", 1, 1, True, 0.05, 50.0, ev, None, None, 3), Px4SimLink)


@pytest.mark.parametrize("rates", ["sensor", "state"])
def test_states_from_hil_sensor(rates: str) -> None:
    srv = TcpServer("127.0.0.1", 0)
    notes: list[str] = []
    link = Px4SimLink("127.0.0.1", srv.port, 1, 1, True, 0.05, 50.0, EventSink(lambda t, s: notes.append(t)),
                      rates=rates, retry=0.01)
    link.open()
    try:
        conn = None
        end = time.monotonic() + 5
        while conn is None and time.monotonic() < end:
            link.maintain(time.monotonic())
            got = srv.accept()
            conn = got[0] if got else None
        assert conn is not None
        link.send_heartbeat(0.0, (2, 12, 0, 0, 3))
        enc = FastEncoder(1, 51)
        sensor, hsq = enc.packer("hil_sensor"), enc.packer("hil_state_quaternion")
        q = euler_to_quat_scalar(0.1, -0.2, 0.3)
        gyro = (0.01, 0.02, 0.03)

        def s(t: int, imu: int = 0) -> bytes:
            return sensor(t, 0.0, 0.0, -9.8, *gyro, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 7 | 56, imu)

        def h(t: int) -> bytes:
            return hsq(t, *q, 0.01, -0.02, -0.03, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)

        conn.setblocking(True)
        # no quaternion yet: refused (answered idle by the tick); then both orders; another IMU ignored
        out: list = []
        for chunk, n in ((s(0), 1), (h(4000) + s(4000) + s(8000) + h(8000) + s(8000, imu=1), 3)):
            conn.sendall(chunk)
            end = time.monotonic() + 5
            while len(out) < n and time.monotonic() < end:
                out += link.poll(time.monotonic(), 1.0)
        assert isinstance(out[0], RejectedState) and out[0].t_us == 0
        assert any("without a HIL_STATE_QUATERNION" in n for n in notes)
        for st, t in zip(out[1:], (4000, 8000), strict=True):
            assert isinstance(st, VehicleState) and st.t_us == t
            assert st.angles == pytest.approx((0.1, -0.2, 0.3), abs=1e-6)
            want = gyro if rates == "sensor" else (0.01, -0.02, -0.03)
            assert st.rates == pytest.approx(want, abs=1e-6)
        assert link.counters["sim_other_imu"] == 1
        link.send_controls(0.0, 8000, (0.5, 0.5, 0.5, 0.5), True)
        frames: list[bytes] = []
        sp = FrameSplitter()
        act = FastDecoder("hil_actuator_controls")
        conn.settimeout(5)
        while not any(act.parse(f) for f in frames):
            frames += sp.feed(conn.recv(4096))
        a = next(act.parse(f) for f in frames if act.parse(f))[2]
        assert a[0] == 8000 and a[1] & 1 and a[2:6] == pytest.approx((0.5,) * 4)
        conn.close()
        end = time.monotonic() + 5
        while link.connected and time.monotonic() < end:
            link.poll(time.monotonic(), 1.0)
        assert not link.connected and any("went away" in n for n in notes)
    finally:
        link.close()
        srv.close()
