"""The SITL server's wire format: the datagrams it sends and reads (`SitlWire`), and the controls' sanitising.

- State: ONE datagram holding `ATTITUDE` (time_boot_ms = sim time in ms; roll,
  pitch, yaw Euler ZYX wrapped to (−π, π], rad; rollspeed/pitchspeed/yawspeed = body
  rates p, q, r in rad/s) followed by `HIL_STATE_QUATERNION` (time_usec = sim time
  in µs exactly, attitude_quaternion [w, x, y, z] of body FRD w.r.t. NED, the body
  rates in rad/s; every other field 0). `HEARTBEAT`: MAV_TYPE_QUADROTOR (HEXAROTOR, … by rotor count),
  MAV_AUTOPILOT_GENERIC, ids `sim.sysid` / `sim.compid`.
- Input: `HIL_ACTUATOR_CONTROLS`, controls[0..n-1] = Ω_i/Ω_max ∈ [0, 1] for the airframe's n rotors in
  its output order (paper_plus: eq. (4)'s 1 aft, 2 left, 3 front, 4 right; quad_x, quad_plus, hexa_x:
  PX4's motor order); without MAV_MODE_FLAG_SAFETY_ARMED
  in `mode` all rotors are commanded to 0. NaN → 0, ±inf and out-of-range values
  clamped to [0, 1]; each kind counted (`sanitise`).

Unsigned, the state and heartbeat are packed and one HIL_ACTUATOR_CONTROLS parsed by the fast
struct-based codec (`attctl.mavlink.codec.FastEncoder` / `FastDecoder`); signed (`signing.key_file`), or for
anything else received, pymavlink's `MavCodec` (a resent state is signed again, never replayed). Which
sender and which signature counts is `sitl.admission`'s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from attctl.mavlink.codec import MAV, FastDecoder, FastEncoder, MavCodec, vehicle_type
from attctl.mavlink.signing import SigningState
from sitl.counters import SitlCounters

ARMED_FLAG = MAV.MAV_MODE_FLAG_SAFETY_ARMED  # in HIL_ACTUATOR_CONTROLS.mode and our HEARTBEAT
#: One HIL_ACTUATOR_CONTROLS as the server uses it: (time_usec µs, controls, mode).
Actuation = tuple[int, Sequence[float], int]


def sanitise(values: Sequence[float], counters: SitlCounters, n: int = 4) -> tuple[float, ...]:
    """The first `n` controls (one per rotor) as floats in [0, 1]: NaN → 0 and ±inf / out-of-range clipped, each
    counted; missing ones 0."""
    if n == 4 and len(values) >= 4:
        c0, c1, c2, c3 = values[0], values[1], values[2], values[3]
        if 0.0 <= c0 <= 1.0 and 0.0 <= c1 <= 1.0 and 0.0 <= c2 <= 1.0 and 0.0 <= c3 <= 1.0:  # NaN fails
            return (float(c0), float(c1), float(c2), float(c3))
    head = values[:n]
    if len(head) == n:
        for v in head:
            if not (0.0 <= v <= 1.0):  # NaN fails
                break
        else:
            return tuple([float(v) for v in head])
    out = []
    for v in head:
        if v != v:  # NaN
            counters.nonfinite_controls += 1
            v = 0.0
        elif v < 0.0 or v > 1.0:
            if math.isinf(v):
                counters.nonfinite_controls += 1
            else:
                counters.out_of_range_controls += 1
            v = 0.0 if v < 0.0 else 1.0
        out.append(float(v))
    while len(out) < n:
        out.append(0.0)
    return tuple(out)


class SitlWire:
    """Packs the state and heartbeat datagrams and reads the actuator ones, with ids `sysid` / `compid`
    (signed by `signing` when it is not None, on link `link_id`)."""

    def __init__(self, sysid: int, compid: int, signing: SigningState | None, link_id: int,
                 n_rotors: int = 4) -> None:
        self.signed = signing is not None
        self.mav_type = vehicle_type(n_rotors)
        self.codec = MavCodec(sysid, compid, signing=signing, link_id=link_id)
        self.enc = FastEncoder(sysid, compid)
        self._pack_att = self.enc.packer("attitude")
        self._pack_hsq = self.enc.packer("hil_state_quaternion")
        self._pack_hb = self.enc.packer("heartbeat")
        self._act = FastDecoder("hil_actuator_controls")
        self._hb_id = FastDecoder("heartbeat").msgid

    def state(self, t_us: int, o: Sequence[float]) -> bytes:
        """The state datagram for sim time `t_us` (µs) of the observation `o` (`sitl.vehicle.Vehicle.observe`:
        roll, pitch, yaw rad, p, q, r rad/s, quaternion w, x, y, z); signed with a fresh timestamp when signing
        is on."""
        if self.signed:
            enc = self.codec.encode
            return (enc("attitude", (t_us // 1000) & 0xFFFFFFFF, o[0], o[1], o[2], o[3], o[4], o[5])
                    + enc("hil_state_quaternion", t_us, (o[6], o[7], o[8], o[9]), o[3], o[4], o[5],
                          0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
        return (self._pack_att((t_us // 1000) & 0xFFFFFFFF, o[0], o[1], o[2], o[3], o[4], o[5])
                + self._pack_hsq(t_us, o[6], o[7], o[8], o[9], o[3], o[4], o[5],
                                 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))

    def heartbeat(self, armed: bool) -> bytes:
        """Our HEARTBEAT: HIL enabled, armed as the vehicle is."""
        base = MAV.MAV_MODE_FLAG_HIL_ENABLED | (ARMED_FLAG if armed else 0)
        if self.signed:
            return self.codec.encode("heartbeat", self.mav_type, MAV.MAV_AUTOPILOT_GENERIC, base, 0,
                                     MAV.MAV_STATE_ACTIVE)
        return self._pack_hb(0, self.mav_type, MAV.MAV_AUTOPILOT_GENERIC, base, MAV.MAV_STATE_ACTIVE, 3)

    def fast_actuator(self, data: bytes) -> Actuation | None:
        """The fast path: `data` as one unsigned HIL_ACTUATOR_CONTROLS, None when it is anything else."""
        r = self._act.parse(data)
        if r is None:
            return None
        v = r[2]
        return (v[0], v[2:18], v[18])

    def decode(self, data: bytes, counters: SitlCounters,
               admits: Callable[[MavCodec, Any], bool] | None) -> tuple[list[Actuation], bool]:
        """The slow path: decode with pymavlink via MavCodec; (the actuator messages, whether a HEARTBEAT came).
        Only the messages `admits` (the signing policy, None when signing is off) lets through count; the
        rest is counted (malformed, wrong_type) as are the messages (actuator_in, heartbeats_in)."""
        codec = self.codec
        before = codec.bad_packets
        msgs = codec.decode(data)
        if codec.bad_packets - before or not msgs:
            counters.malformed += 1
        out: list[Actuation] = []
        heartbeat = False
        for m in msgs:
            if admits is not None and not admits(codec, m):
                continue
            typ = m.get_type()
            if typ == "HIL_ACTUATOR_CONTROLS":
                counters.actuator_in += 1
                out.append((int(m.time_usec), list(m.controls), int(m.mode)))
            elif typ == "HEARTBEAT":
                counters.heartbeats_in += 1
                heartbeat = True
            else:
                counters.wrong_type += 1
        return out, heartbeat
