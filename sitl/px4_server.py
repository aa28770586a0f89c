"""The SITL over PX4's simulator interface (`sim.protocol: px4`): the simulator side of PX4's
simulator_mavlink, as Gazebo, jMAVSim and RotorPy's PX4Multirotor are.

- We LISTEN on TCP `sim.host:sim.port` (4560; 0 = any free port, reported on the ready line as for UDP); the
  controller connects (`attctl run --set links.sim=tcp:127.0.0.1:PORT`, or PX4 itself). One client at a time:
  the connection served until it closes or errors — then the next waiting connection is served (a new
  connection replaces a dead one); a connection waiting while the served one has been silent for
  `sim.client_timeout` replaces it too. Unsigned (PX4's simulator interface has no signing); the UDP
  protocol's packet-loss faults do not apply to a TCP stream.
- Per lockstep step (sim time t, µs exact): one write holding `HIL_STATE_QUATERNION` (the observation of
  sitl.vehicle.Vehicle: attitude_quaternion [w, x, y, z] of body FRD in NED, the body rates — in FRD, or
  FLU with `sim.state_rates_frame: flu` as RotorPy sends them —, xacc/yacc/zacc the specific force in mG)
  then `HIL_SENSOR` (time_usec = t; xgyro/ygyro/zgyro the observed body rates in FRD, rad/s: the
  `faults.noise` rate noise and bias are on them; xacc/yacc/zacc the specific force in body FRD, m/s²;
  xmag/ymag/zmag an Earth field rotated into the body, gauss (white noise `faults.noise.accel_std` m/s² and
  `mag_std` gauss on these two, seeded by `faults.seed`); a standard-atmosphere baro; fields_updated
  accel | gyro | mag | baro; id 0), both in the order RotorPy sends them. Then we wait for the
  HIL_ACTUATOR_CONTROLS with time_usec == t (others: stale, counted), apply it, integrate one `sim.dt` and
  send the next step. No resend: TCP does not lose the state, and a controller that connects is sent the
  current step at once. Paced to `sim.speed` × wall as the UDP server is.
- HEARTBEAT at `sim.heartbeat_hz` wall to the client.

The specific force of the attitude-only plant (the vehicle's centre of mass does not move): the
accelerometer measures f = a − g with a = 0, i.e. in NED f_n = −g·e_z (g = 9.80665 m/s², e_z = down), and in
the body f_b = Rᵀ f_n = −g·Rᵀe_z, R the body-FRD-to-NED rotation of the attitude quaternion: level,
f_b = (0, 0, −g); pitched up by θ, f_b = (g·sin θ, 0, −g·cos θ) — what PX4 expects of a vehicle at rest.
"""

from __future__ import annotations

import json
import select
import socket
import sys
import time
from typing import TextIO

import numpy as np

from attctl.config.schema import ConfigError
from attctl.mavlink.codec import MAV, FastDecoder, FastEncoder, MavCodec, vehicle_type
from attctl.mavlink.tcp import FrameSplitter, TcpServer
from sitl.config import SitlConfig
from sitl.counters import SitlCounters
from sitl.housekeeping import Housekeeping, PlantRun
from sitl.server import _Pace
from sitl.truth import TruthOutput
from sitl.vehicle import Vehicle
from sitl.wire import ARMED_FLAG, sanitise

G = 9.80665  # m/s², the standard gravity PX4 uses (CONSTANTS_ONE_G)
#: The Earth's field in NED, gauss (about 50° N: 0.21 north, 0.42 down).
MAG_NED = (0.21, 0.0, 0.42)
#: HIL_SENSOR.fields_updated: accel (7) | gyro (56) | mag (448) | abs_pressure, pressure_alt, temperature (6656).
FIELDS = 7 | 56 | 448 | 6656
SEA_LEVEL_HPA = 1013.25


