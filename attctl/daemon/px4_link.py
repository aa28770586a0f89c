"""The sim link over PX4's simulator interface (`links.sim: tcp:HOST:PORT`): Gazebo, jMAVSim, RotorPy's
PX4Multirotor and `attctl sitl --set sim.protocol=px4` speak it.

As PX4's simulator_mavlink does, the daemon CONNECTS to the simulator (TCP, port 4560 by default), retrying
until it accepts (attctl.mavlink.tcp.TcpClient); unlike PX4 it also comes back when the simulator goes away:
the daemon keeps running, its state-loss failsafe (`safety.lockstep_state_timeout`) idles the rotors while
no state comes, and a log line / STATUSTEXT says "connected" and "went away". On every connection it first
sends a HEARTBEAT (a simulator such as RotorPy waits for one before it starts) and asks for
HIL_STATE_QUATERNION every 5 ms (MAV_CMD_SET_MESSAGE_INTERVAL, as PX4 does).

In: the simulator's `HIL_SENSOR` (IMU, body FRD: xgyro/ygyro/zgyro rad/s; time_usec µs, the sim clock) and
`HIL_STATE_QUATERNION` (ground truth: attitude_quaternion [w, x, y, z] of body FRD in NED, body rates).
One vehicle state per HIL_SENSOR of IMU 0 (PX4 locksteps on IMU 0 as well): stamped with its time_usec,
the attitude of the newest HIL_STATE_QUATERNION (the one sent with it when the simulator sends both
together, in either order; one step older when it sends the quaternion later in a separate write —
counted as `sim_attitude_stale`), the body rates from the HIL_SENSOR gyro (`links.sim_rates: sensor`, the
default) or from HIL_STATE_QUATERNION (`state`). A HIL_SENSOR before any HIL_STATE_QUATERNION has no
attitude: it comes out as a RejectedState (answered idle, as every refused state is). The sensor's time
steps are the control period (attctl.daemon.tick: a step ≤ 0 or > 100 ms is refused). Each state carries the
HIL_SENSOR's IMU (`imu_sample`: gyro, accelerometer, magnetometer in body FRD, SI, with its µs stamp) for the
tick's attitude estimator (`estimator.kind: ahrs`, attctl.control.estimator); the attitude above stays the truth.

Out: `HIL_ACTUATOR_CONTROLS` exactly as on the UDP link (controls[i] = Ω_i/Ω_max in the airframe's output
order, LOCKSTEP flag, time_usec = the HIL_SENSOR's) and our HEARTBEAT. The TCP link is not signed (PX4's
simulator interface has no signing).

Framing: attctl.mavlink.tcp.FrameSplitter; the two hot messages are parsed by pre-built decoders, anything
else by pymavlink (attctl.mavlink.codec).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from attctl.control.events import EventSink, Severity
from attctl.control.vehicle import ImuSample, RejectedState, VehicleState
from attctl.core.angles import quat_to_euler_scalar
from attctl.daemon.sim_link import SimLink
from attctl.mavlink import codec as mio
from attctl.mavlink.signing import SigningState
from attctl.mavlink.tcp import FrameSplitter, TcpClient, TcpEndpoint, parse_sim_endpoint

MAV = mio.MAV
_GYRO = 0b111000  # HIL_SENSOR.fields_updated: xgyro, ygyro, zgyro
_ACCEL = 0b111  # xacc, yacc, zacc
_MAG = 0b111000000  # xmag, ymag, zmag
_HSQ_INTERVAL_US = 5000.0  # PX4's request_hil_state_quaternion()


class _Stable:
    """What the daemon's loop polls: the TcpClient's epoll descriptor (the same across reconnects)."""

    def __init__(self, client: TcpClient) -> None:
        self._client = client

    def fileno(self) -> int:
        return self._client.fileno()


class Px4SimLink(SimLink):
    """The sim link over TCP (module docstring); the same interface as SimLink, plus `maintain(now)`."""

    def __init__(self, host: str, port: int, sysid: int, compid: int, lockstep: bool, quat_tolerance: float,
                 max_rate: float, events: EventSink, tap: Callable[[bytes], None] | None = None,
                 rates: str = "sensor", retry: float = 0.1) -> None:
        super().__init__(f"tcp:{host}:{port}", sysid, compid, lockstep, quat_tolerance, max_rate, events, tap)
        self.host, self.port = host, port
        self.rates_from_sensor = rates == "sensor"
        self.retry = retry
        self.client: TcpClient | None = None
        self._stable: _Stable | None = None
        self._sensor = mio.FastDecoder("hil_sensor")
        self._hsq = mio.FastDecoder("hil_state_quaternion")
        self._ids = {self._sensor.msgid: "s", self._hsq.msgid: "q"}
        self._pack_command = mio.FastEncoder(sysid, compid).packer("command_long")
        self._splitter: FrameSplitter | None = None
        self._announced = False
        self._quat: tuple | None = None  # newest HIL_STATE_QUATERNION: (time_usec, q, rates)
        self._hb_args: tuple | None = None
        self.connected = False

    # -- the connection ----------------------------------------------------------------------------------

    def open(self) -> None:
        """Resolve the simulator's address (LinkError when it cannot be) and start connecting."""
        self.client = TcpClient(self.host, self.port, self.retry)
        self._stable = _Stable(self.client)
        self._splitter = FrameSplitter()

    @property
    def sock(self):  # type: ignore[override]
        """What the loop polls (readable: data, a connection made or failed)."""
        assert self._stable is not None
        return self._stable

    @property
    def local_port(self) -> int:
        return 0 if self.client is None else self.client.local_port

    def close(self) -> None:
        if self.client is not None:
            self.client.close()

    def maintain(self, now: float) -> None:
        """Housekeeping: the next connection attempt when one is due, a connect that completed."""
        self._progress(now)

    def _progress(self, now: float) -> None:
        c = self.client
        if c is None:
            return
        if not self._announced:
            self._announced = True
            self.events.emit(now, f"Sim link: connecting to the simulator at tcp {self.host}:{self.port} (PX4 "
                                  "simulator interface), retrying until it accepts", Severity.INFO)
        if self.connected and c.state != "connected":
            self._on_lost(now)
        ev = c.progress(now)
        if ev == "connected":
            self._on_connect(now)
        elif ev == "failed":
            self.counters["sim_connect_failed"] += 1

    def _on_connect(self, now: float) -> None:
        self.connected = True
        self._splitter = FrameSplitter()
        self._quat = None
        self.counters["sim_connects"] += 1
        self.events.emit(now, f"Sim link: connected to the simulator at tcp {self.host}:{self.port}",
                         Severity.NOTICE)
        if self._hb_args is not None:  # a simulator may wait for our HEARTBEAT before its first step
            self.send_heartbeat(now, self._hb_args)
        self._send(now, self._pack_command(float(self._hsq.msgid), _HSQ_INTERVAL_US, 0.0, 0.0, 0.0, 0.0, 0.0,
                                           MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0))

    def _on_lost(self, now: float) -> None:
        assert self.client is not None
        self.connected = False
        self.counters["sim_disconnects"] += 1
        self.events.emit(now, f"Sim link: the simulator went away ({self.client.last_error}); reconnecting",
                         Severity.WARNING)

    # -- in ------------------------------------------------------------------------------------------------

    def poll(self, now: float, state_timeout: float,
             max_datagrams: int = 64) -> list[VehicleState | RejectedState]:
        """States received since the last call, one per HIL_SENSOR of IMU 0 (module docstring)."""
        c = self.client
        if c is None:
            return []
        if c.state != "connected":
            self._progress(now)
            if c.state != "connected":
                return []
        out: list[VehicleState | RejectedState] = []
        for _ in range(max_datagrams):
            data = c.recv()
            if not data:
                break
            self._frames(self._splitter.feed(data), now, out)  # type: ignore[union-attr]
        if c.state != "connected" and self.connected:
            self._on_lost(now)
        return out

    def _decode(self, f: bytes) -> tuple[str, tuple] | None:  # type: ignore[override]
        """One frame → ("s", HIL_SENSOR values in wire order) / ("q", HIL_STATE_QUATERNION values: time_usec, q,
        rates); ("", ()) for another valid message; None for a frame no decoder accepts (bad CRC...)."""
        kind = self._ids.get(f[7] | f[8] << 8 | f[9] << 16) if len(f) >= 12 and f[0] == 0xFD else None
        if kind is not None:
            r = (self._sensor if kind == "s" else self._hsq).parse(f)
            if r is not None:
                return kind, r[2]
        msgs = self.codec.decode(f)
        if not msgs:
            return None
        m = msgs[0]
        mt = m.get_type()
        if mt == "HIL_SENSOR":
            return "s", (m.time_usec, m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro, m.xmag, m.ymag, m.zmag,
                         0, 0, 0, 0, m.fields_updated, getattr(m, "id", 0))
        if mt == "HIL_STATE_QUATERNION":
            return "q", (m.time_usec, *m.attitude_quaternion, m.rollspeed, m.pitchspeed, m.yawspeed)
        if mt != "HEARTBEAT":
            self.counters["sim_ignored"] += 1
        return "", ()

    def _frames(self, frames: list[bytes], now: float, out: list) -> None:
        """Decode `frames` in order: a HIL_SENSOR becomes a state once the HIL_STATE_QUATERNION that follows it
        in the same read (if any) is known."""
        pending = None
        i = 0
        while i < len(frames):
            f = frames[i]
            i += 1
            d = self._decode(f)
            if d is None:
                self.counters["sim_malformed"] += 1
                frames[i:] = self._splitter.resync(f, frames[i:])  # type: ignore[union-attr]
                continue
            kind, vals = d
            if not kind:
                continue
            if self.tap is not None:
                self.tap(f)
            if kind == "q":
                self._quat = (int(vals[0]), (vals[1], vals[2], vals[3], vals[4]), (vals[5], vals[6], vals[7]))
                if pending is not None:
                    out.append(self._state(pending, now))
                    pending = None
            elif vals[15] != 0:  # another IMU: PX4 steps on IMU 0 only
                self.counters["sim_other_imu"] += 1
            else:
                if pending is not None:
                    out.append(self._state(pending, now))
                pending = vals
        if pending is not None:
            out.append(self._state(pending, now))

    def _state(self, s: tuple, now: float) -> VehicleState | RejectedState:  # type: ignore[override]
        """The state of HIL_SENSOR values `s` (wire order) with the newest HIL_STATE_QUATERNION."""
        self.counters["hil_sensor"] += 1
        t_us = int(s[0])
        q = self._quat
        if q is None:
            self.counters["state_rejected"] += 1
            self.events.emit(now, "HIL_SENSOR without a HIL_STATE_QUATERNION yet: no attitude (answered idle)",
                             Severity.WARNING, key="sim_no_attitude", min_interval=2.0)
            return RejectedState(t_us, now)
        if q[0] != t_us:
            self.counters["sim_attitude_stale"] += 1
        w, x, y, z = (float(v) for v in q[1])
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if not abs(n - 1.0) <= self.quat_tolerance:  # NaN fails
            self.counters["state_rejected"] += 1
            self.events.emit(now, "Vehicle state rejected (HIL_STATE_QUATERNION not a unit quaternion)",
                             Severity.WARNING, key="state_rejected", min_interval=2.0)
            return RejectedState(t_us, now)
        ang = quat_to_euler_scalar(w / n, x / n, y / n, z / n)
        if self.rates_from_sensor:
            if not int(s[14]) & _GYRO:
                self.counters["state_rejected"] += 1
                self.events.emit(now, "HIL_SENSOR without gyro data (fields_updated) while links.sim_rates is "
                                      "sensor: answered idle", Severity.WARNING, key="sim_no_gyro", min_interval=2.0)
                return RejectedState(t_us, now)
            rates = (float(s[4]), float(s[5]), float(s[6]))
        else:
            rates = tuple(float(v) for v in q[2])  # type: ignore[assignment]
        st = self._validated(ang, rates, t_us, now)  # type: ignore[arg-type]
        if isinstance(st, VehicleState):
            st.imu = imu_sample(s)
        return st

    # -- out -----------------------------------------------------------------------------------------------

    def _send(self, now: float, pkt: bytes) -> None:
        c = self.client
        if c is None or not c.send(pkt):
            return
        if self.tap is not None:
            self.tap(pkt)

    def send_heartbeat(self, now: float, args: tuple) -> None:
        """Our HEARTBEAT to the simulator (kept, so that a new connection gets one at once)."""
        self._hb_args = args
        typ, autopilot, base, custom, status = args
        self._send(now, self._pack_heartbeat(custom, typ, autopilot, base, status, 3))


