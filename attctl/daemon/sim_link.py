"""The sim link: vehicle state in (ATTITUDE / HIL_STATE_QUATERNION), actuator controls out.

`SimLink` owns the UDP link to the vehicle or SITL (DESIGN.md "Links and messages"):
it takes state only from the vehicle (the configured remote for `udpout:`, or for a
listening link the first sender, replaced only once it has been silent for the state
timeout), decodes and validates it into `VehicleState`, and sends the one
`HIL_ACTUATOR_CONTROLS` form there is: controls[0..n-1] = Ω_i/Ω_max ∈ [0, 1] of the airframe's n rotors in
its output order, `mode` with
MAV_MODE_FLAG_SAFETY_ARMED when armed, `flags` HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP in
lockstep, time_usec echoing the µs stamp of the state it answers. A state that decodes but
is refused (non-finite, out of range, not a unit quaternion) comes out as a `RejectedState`
with its time stamp, so that in lockstep it is still answered. Only the vehicle is
remembered: a stranger's datagram is counted and dropped, never added anywhere.
"""

from __future__ import annotations

import math
import socket
from collections import Counter
from collections.abc import Callable

from attctl.control.events import EventSink, Severity
from attctl.control.vehicle import RejectedState, VehicleState
from attctl.core.angles import quat_to_euler_scalar
from attctl.mavlink import codec as mio
from attctl.mavlink.signing import SigningState
from attctl.mavlink.udp import UdpLink, same_addr

MAV = mio.MAV
_ZERO16 = (0.0,) * 16
_ARMED = MAV.MAV_MODE_FLAG_SAFETY_ARMED
_ANGLE_LIMIT = math.pi + 1e-3  # rad: a reported angle beyond ±π (+ rounding) is not an attitude