def body_from_ned(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """Rᵀv: the NED vector v in body FRD, R the body-to-NED rotation of the unit quaternion q = (w, x, y, z)."""
    w, x, y, z = q
    vx, vy, vz = v
    # Rᵀ rows are R's columns
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
            2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
            2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


def specific_force(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """The accelerometer of a vehicle at rest with attitude q: −g·Rᵀe_z in body FRD, m/s² (module docstring)."""
    return body_from_ned(q, (0.0, 0.0, -G))


class Px4SitlServer:
    """The vehicle served over PX4's simulator interface (module docstring); `run()` as SitlServer.run."""

    def __init__(self, cfg: SitlConfig, log: TextIO | None = None) -> None:
        if cfg.signing.key_file:
            raise ConfigError("signing.key_file: PX4's simulator interface (sim.protocol: px4) is not signed")
        self.cfg = cfg
        self.log = log if log is not None else sys.stderr
        self.counters = SitlCounters()
        self.vehicle = Vehicle(cfg)
        self.truth = TruthOutput(cfg)
        try:
            self.server = TcpServer(cfg.sim.host, cfg.sim.port)
        except OSError:
            self.truth.close()
            raise
        self.port = self.server.port
        enc = FastEncoder(cfg.sim.sysid, cfg.sim.compid)
        self._pack_sensor = enc.packer("hil_sensor")
        self._pack_hsq = enc.packer("hil_state_quaternion")
        self._pack_hb = enc.packer("heartbeat")
        self._act = FastDecoder("hil_actuator_controls")
        self.codec = MavCodec(cfg.sim.sysid, cfg.sim.compid)
        self.mav_type = vehicle_type(self.vehicle.n)
        self.flu = cfg.sim.state_rates_frame == "flu"
        self.accel_flu = cfg.sim.accel_frame == "flu"
        noise = cfg.faults.noise
        self._imu_std = (noise.accel_std, noise.mag_std)
        self._imu_rng = np.random.default_rng([cfg.faults.seed, 1])  # its own stream: the plant's noise unchanged
        self.conn: socket.socket | None = None
        self.peer: tuple | None = None
        self.splitter = FrameSplitter()
        self.client_seen = 0.0
        self.stop = False
        self.exit_code = 0
        self.truth.start_telemetry(lambda m: (self.log.write(f"sitl: {m}\n"), self.log.flush()))
        self.house = Housekeeping(cfg, self._beat, self.status)
        self.plant_run = PlantRun(cfg, self.vehicle, self.truth, self.counters)

    # -- messages ------------------------------------------------------------------------------------------
    def state(self) -> bytes:
        """HIL_STATE_QUATERNION + HIL_SENSOR for the current sim time (module docstring)."""
        veh = self.vehicle
        t_us = veh.t_us
        o = veh.observe()
        q = (o[6], o[7], o[8], o[9])
        p, qr, r = o[3], o[4], o[5]
        fx, fy, fz = specific_force(q)
        mx, my, mz = body_from_ned(q, MAG_NED)
        ax, ay, az = fx, fy, fz
        a_s, m_s = self._imu_std
        if a_s > 0.0 or m_s > 0.0:  # faults.noise.accel_std / mag_std: on HIL_SENSOR only
            n = self._imu_rng.standard_normal(6).tolist()
            ax, ay, az = fx + a_s * n[0], fy + a_s * n[1], fz + a_s * n[2]
            mx, my, mz = mx + m_s * n[3], my + m_s * n[4], mz + m_s * n[5]
        if self.accel_flu:  # sim.accel_frame: flu, a frame bug on purpose
            ay, az = -ay, -az
        sp, sq, sr = (p, -qr, -r) if self.flu else (p, qr, r)
        mg = 1000.0 / G
        hsq = self._pack_hsq(t_us, *q, sp, sq, sr, 0, 0, 0, 0, 0, 0, 0, 0,
                             _i16(fx * mg), _i16(fy * mg), _i16(fz * mg))
        sensor = self._pack_sensor(t_us, ax, ay, az, p, qr, r, mx, my, mz, SEA_LEVEL_HPA, 0.0, 0.0, 20.0, FIELDS, 0)
        return hsq + sensor

    def heartbeat(self) -> bytes:
        base = MAV.MAV_MODE_FLAG_HIL_ENABLED | (ARMED_FLAG if self.vehicle.armed else 0)
        return self._pack_hb(0, self.mav_type, MAV.MAV_AUTOPILOT_GENERIC, base, MAV.MAV_STATE_ACTIVE, 3)

    def _actuators(self, data: bytes) -> list[tuple[int, tuple, int]]:
        """The HIL_ACTUATOR_CONTROLS in `data` (bytes of the stream): (time_usec, controls, mode) each."""
        out = []
        frames = self.splitter.feed(data)
        i = 0
        while i < len(frames):
            f = frames[i]
            i += 1
            r = self._act.parse(f)
            if r is not None:
                v = r[2]
                self.counters.actuator_in += 1
                out.append((v[0], v[2:18], v[18]))
                continue
            msgs = self.codec.decode(f)
            if not msgs:
                self.counters.malformed += 1
                frames[i:] = self.splitter.resync(f, frames[i:])
                continue
            m = msgs[0]
            typ = m.get_type()
            if typ == "HIL_ACTUATOR_CONTROLS":
                self.counters.actuator_in += 1
                out.append((int(m.time_usec), tuple(m.controls), int(m.mode)))
            elif typ == "HEARTBEAT":
                self.counters.heartbeats_in += 1
            elif typ != "COMMAND_LONG":  # PX4 asks for HIL_STATE_QUATERNION's rate: sent every step anyway
                self.counters.wrong_type += 1
        return out

    # -- the client ----------------------------------------------------------------------------------------
    def _send(self, data: bytes) -> bool:
        conn = self.conn
        if conn is None:
            return False
        try:
            conn.sendall(data)
        except OSError as exc:
            self._drop(f"send failed: {exc.strerror or type(exc).__name__}")
            return False
        return True

    def _drop(self, why: str) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None
            self.counters.client_gone += 1
            self.log.write(f"sitl: client {self.peer[0]}:{self.peer[1]} gone ({why})\n")  # type: ignore[index]
            self.log.flush()

    def _take(self, now: float) -> bool:
        """Serve a waiting connection (replacing a served one); True when one was taken."""
        got = self.server.accept()
        if got is None:
            return False
        if self.conn is not None:
            self._drop(f"silent for {now - self.client_seen:.1f} s, a new connection waits")
        conn, addr = got
        conn.setblocking(True)
        conn.settimeout(5.0)  # a send to a client that stops reading fails instead of blocking for ever
        self.conn, self.peer, self.client_seen = conn, addr, now
        self.splitter = FrameSplitter()
        self.counters.clients += 1
        self.log.write(f"sitl: client {addr[0]}:{addr[1]} (tcp)\n")
        self.log.flush()
        self._send(self.heartbeat())
        if self._send(self.state()):  # it waits for the step we are at
            self.counters.states_sent += 1
        return True

    # -- housekeeping ----------------------------------------------------------------------------------------
    def status(self, prefix: str = "sitl: status") -> None:
        self.counters.state_clamped = self.vehicle.state_clamped
        self.log.write(f"{prefix} t={self.vehicle.t:.3f}s {self.counters.line()}\n")
        self.log.flush()

    def _beat(self) -> None:
        if self.conn is not None:
            self._send(self.heartbeat())

    def _housekeeping(self, now: float) -> float:
        return self.house.run(now)

    # -- the loop --------------------------------------------------------------------------------------------
    def run(self) -> int:
        cfg = self.cfg.sim
        self.log.write(f"sitl: listening on tcp {cfg.host}:{self.port} (PX4 simulator interface, {cfg.mode}, dt "
                       f"{cfg.dt:g} s, speed {cfg.speed}, model {self.cfg.plant.model}, initial "
                       f"{self.cfg.initial.preset}; serving one connection at a time)\n")
        tel = self.truth.telemetry
        zenoh_listen = tel.endpoints["listen"] if tel is not None else []
        self.log.write("sitl: ready " + json.dumps({"host": cfg.host, "port": self.port, "sysid": cfg.sysid,
                                                    "mode": cfg.mode, "protocol": "px4", "zenoh_listen": zenoh_listen,
                                                    "signing": False}) + "\n")
        self.log.flush()
        self.house.start(time.monotonic())
        try:
            self._lockstep()
        finally:
            self.truth.close()
            self.status("sitl: exit")
            if self.conn is not None:
                self.conn.close()
            self.server.close()
        return self.exit_code

    def _step(self) -> None:
        if self.plant_run.step():
            self.stop = True

    def _on_data(self, data: bytes, pace: _Pace, now: float) -> None:
        veh = self.vehicle
        self.client_seen = now
        for t_us, controls, mode in self._actuators(data):
            if t_us != veh.t_us:
                self.counters.stale_actuator += 1
                continue
            veh.set_command(sanitise(controls, self.counters, veh.n), bool(mode & ARMED_FLAG))
            self._step()
            state = self.state()
            pace.wait(veh.k, self.counters)
            if self.stop or not self._send(state):
                break
            self.counters.states_sent += 1

    def _wait(self, poll: select.poll, spin: float, timeout: float) -> list[tuple[int, int]]:
        """Events within `timeout` s: busy-poll up to `spin` s first (as the UDP server: no wake-up cost)."""
        if spin > 0.0:
            end = time.monotonic() + spin
            while True:
                ev = poll.poll(0)
                if ev or time.monotonic() >= end:
                    break
                time.sleep(0)
            if ev:
                return ev
        return poll.poll(timeout * 1000.0)

    def _lockstep(self) -> None:
        cfg = self.cfg.sim
        pace = _Pace(cfg.speed_factor, cfg.dt, self.vehicle.k)
        spin_max = cfg.spin_us * 1e-6
        spin_hit = True
        tick = min(0.05, self.house.hb_period / 2.0)
        listen_fd = self.server.sock.fileno()
        next_house = self._housekeeping(time.monotonic())
        poll = select.poll()
        polled = -2  # the fd polled: the served connection's, or the listening socket's (-1) while none is
        while not self.stop:
            now = time.monotonic()
            if now >= next_house or self.house.counters_wanted:
                next_house = self._housekeeping(now)
            if self.conn is not None and now - self.client_seen > cfg.client_timeout and self._take(now):
                pace.restart(now, self.vehicle.k)  # the served one went silent and a new connection waited
            want = -1 if self.conn is None else self.conn.fileno()
            if want != polled:
                if polled != -2:
                    poll.unregister(listen_fd if polled == -1 else polled)
                poll.register(listen_fd if want == -1 else want, select.POLLIN)
                polled = want
            spin = (spin_max if spin_hit else min(spin_max, 50e-6)) if want >= 0 else 0.0
            ev = self._wait(poll, spin, tick)
            spin_hit = bool(ev)
            now = time.monotonic()
            if not ev:
                continue
            if want == -1:
                if self._take(now):
                    pace.restart(now, self.vehicle.k)
                continue
            conn = self.conn
            assert conn is not None
            try:
                data = conn.recv(65536)
            except OSError as exc:
                self._drop(exc.strerror or type(exc).__name__)
                continue
            if not data:
                self._drop("connection closed")
                continue
            self._on_data(data, pace, now)


def _i16(v: float) -> int:
    """A value for an int16 field (mG, ...): rounded, clipped."""
    return max(-32768, min(32767, int(round(v))))
