"""attctl.ros2.mapping: telemetry documents → what the node publishes, and the checks of what it takes in."""

from __future__ import annotations

import math

import pytest

from attctl.ros2 import frames, mapping


def state_doc(**over: object) -> dict:
    doc = {"t": 1.25, "attitude": [0.1, -0.2, 0.3], "rates": [0.01, 0.02, -0.03], "ref": [0.2, 0.0, 0.0],
           "torque_cmd": [1e-3, -2e-3, 3e-4], "torque_applied": [1e-3, -2e-3, 3e-4],
           "rotor_speed": [400.0, 401.0, 402.0, 403.0], "mode": "OFFBOARD", "armed": True}
    doc.update(over)
    return doc


def test_state_converted_to_ros_frames() -> None:
    s = mapping.state_out(state_doc())
    assert s is not None and s.t == 1.25
    assert s.orientation == frames.euler_ned_frd_to_enu_flu(0.1, -0.2, 0.3)
    assert s.rates_flu == (0.01, -0.02, 0.03)
    assert s.target == frames.euler_ned_frd_to_enu_flu(0.2, 0.0, 0.0)
    assert s.torque_cmd_flu == (1e-3, 2e-3, -3e-4) and s.torque_applied_flu == (1e-3, 2e-3, -3e-4)
    assert s.rotor_speed == (400.0, 401.0, 402.0, 403.0)


def test_former_torque_key_is_read_too() -> None:
    doc = state_doc(torque=[1.0, 2.0, 3.0])
    del doc["torque_cmd"]
    s = mapping.state_out(doc)
    assert s is not None and s.torque_cmd_flu == (1.0, -2.0, -3.0)


@pytest.mark.parametrize("over", [{"attitude": [None, 0.0, 0.0]}, {"rates": [0.0, 0.0]}, {"t": None},
                                  {"attitude": "x"}])
def test_state_without_a_finite_attitude_is_not_published(over: dict) -> None:
    assert mapping.state_out(state_doc(**over)) is None


def test_null_reference_gives_no_target() -> None:
    s = mapping.state_out(state_doc(ref=[None, 0.0, 0.0]))
    assert s is not None and s.target is None


def test_stamp() -> None:
    assert mapping.stamp(1.25) == (1, 250_000_000)
    assert mapping.stamp(0.001) == (0, 1_000_000)
    assert mapping.stamp(-1.0) == (0, 0)


def test_status_values() -> None:
    level, message, values = mapping.status_values({"mode": "HOLD", "armed": False, "failsafe": "state lost",
                                                    "law": "nftbsc"})
    assert level == 1 and "failsafe: state lost" in message
    assert values == {"mode": "HOLD", "armed": "false", "failsafe": "state lost", "law": "nftbsc"}
    level, message, values = mapping.status_values({"mode": "OFFBOARD", "armed": True, "failsafe": None})
    assert level == 0 and message == "OFFBOARD armed" and values["failsafe"] == ""


@pytest.mark.parametrize("v, ok", [(0.0, True), (0.5, True), (1.0, True), (-0.1, False), (1.5, False),
                                   (math.nan, False), (math.inf, False)])
def test_thrust_checked(v: float, ok: bool) -> None:
    value, why = mapping.thrust_checked(v)
    assert (value is not None) == ok and (why == "") == ok


def test_param_value_checks() -> None:
    assert mapping.param_value("ATC_K1", 2.5) == (2.5, "")
    assert mapping.param_value("ATC_LAW", 2) == (2.0, "")
    assert mapping.param_value("ATC_LAW", 1.5)[0] is None
    assert "not finite" in mapping.param_value("ATC_K1", math.nan)[1]
    assert "not a number" in mapping.param_value("ATC_K1", "3")[1]
    assert "not a number" in mapping.param_value("ATC_K1", True)[1]


def test_ros_parameters_are_vehicle_parameters() -> None:
    from attctl.params.table import PARAMS

    assert set(mapping.ROS_PARAMS) <= {p.name for p in PARAMS if not p.readonly}
    assert {"ATC_LAW", "ATC_EXP_NUM", "ATC_EXP_DEN"} == mapping.INT_PARAMS


def test_same_param_float32() -> None:
    assert mapping.same_param(3.1, 3.0999999046325684)
    assert not mapping.same_param(3.1, 3.0)
