"""attctl.ros2.frames: NED/FRD ↔ ENU/FLU exactly as mavros converts them (mavros/src/lib/ftf_frame_conversions.cpp:
NED_ENU_Q, AIRCRAFT_BASELINK_Q, transform_orientation_ned_enu, transform_orientation_aircraft_baselink,
transform_frame_aircraft_baselink). Pure, no rclpy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from attctl.core.angles import euler_to_quat_scalar, quat_multiply_scalar, quat_to_dcm
from attctl.ros2 import frames

angle = st.floats(-math.pi, math.pi, allow_nan=False)
tilt = st.floats(-1.5, 1.5, allow_nan=False)


def rot(q: frames.Quat) -> np.ndarray:
    """The rotation matrix of (w, x, y, z): body vectors → world."""
    return quat_to_dcm(np.array(q, dtype=float))


def test_static_quaternions_are_mavros_rpy() -> None:
    # mavros: quaternion_from_rpy(r, p, y) = AngleAxis(y, Z) * AngleAxis(p, Y) * AngleAxis(r, X)
    assert np.allclose(frames.NED_ENU_Q, euler_to_quat_scalar(math.pi, 0.0, math.pi / 2), atol=1e-12)
    assert np.allclose(frames.AIRCRAFT_BASELINK_Q, euler_to_quat_scalar(math.pi, 0.0, 0.0), atol=1e-12)
    # NED → ENU swaps x and y and flips z; FRD → FLU flips y and z
    assert np.allclose(rot(frames.NED_ENU_Q), [[0, 1, 0], [1, 0, 0], [0, 0, -1]], atol=1e-12)
    assert np.allclose(rot(frames.AIRCRAFT_BASELINK_Q), np.diag([1, -1, -1]), atol=1e-12)


def test_known_attitudes() -> None:
    h = math.sqrt(0.5)
    # level, nose north: base_link in ENU is yawed +90° (x axis = north)
    assert np.allclose(frames.euler_ned_frd_to_enu_flu(0.0, 0.0, 0.0), (h, 0.0, 0.0, h), atol=1e-12)
    # level, nose east (ψ = +90° in NED) is ENU yaw 0: the identity
    assert np.allclose(frames.euler_ned_frd_to_enu_flu(0.0, 0.0, math.pi / 2), (1.0, 0.0, 0.0, 0.0), atol=1e-12)
    # right wing down (φ > 0 in FRD) is a positive roll about base_link's x in FLU too
    r = 0.2
    expect = quat_multiply_scalar((h, 0.0, 0.0, h), (math.cos(r / 2), math.sin(r / 2), 0.0, 0.0))
    assert np.allclose(frames.euler_ned_frd_to_enu_flu(r, 0.0, 0.0), expect, atol=1e-12)
    # nose up (θ > 0 in FRD) is a negative pitch about FLU's y (y points left)
    q = frames.euler_ned_frd_to_enu_flu(0.0, 0.3, math.pi / 2)
    assert np.allclose(q, (math.cos(-0.15), 0.0, math.sin(-0.15), 0.0), atol=1e-12)


@given(angle, tilt, angle)
def test_same_physical_axes(roll: float, pitch: float, yaw: float) -> None:
    """Each body axis of the converted attitude points where the FRD one does, expressed in ENU."""
    q_ned = euler_to_quat_scalar(roll, pitch, yaw)
    q_enu = frames.ned_frd_to_enu_flu(q_ned)
    ned_to_enu = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], dtype=float)
    frd_to_flu = np.diag([1.0, -1.0, -1.0])
    # R_enu_flu = T_ned→enu · R_ned_frd · T_flu→frd
    assert np.allclose(rot(q_enu), ned_to_enu @ rot(q_ned) @ frd_to_flu, atol=1e-9)
    assert q_enu[0] >= 0.0 and math.isclose(sum(c * c for c in q_enu), 1.0, rel_tol=1e-12)


@given(angle, tilt, angle)
def test_round_trip(roll: float, pitch: float, yaw: float) -> None:
    """NED/FRD Euler → ENU/FLU quaternion → back (|θ| ≤ 1.5 rad: away from the Euler singularity)."""
    back = frames.enu_flu_to_euler_ned_frd(frames.euler_ned_frd_to_enu_flu(roll, pitch, yaw))
    assert abs(math.remainder(back[0] - roll, 2 * math.pi)) < 1e-9
    assert math.isclose(back[1], pitch, abs_tol=1e-9)
    assert abs(math.remainder(back[2] - yaw, 2 * math.pi)) < 1e-9


def test_body_vectors() -> None:
    assert frames.frd_to_flu((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)
    assert frames.flu_to_frd(frames.frd_to_flu((0.1, -0.2, 0.3))) == (0.1, -0.2, 0.3)
    assert np.allclose(rot(frames.AIRCRAFT_BASELINK_Q) @ np.array([1.0, 2.0, 3.0]), frames.frd_to_flu((1.0, 2.0, 3.0)))


@pytest.mark.parametrize("q, why", [
    ((float("nan"), 0.0, 0.0, 0.0), "not finite"),
    ((1.0, float("inf"), 0.0, 0.0), "not finite"),
    ((0.0, 0.0, 0.0, 0.0), "norm 0"),
    ((2.0, 0.0, 0.0, 0.0), "norm 2"),
])
def test_bad_quaternions_are_refused_with_a_reason(q: frames.Quat, why: str) -> None:
    out, reason = frames.checked_unit_quat(q)
    assert out is None and why in reason


def test_near_unit_quaternion_is_normalised() -> None:
    out, reason = frames.checked_unit_quat((1.001, 0.0, 0.0, 0.0))
    assert reason == "" and out == (1.0, 0.0, 0.0, 0.0)