def imu_sample(s: tuple) -> ImuSample | None:
    """The IMU of HIL_SENSOR values `s` (wire order; body FRD, SI: accel m/s², gyro rad/s, mag gauss) for the
    attitude estimator: None without a finite gyro and accelerometer (fields_updated); mag None when it is not in
    the message or not finite."""
    upd = int(s[14])
    if upd & (_GYRO | _ACCEL) != _GYRO | _ACCEL:
        return None
    gyro, accel = (float(s[4]), float(s[5]), float(s[6])), (float(s[1]), float(s[2]), float(s[3]))
    if not all(map(math.isfinite, (*gyro, *accel))):
        return None
    mag = (float(s[7]), float(s[8]), float(s[9])) if upd & _MAG == _MAG else None
    if mag is not None and not (all(map(math.isfinite, mag)) and any(mag)):
        mag = None
    return ImuSample(int(s[0]), gyro, accel, mag)  # type: ignore[arg-type]


def make_sim_link(endpoint: str, sysid: int, compid: int, lockstep: bool, quat_tolerance: float, max_rate: float,
                  events: EventSink, tap: Callable[[bytes], None] | None, signing: SigningState | None,
                  link_id: int, rates: str = "sensor") -> SimLink:
    """The sim link `links.sim` names: `tcp:HOST[:PORT]` → Px4SimLink (unsigned: PX4's simulator interface has
    none), the UDP forms → SimLink (signed with `signing` when given)."""
    ep = parse_sim_endpoint(endpoint)
    if isinstance(ep, TcpEndpoint):
        return Px4SimLink(ep.host, ep.port, sysid, compid, lockstep, quat_tolerance, max_rate, events, tap, rates)
    return SimLink(endpoint, sysid, compid, lockstep, quat_tolerance, max_rate, events, tap, signing, link_id)


def is_tcp(endpoint: str) -> bool:
    """True for a `tcp:` sim link (PX4's simulator interface: the tick follows the simulator's step)."""
    return endpoint.strip().startswith("tcp:")
