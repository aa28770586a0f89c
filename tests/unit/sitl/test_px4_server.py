"""sitl.px4_server: the specific force and field of the attitude-only plant, the messages of one step."""

from __future__ import annotations

import math

import pytest

from attctl.config.schema import ConfigError
from attctl.core.angles import euler_to_quat_scalar
from attctl.mavlink.codec import FastDecoder
from attctl.mavlink.tcp import FrameSplitter
from sitl.config import load_sitl_config
from sitl.px4_server import G, Px4SitlServer, body_from_ned, specific_force


def test_specific_force_is_minus_g_rotated_into_the_body() -> None:
    assert specific_force((1.0, 0.0, 0.0, 0.0)) == pytest.approx((0.0, 0.0, -G))
    th = 0.3  # nose up: the accelerometer's x reads +g·sin θ
    assert specific_force(euler_to_quat_scalar(0.0, th, 0.0)) == pytest.approx(
        (G * math.sin(th), 0.0, -G * math.cos(th)))
    ph = 0.2  # right wing down: y reads −g·sin φ
    assert specific_force(euler_to_quat_scalar(ph, 0.0, 0.0)) == pytest.approx(
        (0.0, -G * math.sin(ph), -G * math.cos(ph)))
    # yaw only turns the field, not gravity
    q = euler_to_quat_scalar(0.0, 0.0, math.pi / 2)
    assert body_from_ned(q, (1.0, 0.0, 0.0)) == pytest.approx((0.0, -1.0, 0.0))


def test_one_step_messages(tmp_path) -> None:
    cfg = load_sitl_config(None, ["sim.protocol=px4", "sim.port=0", "initial.attitude=[0,0.3,0]",
                                  "initial.rates=[0.1,0.2,0.3]", "sim.state_rates_frame=flu"])
    srv = Px4SitlServer(cfg)
    try:
        frames = FrameSplitter().feed(srv.state())
        assert len(frames) == 2
        hsq = FastDecoder("hil_state_quaternion").parse(frames[0])
        sensor = FastDecoder("hil_sensor").parse(frames[1])
        assert hsq is not None and sensor is not None
        s, q = sensor[2], hsq[2]
        assert s[0] == q[0] == 0  # time_usec: the sim time
        assert s[4:7] == pytest.approx((0.1, 0.2, 0.3))  # the gyro: FRD
        assert q[5:8] == pytest.approx((0.1, -0.2, -0.3))  # state rates as RotorPy sends them (FLU)
        assert s[1:4] == pytest.approx((G * math.sin(0.3), 0.0, -G * math.cos(0.3)), abs=1e-5)
        assert s[15] == 0 and s[14] & 56
    finally:
        srv.server.close()
        srv.truth.close()


def test_px4_protocol_config_limits() -> None:
    with pytest.raises(ConfigError, match="lockstep"):
        load_sitl_config(None, ["sim.protocol=px4", "sim.mode=realtime"])
