"""Pure mappings between attctl's telemetry documents / MAVLink values and what the ROS 2 node publishes or
takes (no rclpy, no I/O): plain tuples and dicts the node copies into messages.

State document (`attctl/<sysid>/state`, the per-tick sample table of attctl.control.sample): `t` s (vehicle
time: sim time in lockstep), `attitude` [φ, θ, ψ] rad (body FRD in world NED), `rates` [p, q, r] rad/s (FRD),
`ref` [φ, θ, ψ] rad, `torque_cmd` / `torque_applied` [u2, u3, u4] N·m (FRD), `rotor_speed` [Ω1..Ωn] rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from attctl.params.table import PARAMS
from attctl.ros2 import frames

#: Custom modes as PX4 lays them out (DESIGN.md "Modes"): name → (main mode, sub mode) for MAV_CMD_DO_SET_MODE.
MODES: dict[str, tuple[int, int]] = {"offboard": (6, 0), "hold": (4, 3), "trajectory": (4, 4)}

#: The MAVLink parameters exposed as ROS parameters of the same name (the law and its gains); the node reads
#: each from the vehicle and writes a change with PARAM_SET, accepting it only when the vehicle echoes it.
ROS_PARAMS: tuple[str, ...] = ("ATC_LAW", "ATC_K1", "ATC_K2", "ATC_SMOOTH_L", "ATC_EXP_NUM", "ATC_EXP_DEN",
                               "ATC_SP_TIMEOUT")
#: Those of them that are integers on the vehicle (ROS integer parameters), from the parameter table.
INT_PARAMS = frozenset(p.name for p in PARAMS if p.name in ROS_PARAMS and p.integer)


def stamp(t_s: float) -> tuple[int, int]:
    """Vehicle time t (s, ≥ 0) → (sec, nanosec) of a builtin_interfaces/Time."""
    ns = max(0, round(float(t_s) * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def _vec(doc: Mapping[str, Any], key: str, n: int | None = 3) -> tuple[float, ...] | None:
    v = doc.get(key)
    if not isinstance(v, list) or (n is not None and len(v) != n):
        return None
    out = tuple(float("nan") if x is None else float(x) for x in v)
    return out


@dataclass(frozen=True)
class StateOut:
    """One state document as the node publishes it (ROS frames: ENU world, FLU body)."""

    t: float                        # vehicle time, s
    orientation: frames.Quat        # base_link in world ENU, (w, x, y, z)
    rates_flu: frames.Vec3          # rad/s
    target: frames.Quat | None      # attitude target (ref) in ENU/FLU, (w, x, y, z)
    torque_cmd_flu: frames.Vec3 | None
    torque_applied_flu: frames.Vec3 | None
    rotor_speed: tuple[float, ...]  # rad/s, the airframe's output order


def state_out(doc: Mapping[str, Any]) -> StateOut | None:
    """A state document → `StateOut`; None when it lacks the time, attitude or rates, or they are not finite
    (a sample with a null attitude is not published)."""
    t = doc.get("t")
    att, rates = _vec(doc, "attitude"), _vec(doc, "rates")
    if not isinstance(t, (int, float)) or att is None or rates is None:
        return None
    if not all(math.isfinite(x) for x in (float(t), *att, *rates)):
        return None
    ref = _vec(doc, "ref")
    cmd = _vec(doc, "torque_cmd") or _vec(doc, "torque")
    applied = _vec(doc, "torque_applied")
    return StateOut(
        t=float(t), orientation=frames.euler_ned_frd_to_enu_flu(*att), rates_flu=frames.frd_to_flu(rates),
        target=frames.euler_ned_frd_to_enu_flu(*ref) if ref and all(map(math.isfinite, ref)) else None,
        torque_cmd_flu=frames.frd_to_flu(cmd) if cmd else None,
        torque_applied_flu=frames.frd_to_flu(applied) if applied else None,
        rotor_speed=_vec(doc, "rotor_speed", None) or ())


def status_values(doc: Mapping[str, Any]) -> tuple[int, str, dict[str, str]]:
    """A status document → (diagnostic level 0 OK / 1 WARN, message, key → value strings: mode, armed,
    failsafe, law)."""
    failsafe = doc.get("failsafe")
    values = {"mode": str(doc.get("mode", "")), "armed": "true" if doc.get("armed") else "false",
              "failsafe": "" if failsafe is None else str(failsafe), "law": str(doc.get("law", ""))}
    level = 0 if failsafe is None else 1
    message = f"{values['mode']}{' armed' if doc.get('armed') else ''}" + (f" failsafe: {failsafe}" if failsafe
                                                                           else "")
    return level, message, values


def thrust_checked(value: float) -> tuple[float | None, str]:
    """A normalised collective thrust [0, 1] from ROS → (value, "") or (None, reason)."""
    v = float(value)
    if not math.isfinite(v) or not 0.0 <= v <= 1.0:
        return None, f"thrust {v} is not in [0, 1]"
    return v, ""


def param_value(name: str, value: Any) -> tuple[float | None, str]:
    """A ROS parameter value for MAVLink parameter `name` → (float to send, "") or (None, reason)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None, f"{name}: {value!r} is not a number"
    v = float(value)
    if not math.isfinite(v):
        return None, f"{name}: {v} is not finite"
    if name in INT_PARAMS and v != int(v):
        return None, f"{name}: {v} is not an integer"
    return v, ""


def same_param(sent: float, echoed: float) -> bool:
    """Whether a PARAM_VALUE echo carries the value sent (MAVLink floats are float32)."""
    return abs(float(sent) - float(echoed)) <= 1e-6 * max(1.0, abs(float(sent)))
