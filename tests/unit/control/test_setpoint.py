"""SET_ATTITUDE_TARGET as PX4 reads it (finding 13): thrust_body, tilt clamped, yaw-rate-only feed-forward."""

from __future__ import annotations

import math

import pytest

from attctl.control.setpoint import THRUST_BODY_SET, SetpointLimits, parse_setpoint

LIM = SetpointLimits(0.05, 1.0, 50.0, 6.0)


def _q_roll(phi: float) -> tuple[float, float, float, float]:
    return (math.cos(phi / 2), math.sin(phi / 2), 0.0, 0.0)


def test_thrust_body_bit_takes_the_thrust_from_thrust_body() -> None:
    sp, why = parse_setpoint(THRUST_BODY_SET, (1, 0, 0, 0), (0, 0, 0), 0.9, LIM, 0.0, (0.1, -0.2, -0.3))
    assert why is None and sp.thrust == pytest.approx(0.3)
    sp, why = parse_setpoint(0, (1, 0, 0, 0), (0, 0, 0), 0.9, LIM, 0.0, (0.0, 0.0, -0.3))
    assert sp.thrust == pytest.approx(0.9)  # bit clear: the thrust field
    sp, why = parse_setpoint(THRUST_BODY_SET, (1, 0, 0, 0), (0, 0, 0), 0.5, LIM, 0.0, (0.0, 0.0, 0.4))
    assert sp is None and "thrust_body" in why  # pointing down: not a multicopter's thrust


def test_tilt_beyond_the_limit_is_clamped_and_reported() -> None:
    sp, why = parse_setpoint(0, _q_roll(1.4), (0, 0, 0), 0.5, LIM, 0.0)
    assert why is None and sp.tilt_clamped and sp.angles[0] == pytest.approx(1.0)
    sp, _ = parse_setpoint(0, _q_roll(-0.5), (0, 0, 0), 0.5, LIM, 0.0)
    assert not sp.tilt_clamped and sp.angles[0] == pytest.approx(-0.5)


def test_beside_an_attitude_only_the_yaw_rate_is_a_feed_forward() -> None:
    sp, why = parse_setpoint(0, _q_roll(0.2), (0.5, -0.4, 0.3), 0.5, LIM, 0.0)
    assert why is None and sp.rate_ff == (0.0, 0.0, 0.3)
    sp, why = parse_setpoint(128, (1, 0, 0, 0), (0.5, -0.4, 0.3), 0.5, LIM, 0.0)  # rate mode: all three
    assert sp.rate_ff == (0.5, -0.4, 0.3)
    sp, why = parse_setpoint(0, _q_roll(0.2), (math.nan, 0.0, 0.0), 0.5, LIM, 0.0)
    assert sp is None and "body rate" in why  # unused but malformed: still refused
