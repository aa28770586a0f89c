"""A minimal lockstep client of the SITL (tests, benchmarks, scripts): no pymavlink import,
everything through attctl.mavlink.codec.

It speaks the sim link of sitl/server.py: HEARTBEAT to become the SITL's client,
one state datagram (ATTITUDE + HIL_STATE_QUATERNION) per sim step in, one
HIL_ACTUATOR_CONTROLS (controls[0..3] = Ω_i/Ω_max, the armed flag in `mode`, the
lockstep flag in `flags`) per state out. With a signing `key` (the SITL's `signing.key_file`)
everything it sends is signed and only validly signed states are taken (others are counted in
`refused`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

from attctl.mavlink.codec import MAV, FastDecoder, FastEncoder, MavCodec
from attctl.mavlink.signing import SigningState
from attctl.mavlink.udp import UdpLink

_ARMED = MAV.MAV_MODE_FLAG_SAFETY_ARMED
_LOCKSTEP = MAV.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP

@dataclass(frozen=True)
class SimState:
    """One state datagram: sim time (µs, and ATTITUDE's ms), Euler angles (rad), body rates
    (rad/s) as sent in ATTITUDE, and HIL_STATE_QUATERNION's quaternion and rates."""

    t_us: int
    time_boot_ms: int
    attitude: tuple[float, float, float]
    rates: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    hsq_rates: tuple[float, float, float]


class SimClient:
    """Talks to a SITL on 127.0.0.1:`port`: heartbeat, receive states, send actuator controls.

    `fast=True` parses the state datagram with the pre-built decoders (the
    benchmark; unsigned only); `fast=False` decodes with MavCodec (pymavlink underneath).
    `key` (32 bytes) signs what we send (link id `link_id`) and refuses unsigned or wrongly
    signed states; `local_port` is the UDP port we send from (0: OS-chosen; `local_address`).
    """

    def __init__(self, port: int, host: str = "127.0.0.1", sysid: int = 255, compid: int = 190,
                 fast: bool = False, key: bytes | None = None, link_id: int = 1, local_port: int = 0) -> None:
        self.link = UdpLink(f"udpout:{host}:{port}", local_port=local_port, name="sim-client")
        self.sock = self.link.sock
        self.remote = (host, port)
        self.signing = SigningState(key) if key is not None else None
        self.codec = MavCodec(sysid, compid, signing=self.signing, link_id=link_id)
        self.enc = FastEncoder(sysid, compid)
        self._pack_act = self.enc.packer("hil_actuator_controls")
        self._pack_hb = self.enc.packer("heartbeat")
        self._att = FastDecoder("attitude")
        self._hsq = FastDecoder("hil_state_quaternion")
        self.fast = fast
        self._timeout: float | None = None
        self.heartbeats = 0
        self.other = 0
        self.refused = 0

    @property
    def local_address(self) -> tuple:
        """(host, port) we send from: the address the SITL sees."""
        return tuple(self.link.local_address)

    def send_raw(self, data: bytes) -> None:
        """Send one datagram to the SITL as is."""
        self.sock.sendto(data, self.remote)

    def heartbeat(self) -> None:
        """A GCS HEARTBEAT: makes us the SITL's client when it has none (in lockstep it answers with the
        current state)."""
        if self.signing is not None:
            self.send_raw(self.codec.encode("heartbeat", MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        else:
            self.send_raw(self._pack_hb(0, MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 3))

    def send_controls(self, t_us: int, controls: Sequence[float], armed: bool = True,
                      lockstep: bool = True) -> None:
        """HIL_ACTUATOR_CONTROLS answering the state of sim time `t_us` (µs); `controls` are
        Ω_i/Ω_max ∈ [0, 1] for rotors 1–4 (padded with 0 to 16)."""
        c = [float(v) for v in list(controls)[:16]]
        c += [0.0] * (16 - len(c))
        flags, mode = _LOCKSTEP if lockstep else 0, _ARMED if armed else 0
        if self.signing is not None:
            self.send_raw(self.codec.encode("hil_actuator_controls", int(t_us), c, mode, flags))
        else:
            self.send_raw(self._pack_act(int(t_us), flags, *c, mode))

    def _parse(self, data: bytes) -> SimState | None:
        if self.fast and self.signing is None and len(data) > 12 and data[0] == 0xFD:
            n1 = data[1] + 12
            a, h = self._att.parse(data[:n1]), self._hsq.parse(data[n1:])
            if a is not None and h is not None:
                av, hv = a[2], h[2]
                return SimState(hv[0], av[0], (av[1], av[2], av[3]), (av[4], av[5], av[6]),
                                (hv[1], hv[2], hv[3], hv[4]), (hv[5], hv[6], hv[7]))
        att = hsq = None
        for m in self.codec.decode(data):
            if self.signing is not None and self.codec.signature_state(m) != "signed":
                self.refused += 1
                continue
            typ = m.get_type()
            if typ == "ATTITUDE":
                att = m
            elif typ == "HIL_STATE_QUATERNION":
                hsq = m
            elif typ == "HEARTBEAT":
                self.heartbeats += 1
            else:
                self.other += 1
        if att is None or hsq is None:
            return None
        return SimState(int(hsq.time_usec), int(att.time_boot_ms), (att.roll, att.pitch, att.yaw),
                        (att.rollspeed, att.pitchspeed, att.yawspeed), tuple(hsq.attitude_quaternion),
                        (hsq.rollspeed, hsq.pitchspeed, hsq.yawspeed))

    def recv_state(self, timeout: float = 2.0) -> SimState | None:
        """The next state datagram within about `timeout` s (heartbeats are counted and skipped)."""
        deadline = time.monotonic() + timeout
        if self._timeout != timeout:
            self.sock.settimeout(timeout)
            self._timeout = timeout
        while True:
            try:
                data, _ = self.sock.recvfrom(4096)
            except (TimeoutError, BlockingIOError):
                return None
            except OSError:
                data = b""
            st = self._parse(data) if data else None
            if st is not None:
                return st
            if time.monotonic() > deadline:
                return None

    def close(self) -> None:
        """Close the socket."""
        self.link.close()
