"""Frame conversions between attctl's aerospace frames (world NED, body FRD) and ROS's REP-103/REP-105 frames
(world ENU, body FLU, i.e. `map`/`odom` and `base_link`), exactly as mavros does them for PX4.

mavros, `mavros/src/lib/ftf_frame_conversions.cpp` (mavros::ftf::detail):
- `NED_ENU_Q = quaternion_from_rpy(M_PI, 0.0, M_PI_2)`: +π about X followed by +π/2 about Z, the static
  rotation between the NED and ENU world frames; `AIRCRAFT_BASELINK_Q = quaternion_from_rpy(M_PI, 0.0, 0.0)`:
  +π about X, the static rotation between the aircraft (FRD) and base_link (FLU) body frames.
- `transform_orientation_ned_enu(q) = NED_ENU_Q * q` and `transform_orientation_aircraft_baselink(q) =
  q * AIRCRAFT_BASELINK_Q`. mavros' imu plugin (`handle_attitude_quaternion`) publishes
  `transform_orientation_aircraft_baselink(transform_orientation_ned_enu(q_ned_frd))`, and its setpoint_raw
  plugin sends `transform_orientation_ned_enu(transform_orientation_baselink_aircraft(q_enu_flu))`; both static
  rotations are half-turns, so each is its own inverse and the same formula goes both ways.
- body vectors (rates, torques): `transform_frame_aircraft_baselink(v)` = AIRCRAFT_BASELINK_Q applied to v,
  i.e. (x, −y, −z).

Quaternions here are (w, x, y, z) tuples, scalar first (attctl.core.angles' order); ROS messages carry x, y, z, w.
Scalar forms only: the node converts one message at a time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from attctl.core.angles import euler_to_quat_scalar, quat_multiply_scalar, quat_to_euler_scalar

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

_H = math.sqrt(0.5)
#: mavros' NED_ENU_Q = quaternion_from_rpy(π, 0, π/2) = qz(π/2)·qx(π), (w, x, y, z).
NED_ENU_Q: Quat = (0.0, _H, _H, 0.0)
#: mavros' AIRCRAFT_BASELINK_Q = quaternion_from_rpy(π, 0, 0) = qx(π), (w, x, y, z).
AIRCRAFT_BASELINK_Q: Quat = (0.0, 1.0, 0.0, 0.0)


def _canonical(q: Quat) -> Quat:
    """q or −q, whichever has w ≥ 0 (the same rotation; ROS and MAVLink accept either)."""
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def ned_frd_to_enu_flu(q_ned_frd: Quat) -> Quat:
    """Attitude of body FRD in world NED → attitude of base_link (FLU) in world ENU: mavros'
    `transform_orientation_aircraft_baselink(transform_orientation_ned_enu(q))`."""
    return _canonical(quat_multiply_scalar(quat_multiply_scalar(NED_ENU_Q, q_ned_frd), AIRCRAFT_BASELINK_Q))


def enu_flu_to_ned_frd(q_enu_flu: Quat) -> Quat:
    """The inverse of `ned_frd_to_enu_flu`: mavros' `transform_orientation_ned_enu(
    transform_orientation_baselink_aircraft(q))` (both static rotations are their own inverses)."""
    return _canonical(quat_multiply_scalar(quat_multiply_scalar(NED_ENU_Q, q_enu_flu), AIRCRAFT_BASELINK_Q))


def frd_to_flu(v: Sequence[float]) -> Vec3:
    """A body vector (rates rad/s, torque N·m) in FRD → FLU: mavros' `transform_frame_aircraft_baselink`."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


#: FLU → FRD is the same half-turn.
flu_to_frd = frd_to_flu


def euler_ned_frd_to_enu_flu(roll: float, pitch: float, yaw: float) -> Quat:
    """attctl's Euler ZYX angles (φ, θ, ψ) rad of body FRD in world NED → the (w, x, y, z) ENU/FLU quaternion."""
    return ned_frd_to_enu_flu(euler_to_quat_scalar(roll, pitch, yaw))


def enu_flu_to_euler_ned_frd(q_enu_flu: Quat) -> Vec3:
    """An ENU/FLU quaternion (w, x, y, z) → attctl's Euler ZYX (φ, θ, ψ) rad in NED/FRD."""
    return quat_to_euler_scalar(*enu_flu_to_ned_frd(q_enu_flu))


def checked_unit_quat(q: Quat, tolerance: float = 1e-2) -> tuple[Quat | None, str]:
    """(q normalised, "") for a finite quaternion whose norm is within `tolerance` of 1; (None, reason) else.
    A non-finite or far-from-unit quaternion is never forwarded."""
    if not all(math.isfinite(c) for c in q):
        return None, f"quaternion {q} is not finite"
    n = math.sqrt(sum(c * c for c in q))
    if abs(n - 1.0) > tolerance:
        return None, f"quaternion norm {n:.6g} is not 1 (tolerance {tolerance})"
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n), ""
