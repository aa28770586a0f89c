"""Offboard attitude setpoints: SET_ATTITUDE_TARGET's fields → a validated `Setpoint` (pure).

`type_mask` bits (MAVLink ATTITUDE_TARGET_TYPEMASK): 1/2/4 ignore the body roll/pitch/yaw
rate, 32 (THRUST_BODY_SET) takes the thrust from `thrust_body` instead of `thrust`, 64
ignores the thrust, 128 ignores the attitude. The quaternion is [w, x, y, z] of body FRD
w.r.t. NED; body rates rad/s; thrust normalised 0..1.

As PX4's mavlink_receiver (handle_message_set_attitude_target) does:
- beside an attitude only the yaw rate is used as feed-forward; roll and pitch rates are
  used only when the attitude is ignored (rate mode). They are still checked (finite, in
  range): a malformed field refuses the setpoint even when it would go unused.
- THRUST_BODY_SET: a multicopter makes thrust along body −z only, so the collective is
  −thrust_body[2] (0..1); the x and y components are ignored.
- a roll or pitch beyond ATC_MAX_TILT is clamped to it (and reported), not refused.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from attctl.core.angles import quat_to_euler_scalar

ATTITUDE_IGNORE = 128
THROTTLE_IGNORE = 64
THRUST_BODY_SET = 32
RATE_IGNORE = (1, 2, 4)


@dataclass(frozen=True)
class SetpointLimits:
    """What a setpoint may ask: | |q| − 1 | ≤ quat_tolerance; |roll|, |pitch| clamped to max_tilt (rad);
    |body rate| ≤ max_rate (rad/s); rate feed-forward clipped to ±rate_limit (rad/s)."""

    quat_tolerance: float
    max_tilt: float
    max_rate: float
    rate_limit: float


@dataclass(frozen=True)
class Setpoint:
    """A valid SET_ATTITUDE_TARGET, converted: angles (φ, θ, ψ) rad (None = attitude ignored), body-rate
    feed-forward rad/s (0 on ignored or unused axes, clipped to the rate limit), thrust 0..1 (None =
    ignored), t the control-clock time (s) it arrived at; tilt_clamped when roll or pitch was limited."""

    angles: tuple[float, float, float] | None
    rate_ff: tuple[float, float, float]
    thrust: float | None
    t: float
    tilt_clamped: bool = False


def _clamp(v: float, lim: float) -> float:
    return min(max(v, -lim), lim)


def parse_setpoint(type_mask: int, q: Sequence[float], body_rates: Sequence[float], thrust: float,
                   limits: SetpointLimits, t: float,
                   thrust_body: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[Setpoint | None, str | None]:
    """(Setpoint, None) for a valid target, else (None, the reason it was refused)."""
    mask = int(type_mask)
    reason = None
    angles = None
    clamped = False
    if not mask & ATTITUDE_IGNORE:
        qv = [float(v) for v in q]
        n = math.sqrt(sum(v * v for v in qv)) if all(map(math.isfinite, qv)) else math.nan
        if not abs(n - 1.0) <= limits.quat_tolerance:
            reason = "quaternion not finite/unit"
        else:
            roll, pitch, yaw = quat_to_euler_scalar(qv[0] / n, qv[1] / n, qv[2] / n, qv[3] / n)
            lim = limits.max_tilt
            clamped = abs(roll) > lim or abs(pitch) > lim
            angles = (_clamp(roll, lim), _clamp(pitch, lim), yaw)
    rates: list[float | None] = [None, None, None]
    for i, (bit, v) in enumerate(zip(RATE_IGNORE, body_rates, strict=True)):
        if not mask & bit:
            v = float(v)
            if not math.isfinite(v) or abs(v) > limits.max_rate:
                reason = reason or "body rate not finite/in range"
            rates[i] = v
    th = None
    if not mask & THROTTLE_IGNORE:
        th = -float(thrust_body[2]) if mask & THRUST_BODY_SET else float(thrust)
        if not (math.isfinite(th) and 0.0 <= th <= 1.0):
            reason = reason or ("thrust_body z not in [-1, 0]" if mask & THRUST_BODY_SET else "thrust not in [0, 1]")
    if angles is None and all(r is None for r in rates) and th is None:
        reason = reason or "type_mask ignores everything"
    if reason is not None:
        return None, reason
    if angles is not None:  # beside an attitude only the yaw rate is a feed-forward (PX4)
        rates[0] = rates[1] = None
    lim = limits.rate_limit
    ff = tuple(0.0 if v is None else _clamp(v, lim) for v in rates)
    return Setpoint(angles, ff, th, t, clamped), None  # type: ignore[arg-type]
