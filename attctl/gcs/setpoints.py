"""SET_ATTITUDE_TARGET in: the MAVLink message decoded and validated into a `Setpoint` value for the tick.

The tick (attctl.daemon.tick) receives `Setpoint` values, never MAVLink messages: this handler reads the
message's fields (q, body rates, thrust, type_mask, thrust_body), checks them against the live limits
(attctl.control.setpoint.parse_setpoint) and hands the result — a setpoint, or None and the reason — on.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from attctl.control.setpoint import Setpoint, SetpointLimits, parse_setpoint
from attctl.gcs.links import Peer
from attctl.params.table import LiveSettings

SetpointSink = Callable[[float, "Setpoint | None", "str | None"], None]


def setpoint_handler(sink: SetpointSink, settings: Callable[[], LiveSettings], quat_tolerance: float,
                     max_rate: float, control_time: Callable[[], float]) -> Callable[[float, Peer, Any], None]:
    """The receiver's SET_ATTITUDE_TARGET handler: decodes, validates with the live ATC_MAX_TILT and
    ATC_REF_RATE, the configured quaternion tolerance and body-rate limit (rad/s), stamps with the control
    clock and passes (now, setpoint or None, reason) to `sink`."""

    def on_message(now: float, peer: Peer, m: Any) -> None:
        live = settings()
        limits = SetpointLimits(quat_tolerance, live.max_tilt, max_rate, live.ref_rate_limit)
        sp, reason = parse_setpoint(m.type_mask, m.q, (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate),
                                    m.thrust, limits, control_time(), getattr(m, "thrust_body", (0.0, 0.0, 0.0)))
        sink(now, sp, reason)

    return on_message