class SimLink:
    """The link to the vehicle: `open()` binds; `poll(now)` returns the valid states received; `send_*` answer."""

    def __init__(self, endpoint: str, sysid: int, compid: int, lockstep: bool, quat_tolerance: float,
                 max_rate: float, events: EventSink, tap: Callable[[bytes], None] | None = None,
                 signing: SigningState | None = None, link_id: int = 3) -> None:
        """`signing`: the daemon's signing state (one stream table for every link) — with it, everything sent
        is signed with `link_id` and only validly signed, fresh states are taken (the SITL does the same with
        the same key file); without it the link is unsigned and takes the fast paths."""
        self.endpoint = endpoint
        self.lockstep = lockstep
        self.quat_tolerance = quat_tolerance
        self.max_rate = max_rate
        self.events = events
        self.tap = tap
        self.codec = mio.MavCodec(sysid, compid, link_id=link_id, signing=signing)
        self.signed = signing is not None
        # unsigned: the two outgoing messages are packed with pre-built headers (one sequence counter for
        # both), the same bytes pymavlink would produce, in a fifth of the time
        enc = mio.FastEncoder(sysid, compid)
        self._fast_att = mio.FastDecoder("attitude")
        self._fast_hsq = mio.FastDecoder("hil_state_quaternion")
        self._pack_controls = enc.packer("hil_actuator_controls")
        self._pack_heartbeat = enc.packer("heartbeat")
        self.link: UdpLink | None = None
        self.counters: Counter[str] = Counter()
        self._peer: tuple | None = None
        self._peer_seen = 0.0
        self._flags = MAV.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep else 0

    def open(self) -> None:
        """Bind the UDP socket (LinkError when the port is taken or the host unknown)."""
        self.link = UdpLink(self.endpoint, name="sim link", peer_timeout=5.0, reply_to_peers=False,
                            auto_peers=False)

    @property
    def sock(self) -> socket.socket:
        """The UDP socket (for select/poll)."""
        assert self.link is not None
        return self.link.sock

    @property
    def local_port(self) -> int:
        assert self.link is not None
        return int(self.link.local_address[1])

    def close(self) -> None:
        if self.link is not None:
            self.link.close()

    def maintain(self, now: float) -> None:
        """Housekeeping of the link (a UDP link has none; the TCP link of attctl.daemon.px4_link connects)."""

    # -- in ------------------------------------------------------------------------------------------------

    def _sender_ok(self, addr: tuple, now: float, state_timeout: float) -> bool | None:
        """True: the vehicle; False: a stranger; None: no vehicle latched (a listening link whose vehicle is
        unknown or has been silent for `state_timeout` s) — the sender is latched if it sends a state."""
        link = self.link
        assert link is not None
        if link.remote is not None:
            return same_addr(addr, link.remote)
        if self._peer is not None and addr == self._peer:
            self._peer_seen = now
            return True
        if self._peer is None or now - self._peer_seen > state_timeout:
            return None
        return False

    def poll(self, now: float, state_timeout: float,
             max_datagrams: int = 64) -> list[VehicleState | RejectedState]:
        """States received since the last call, oldest first: valid ones as VehicleState, decoded but refused
        ones as RejectedState (counted); strangers and garbage are dropped and counted. `state_timeout` (s):
        how long a listening link keeps its first sender."""
        assert self.link is not None
        out = []
        for data, addr in self.link.recv(now, max_datagrams):
            ok = self._sender_ok(addr, now, state_timeout)
            if ok is False:
                self.counters["sim_foreign"] += 1
                self.events.emit(now, "Refused traffic on the sim link from a stranger", Severity.WARNING,
                                 key="sim_foreign", min_interval=5.0)
                continue
            st = self._decode(data, now)
            if st is None:
                continue
            if ok is None:  # the first sender of a state on a listening link is the vehicle
                self._peer, self._peer_seen = addr, now
            out.append(st)
        return out

    def _fast_state(self, data: bytes, now: float) -> VehicleState | RejectedState | bool:
        """The SITL's state datagram — exactly one unsigned ATTITUDE then one HIL_STATE_QUATERNION — parsed with
        pre-built decoders (a tenth of pymavlink's cost); False when the datagram is anything else."""
        if len(data) < 24 or data[0] != 0xFD:
            return False
        n1 = data[1] + 12
        a = self._fast_att.parse(data[:n1])
        h = self._fast_hsq.parse(data[n1:]) if a is not None else None
        if h is None:
            return False
        if self.tap is not None:
            self.tap(data[:n1])
            self.tap(data[n1:])
        av = a[2]  # (time_boot_ms, roll, pitch, yaw, rollspeed, pitchspeed, yawspeed)  # type: ignore[index]
        return self._validated((av[1], av[2], av[3]), (av[4], av[5], av[6]), int(h[2][0]), now)

    def _decode(self, data: bytes, now: float) -> VehicleState | RejectedState | None:
        if not self.signed:
            fast = self._fast_state(data, now)
            if fast is not False:
                return fast  # type: ignore[return-value]
        msgs = self.codec.decode(data)
        if self.signed:
            msgs = self._signed_only(msgs, now)
        att = None
        t_us = None
        for m in msgs:
            if self.tap is not None:
                self.tap(bytes(m.get_msgbuf()))
            mt = m.get_type()
            if mt == "ATTITUDE":
                att = m
            elif mt == "HIL_STATE_QUATERNION":
                t_us = m.time_usec
                if att is None:
                    att = m
            elif mt != "HEARTBEAT":
                self.counters["sim_ignored"] += 1
        if att is None:
            if not msgs:
                self.counters["sim_malformed"] += 1
            return None
        return self._state(att, t_us, now)

    def _signed_only(self, msgs: list[mio.MAVLinkMessage], now: float) -> list[mio.MAVLinkMessage]:
        """With signing: the validly signed, fresh messages; the others are counted and said (rate-limited)."""
        ok = [m for m in msgs if self.codec.signature_state(m) == "signed"]
        if len(ok) < len(msgs):
            self.counters["sim_unsigned_refused"] += len(msgs) - len(ok)
            self.events.emit(now, "Refused unsigned or wrongly signed traffic on the sim link", Severity.WARNING,
                             key="sim_unsigned", min_interval=5.0)
        return ok

    def _state(self, m: mio.MAVLinkMessage, t_us: int | None,
               now: float) -> VehicleState | RejectedState | None:
        """Validate an ATTITUDE (or HIL_STATE_QUATERNION) into a VehicleState; a RejectedState when refused
        with a known time stamp, None when not even that can be read."""
        try:
            if m.get_type() == "ATTITUDE":
                ang = (float(m.roll), float(m.pitch), float(m.yaw))
                if t_us is None:
                    t_us = int(m.time_boot_ms) * 1000
            else:
                q = [float(v) for v in m.attitude_quaternion]
                n = math.sqrt(sum(v * v for v in q)) if all(map(math.isfinite, q)) else math.nan
                if not abs(n - 1.0) <= self.quat_tolerance:
                    self.counters["state_rejected"] += 1
                    return None if t_us is None else RejectedState(int(t_us), now)
                ang = quat_to_euler_scalar(q[0] / n, q[1] / n, q[2] / n, q[3] / n)
            rates = (float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed))
        except (AttributeError, TypeError, ValueError):
            self.counters["state_rejected"] += 1
            return None
        return self._validated(ang, rates, int(t_us), now)

    def _validated(self, ang: tuple[float, float, float], rates: tuple[float, float, float], t_us: int,
                   now: float) -> VehicleState | RejectedState:
        """A VehicleState when angles (rad) and rates (rad/s) are finite and in range; else a RejectedState
        stamped t_us (µs), counted."""
        lim_a, lim_r = _ANGLE_LIMIT, self.max_rate
        a0, a1, a2 = ang
        r0, r1, r2 = rates
        # NaN fails every comparison, ±inf the bound: finite and in range in one test per value
        if not (-lim_a <= a0 <= lim_a and -lim_a <= a1 <= lim_a and -lim_a <= a2 <= lim_a
                and -lim_r <= r0 <= lim_r and -lim_r <= r1 <= lim_r and -lim_r <= r2 <= lim_r):
            self.counters["state_rejected"] += 1
            self.events.emit(now, "Vehicle state rejected (non-finite or out of range)", Severity.WARNING,
                             key="state_rejected", min_interval=2.0)
            return RejectedState(int(t_us), now)
        return VehicleState(t_us * 1e-6, ang, rates, now, int(t_us))

    # -- out -----------------------------------------------------------------------------------------------

    def _send(self, now: float, pkt: bytes) -> None:
        link = self.link
        if link is None:  # not opened (a stop before open()): nobody to tell
            return
        if link.remote is not None:
            link.send_remote(pkt, now)
        elif self._peer is not None:  # a listening link answers the vehicle it latched, nobody else
            link.send(pkt, now, self._peer)
        if self.tap is not None:
            self.tap(pkt)

    def send_controls(self, now: float, t_us: int, controls: tuple[float, ...], armed: bool) -> None:
        """HIL_ACTUATOR_CONTROLS answering the state stamped t_us (µs): controls[i] = Ω/Ω_max of rotor i+1 in the
        airframe's output order (at most 16; the rest 0)."""
        mode = _ARMED if armed else 0
        pad = _ZERO16[len(controls):]
        if self.signed:
            self._send(now, self.codec.encode("hil_actuator_controls", t_us, [*controls, *pad], mode, self._flags))
        else:
            self._send(now, self._pack_controls(t_us, self._flags, *controls, *pad, mode))

    def send_heartbeat(self, now: float, args: tuple) -> None:
        """Our HEARTBEAT to the vehicle (the SITL learns its client from it): (type, autopilot, base_mode,
        custom_mode, system_status) as for MavCodec.encode("heartbeat", ...)."""
        typ, autopilot, base, custom, status = args
        if self.signed:
            self._send(now, self.codec.encode("heartbeat", typ, autopilot, base, custom, status))
        else:
            self._send(now, self._pack_heartbeat(custom, typ, autopilot, base, status, 3))
