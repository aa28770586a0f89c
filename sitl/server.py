"""The SITL plant emulator: the quadrotor attitude plant served over MAVLink 2 / UDP.

`attctl sitl [-c FILE] [--set KEY=VALUE]...` and `python -m sitl` run `main()`.

Protocol (DESIGN.md, "Links and messages"):
- We bind UDP `sim.host:sim.port` (127.0.0.1:4560). Our *client* is the address of
  the last peer that sent us a HEARTBEAT or HIL_ACTUATOR_CONTROLS; everything we
  send goes to it (nothing before one is known).
- State: ONE datagram holding `ATTITUDE` (time_boot_ms = sim time in ms; roll,
  pitch, yaw Euler ZYX wrapped to (−π, π]; rollspeed/pitchspeed/yawspeed = body
  rates p, q, r in rad/s) followed by `HIL_STATE_QUATERNION` (time_usec = sim time
  in µs exactly, attitude_quaternion [w, x, y, z] of body FRD w.r.t. NED, the body
  rates; every other field 0). `HEARTBEAT` at `sim.heartbeat_hz` wall
  (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_GENERIC), ids `sim.sysid` / `sim.compid`.
- Input: `HIL_ACTUATOR_CONTROLS`, controls[0..3] = Ω_i/Ω_max ∈ [0, 1] for rotors 1–4
  of eq. (4) (1 aft, 2 left, 3 front, 4 right); without MAV_MODE_FLAG_SAFETY_ARMED
  in `mode` all rotors are commanded to 0. NaN → 0, ±inf and out-of-range values
  clamped to [0, 1]; each kind counted.
- Lockstep (`sim.mode: lockstep`, the default): send the state for t; wait for the
  HIL_ACTUATOR_CONTROLS with time_usec == t (others are stale: ignored, counted);
  apply it; integrate one step `sim.dt`; t += dt; send the new state. With no answer
  within `sim.resend_timeout` (wall) the state for t is sent again, so a
  controller that went away and came back picks up where it left; sim time never
  advances without an answer. Paced so that sim time runs at `sim.speed` × wall
  (`max`: as fast as possible).
- Real time (`sim.mode: realtime`): integrate on the wall clock × speed, stream the
  state every 1/`sim.state_rate_hz` of sim time, hold the last command, rotors to 0
  when no command came for `sim.command_timeout` wall seconds.
- SIGINT/SIGTERM: exit 0 printing the counters; SIGUSR1: print them; a status line
  every `sim.status_period` wall seconds (stderr). Bad config or a port in use:
  exit 2 with a message naming the problem.

Plant per step (see sitl/plant.py): normalised commands → rotor target speeds,
bounded to [Ω_min, Ω_max] (airframe) → first-order lag (`rotor.time_constant`,
exact exponential; the step's mean speed is applied) → torques [u2, u3, u4] by
eq. (4) forward (`attctl.core.allocation`, per-rotor efficiency from `faults.rotor`) →
RK4 of the `paper` or `rigid_body` model with the torque, the external
disturbance and Ω_r (constant or Ω1−Ω2+Ω3−Ω4) held over the step.

Faults (`faults.*`, seeded by `faults.seed`, reproducible): sensor noise and bias
on the reported angles and rates; the reported state delayed by `delay_steps`
steps (its time stamps stay the current sim time); packet loss per direction
(independent random streams, so loss never changes the noise); external torque
(constant, step from `start`, sinusoid from `start`); inertia/drag mismatch;
a weakened or failed rotor from a given time.

Truth record (`truth.file`, `.csv` or `.npz`, every `truth.decimation`-th step),
one row per integration step k, with the true state at t_k and what was applied
over [t_k, t_k + dt):
  step               k
  t                  sim time t_k, s
  phi theta psi      true Euler ZYX angles, rad (paper model: the state, unwrapped;
                     rigid_body: from the quaternion, in (−π, π])
  p q r              true body rates, rad/s
  qw qx qy qz        true attitude quaternion (body FRD w.r.t. NED)
  u1                 collective thrust from the rotors, N
  u2 u3 u4           rotor torques (eq. 4 forward), N·m
  dx dy dz           external disturbance torque, N·m
  w1 w2 w3 w4        rotor speeds applied (mean over the step), rad/s
  c1 c2 c3 c4        normalised commands in force (after NaN/clamp handling)
  armed              1 when the command in force was armed, else 0
CSV has this header line; NPZ holds one array per column name.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import signal
import socket
import struct
import sys
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from attctl.config import ConfigError
from attctl.core.allocation import wrench_scalar
from attctl.core.angles import euler_to_quat_scalar, quat_to_euler_scalar, wrap_angle_scalar
from attctl.core.model import residual_from_rotors_scalar
from attctl.core.rotors import ScalarRotorLag, rotor_target_speed_scalar
from attctl.mavlink_io import MAV, Endpoint, FastDecoder, FastEncoder, LinkError, MavCodec, UdpLink
from sitl.config import SitlConfig, load_sitl_config
from sitl.plant import (
    PaperPlantParams,
    RigidBodyParams,
    ScalarPaperStepper,
    ScalarRigidBodyStepper,
    paper_step,
    rigid_body_step,
)

TRUTH_COLUMNS = ("step", "t", "phi", "theta", "psi", "p", "q", "r", "qw", "qx", "qy", "qz",
                 "u1", "u2", "u3", "u4", "dx", "dy", "dz", "w1", "w2", "w3", "w4",
                 "c1", "c2", "c3", "c4", "armed")

#: Body rates are kept within ±RATE_LIMIT rad/s (counted as `state_clamped`): the paper
#: model's printed k·ω² drag makes negative rates run away in finite time.
RATE_LIMIT = 1000.0
#: Paper-model angles are brought back by multiples of 2π beyond this (rad), keeping precision.
ANGLE_RENORM = 1000.0 * math.pi

ARMED_FLAG = MAV.MAV_MODE_FLAG_SAFETY_ARMED
_ZERO3 = (0.0, 0.0, 0.0)
LOCKSTEP_FLAG = 1  # HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP


@dataclass
class Counters:
    """What the server counted; printed at exit, on SIGUSR1 and in the status line."""

    datagrams: int = 0
    malformed: int = 0
    wrong_type: int = 0
    heartbeats_in: int = 0
    actuator_in: int = 0
    stale_actuator: int = 0
    nonfinite_controls: int = 0
    out_of_range_controls: int = 0
    lost_state: int = 0
    lost_actuator: int = 0
    steps: int = 0
    states_sent: int = 0
    resends: int = 0
    clients: int = 0
    send_errors: int = 0
    command_timeouts: int = 0
    state_clamped: int = 0
    overruns: int = 0

    def line(self) -> str:
        return " ".join(f"{f.name}={getattr(self, f.name)}" for f in fields(self))


class TruthRecorder:
    """Writes TRUTH_COLUMNS rows to .csv (streamed) or .npz (written at close)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.npz = self.path.suffix.lower() == ".npz"
        self.rows: list[tuple] = []
        self._f: TextIO | None = None
        if not self.npz:
            self._f = open(self.path, "w")  # noqa: SIM115 — open for the server's lifetime
            self._f.write(",".join(TRUTH_COLUMNS) + "\n")

    def write(self, row: tuple) -> None:
        if self._f is not None:
            self._f.write(",".join(map(repr, row)) + "\n")
        else:
            self.rows.append(row)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
        elif self.npz:
            arr = np.asarray(self.rows, dtype=float).reshape(-1, len(TRUTH_COLUMNS))
            np.savez(self.path, **{c: arr[:, i] for i, c in enumerate(TRUTH_COLUMNS)})
            self.npz = False


class Vehicle:
    """One simulated vehicle: rotors, plant, faults and the observation (no I/O).

    `set_command` takes sanitised normalised commands; `step()` integrates one
    `sim.dt`; `observe()` gives what is reported for the current sim time.
    """

    def __init__(self, cfg: SitlConfig) -> None:
        self.cfg = cfg
        af = cfg.airframe
        self.dt = cfg.sim.dt
        self.dt_us = cfg.sim.dt_us
        self.k = 0
        self.model = cfg.plant.model
        self.substeps = cfg.plant.substeps
        f = cfg.faults
        inertia = np.asarray(af.inertia, dtype=float) * np.asarray(f.mismatch.inertia_scale)
        drag = np.asarray(af.drag, dtype=float) * np.asarray(f.mismatch.drag_scale)
        signed = cfg.plant.signed_drag if cfg.plant.signed_drag is not None else self.model == "rigid_body"
        self.numpy_backend = cfg.plant.backend == "numpy"
        ini = cfg.initial
        if self.model == "paper":
            self.params: Any = PaperPlantParams(inertia, drag, af.rotor_inertia, af.residual_rotor_speed,
                                                signed)
            self.stepper: Any = ScalarPaperStepper(self.params)
            self.x = [float(v) for v in (*ini.attitude, *ini.rates)]
        else:
            self.params = RigidBodyParams(inertia, drag, af.rotor_inertia, af.residual_rotor_speed, signed)
            self.stepper = ScalarRigidBodyStepper(self.params)
            self.x = [*euler_to_quat_scalar(*ini.attitude), *(float(v) for v in ini.rates)]
        self.residual_from_rotors = cfg.plant.residual == "rotors"
        self.omega_r_const = float(af.residual_rotor_speed)
        # Rotors and eq. (4) forward.
        self.c = float(af.thrust_coeff)
        self.arm_length, self.yaw_ratio = float(af.arm_length), float(af.yaw_ratio)
        self.w_min, self.w_max = float(af.rotor_speed_min), float(af.rotor_speed_max)
        self.lag = ScalarRotorLag(cfg.rotor.time_constant, self.dt)
        self.speed = [float(ini.rotor_speed)] * 4
        self.target = [0.0] * 4
        self.command = (0.0, 0.0, 0.0, 0.0)
        self.armed = False
        self.eff = [1.0] * 4
        # Faults.
        tq = f.torque
        self._dist_kind = tq.kind
        self._dist_mag = tuple(float(v) for v in tq.magnitude)
        self._dist_start, self._dist_w, self._dist_phase = tq.start, 2.0 * math.pi * tq.frequency, tq.phase
        self._rotor_fault = f.rotor.index - 1 if f.rotor.index > 0 else -1
        self._rotor_eff = f.rotor.efficiency
        self._rotor_start = f.rotor.start
        n = f.noise
        self._angle_std, self._rate_std = tuple(n.angle_std), tuple(n.rate_std)
        self._angle_bias, self._rate_bias = tuple(n.angle_bias), tuple(n.rate_bias)
        self._noisy = any(v != 0.0 for v in (*n.angle_std, *n.rate_std))
        self._biased = any(v != 0.0 for v in (*n.angle_bias, *n.rate_bias))
        self._rng = np.random.default_rng([f.seed, 0])
        self._delay: deque | None = deque(maxlen=f.delay_steps + 1) if f.delay_steps > 0 else None
        self.state_clamped = 0
        self.last_applied = (0.0,) * 3, 0.0, (0.0,) * 3, (0.0,) * 4
        self._obs = self._make_obs()

    # -- inputs ---------------------------------------------------------------
    def set_command(self, c: tuple[float, float, float, float], armed: bool) -> None:
        """Normalised commands Ω_i/Ω_max, already finite and within [0, 1]."""
        self.command = c
        self.armed = armed
        self.target = rotor_target_speed_scalar(c, self.w_min, self.w_max, armed)

    @property
    def t(self) -> float:
        """Sim time, s (correctly rounded k·dt)."""
        return self.k * self.dt_us / 1e6

    @property
    def t_us(self) -> int:
        """Sim time, µs (exact)."""
        return self.k * self.dt_us

    def disturbance(self, t: float) -> tuple[float, float, float]:
        """External torque at sim time t (s), N·m."""
        kind = self._dist_kind
        if kind == "none":
            return (0.0, 0.0, 0.0)
        if kind == "constant":
            return self._dist_mag
        if t < self._dist_start:
            return (0.0, 0.0, 0.0)
        if kind == "step":
            return self._dist_mag
        s = math.sin(self._dist_w * (t - self._dist_start) + self._dist_phase)
        m = self._dist_mag
        return (m[0] * s, m[1] * s, m[2] * s)

    # -- one step ---------------------------------------------------------------
    def step(self, record: bool = True) -> tuple | None:
        """Integrate one sim.dt; returns the truth row of the step (state at t_k, inputs over
        it) when `record`, else None."""
        t = self.k * self.dt_us / 1e6
        target = self.target
        rf = self._rotor_fault
        if rf >= 0 and t >= self._rotor_start:
            self.eff[rf] = self._rotor_eff
            if self._rotor_eff == 0.0:
                target = list(target)
                target[rf] = 0.0
        self.speed, mean = self.lag.step(self.speed, target)
        c = self.c
        e0, e1, e2, e3 = self.eff
        w0, w1, w2, w3 = mean
        t0, t1, t2, t3 = c * e0 * w0 * w0, c * e1 * w1 * w1, c * e2 * w2 * w2, c * e3 * w3 * w3
        u1, torque = wrench_scalar(t0, t1, t2, t3, self.arm_length, self.yaw_ratio)
        omega_r = residual_from_rotors_scalar(w0, w1, w2, w3) if self.residual_from_rotors else self.omega_r_const
        dist = self.disturbance(t) if self._dist_kind != "none" else _ZERO3
        row = None
        if record:
            row = (self.k, t, *self._true_euler(), *self._true_rates(), *self._true_quat(),
                   u1, *torque, *dist, *mean, *self.command, 1.0 if self.armed else 0.0)
        x_old = self.x
        if self.numpy_backend:
            fn = paper_step if self.model == "paper" else rigid_body_step
            xn = fn(np.asarray(x_old), np.asarray(torque), self.params, self.dt, self.substeps,
                    omega_r, np.asarray(dist))
            x = [float(v) for v in xn]
        else:
            x = self.stepper.step(x_old, torque, self.dt, self.substeps, omega_r, dist)
        r = x[-3:]
        total = sum(x)
        if total - total != 0.0 or max(r) > RATE_LIMIT or min(r) < -RATE_LIMIT or (
                self.model == "paper" and max(abs(x[0]), abs(x[1]), abs(x[2])) > ANGLE_RENORM):
            x = self._guard(x, x_old)
        self.x = x
        self.k += 1
        self._obs = self._make_obs()
        return row

    def _guard(self, x: list[float], x_old: list[float]) -> list[float]:
        """Keep the state finite and the rates within ±RATE_LIMIT (counted)."""
        if not all(math.isfinite(v) for v in x):
            self.state_clamped += 1
            x = list(x_old)
            for i in range(len(x) - 3, len(x)):
                x[i] = 0.0
            return x
        for i in range(len(x) - 3, len(x)):
            if abs(x[i]) > RATE_LIMIT:
                x[i] = math.copysign(RATE_LIMIT, x[i])
                self.state_clamped += 1
        if self.model == "paper":
            for i in range(3):
                if abs(x[i]) > ANGLE_RENORM:
                    x[i] = math.remainder(x[i], 2.0 * math.pi)
        return x

    # -- truth and observation -----------------------------------------------------
    def _true_euler(self) -> tuple[float, float, float]:
        x = self.x
        if self.model == "paper":
            return (x[0], x[1], x[2])
        return quat_to_euler_scalar(x[0], x[1], x[2], x[3])

    def _true_rates(self) -> tuple[float, float, float]:
        x = self.x
        return (x[-3], x[-2], x[-1])

    def _true_quat(self) -> tuple[float, float, float, float]:
        x = self.x
        if self.model == "paper":
            return euler_to_quat_scalar(x[0], x[1], x[2])
        w, qx, qy, qz = x[0], x[1], x[2], x[3]
        if w < 0.0:
            return (-w, -qx, -qy, -qz)
        return (w, qx, qy, qz)

    def _make_obs(self) -> tuple:
        """Reported (roll, pitch, yaw, p, q, r, qw, qx, qy, qz) for the current step."""
        x = self.x
        paper = self.model == "paper"
        if paper:
            ang = (x[0], x[1], x[2])
            quat = None
        else:
            ang = quat_to_euler_scalar(x[0], x[1], x[2], x[3])
            quat = self._true_quat()
        rates = (x[-3], x[-2], x[-1])
        if self._delay is not None:
            self._delay.append((ang, rates, quat))
            ang, rates, quat = self._delay[0]
        if self._noisy or self._biased:
            n = self._rng.standard_normal(6).tolist() if self._noisy else [0.0] * 6
            a_s, r_s, a_b, r_b = self._angle_std, self._rate_std, self._angle_bias, self._rate_bias
            ang = (ang[0] + a_b[0] + a_s[0] * n[0], ang[1] + a_b[1] + a_s[1] * n[1],
                   ang[2] + a_b[2] + a_s[2] * n[2])
            rates = (rates[0] + r_b[0] + r_s[0] * n[3], rates[1] + r_b[1] + r_s[1] * n[4],
                     rates[2] + r_b[2] + r_s[2] * n[5])
            quat = None
        pi = math.pi
        roll, pitch, yaw = ang
        if not (-pi < roll <= pi):
            roll = wrap_angle_scalar(roll)
        if not (-pi < pitch <= pi):
            pitch = wrap_angle_scalar(pitch)
        if not (-pi < yaw <= pi):
            yaw = wrap_angle_scalar(yaw)
        if quat is None:
            quat = euler_to_quat_scalar(roll, pitch, yaw)
        return (roll, pitch, yaw, rates[0], rates[1], rates[2], quat[0], quat[1], quat[2], quat[3])

    def observe(self) -> tuple:
        return self._obs


def _sanitise(values: Sequence[float], counters: Counters) -> tuple[float, float, float, float]:
    out = []
    for v in values[:4]:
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
    while len(out) < 4:
        out.append(0.0)
    return (out[0], out[1], out[2], out[3])


class SitlServer:
    """The UDP MAVLink endpoint wrapping a `Vehicle`."""

    def __init__(self, cfg: SitlConfig, log: TextIO | None = None) -> None:
        self.cfg = cfg
        self.log = log if log is not None else sys.stderr
        self.counters = Counters()
        self.vehicle = Vehicle(cfg)
        self.truth = TruthRecorder(cfg.truth.file) if cfg.truth.file else None
        try:
            self.link = UdpLink(Endpoint("in", cfg.sim.host, cfg.sim.port), name="sitl")
        except OSError:
            if self.truth is not None:
                self.truth.close()
            raise
        self.sock: socket.socket = self.link.sock
        self.port = self.link.local_address[1]
        self.codec = MavCodec(cfg.sim.sysid, cfg.sim.compid)
        self.enc = FastEncoder(cfg.sim.sysid, cfg.sim.compid)
        self._pack_att = self.enc.packer("attitude")
        self._pack_hsq = self.enc.packer("hil_state_quaternion")
        self._pack_hb = self.enc.packer("heartbeat")
        self._act = FastDecoder("hil_actuator_controls")
        self._hb_id = FastDecoder("heartbeat").msgid
        self.client: tuple | None = None
        self.stop = False
        self.exit_code = 0
        self._usr1 = False
        f = cfg.faults
        self._loss_out = f.loss.state
        self._loss_in = f.loss.actuator
        self._rng_out = np.random.default_rng([f.seed, 1])
        self._rng_in = np.random.default_rng([f.seed, 2])
        self._truth_dec = cfg.truth.decimation
        self.tm = None
        self._tm_every = 1
        if cfg.truth.zenoh:
            from attctl.telemetry import Telemetry, TelemetrySettings

            self.tm = Telemetry(TelemetrySettings(listen=(), connect=tuple(cfg.truth.zenoh_connect),
                                                  key_prefix=f"sitl/{cfg.sim.sysid}", state_hz=0.0),
                                log=lambda m: (self.log.write(f"sitl: {m}\n"), self.log.flush()))
            self._tm_every = max(1, int(round(1.0 / (cfg.truth.zenoh_hz * cfg.sim.dt))))
        self.speed = cfg.sim.speed_factor
        self._hb_period = 1.0 / cfg.sim.heartbeat_hz if cfg.sim.heartbeat_hz > 0 else math.inf
        self._status_period = cfg.sim.status_period if cfg.sim.status_period > 0 else math.inf
        self._end_k = (int(round(cfg.sim.duration * 1e6)) // cfg.sim.dt_us) if cfg.sim.duration > 0 else -1
        self._state = b""
        self._build_state()

    # -- messages --------------------------------------------------------------
    def _build_state(self) -> bytes:
        veh = self.vehicle
        t_us = veh.t_us
        o = veh.observe()
        self._state = (self._pack_att((t_us // 1000) & 0xFFFFFFFF, o[0], o[1], o[2], o[3], o[4], o[5])
                       + self._pack_hsq(t_us, o[6], o[7], o[8], o[9], o[3], o[4], o[5],
                                        0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
        return self._state

    def _send(self, data: bytes, state: bool = False) -> None:
        if self.client is None:
            return
        if state:
            if self._loss_out > 0.0 and self._rng_out.random() < self._loss_out:
                self.counters.lost_state += 1
                return
            self.counters.states_sent += 1
        try:
            self.sock.sendto(data, self.client)
        except OSError:
            self.counters.send_errors += 1

    def _heartbeat(self) -> None:
        base = MAV.MAV_MODE_FLAG_HIL_ENABLED | (ARMED_FLAG if self.vehicle.armed else 0)
        self._send(self._pack_hb(0, MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_GENERIC, base,
                                 MAV.MAV_STATE_ACTIVE, 3))

    def _set_client(self, addr: tuple) -> bool:
        """Make `addr` the client; True when it changed."""
        if addr != self.client:
            self.client = addr
            self.counters.clients += 1
            return True
        return False

    def _apply(self, controls: Sequence[float], mode: int) -> None:
        c = _sanitise(controls, self.counters)
        self.vehicle.set_command(c, bool(mode & ARMED_FLAG))

    def _classify(self, data: bytes, addr: tuple) -> list[tuple[int, Sequence[float], int]]:
        """Slow path: decode with pymavlink via MavCodec; returns actuator messages
        (time_usec, controls, mode); registers heartbeats; counts the rest."""
        before = self.codec.bad_packets + self.codec.bad_signatures
        msgs = self.codec.decode(data)
        bad = self.codec.bad_packets + self.codec.bad_signatures - before
        if bad or not msgs:
            self.counters.malformed += 1
        out = []
        for m in msgs:
            typ = m.get_type()
            if typ == "HIL_ACTUATOR_CONTROLS":
                self.counters.actuator_in += 1
                out.append((int(m.time_usec), list(m.controls), int(m.mode)))
            elif typ == "HEARTBEAT":
                self.counters.heartbeats_in += 1
                if self._set_client(addr):
                    self._on_new_client(send_state=True)
            else:
                self.counters.wrong_type += 1
        if out and self._set_client(addr):
            self._on_new_client(send_state=False)  # its answer is processed next
        return out

    def _on_new_client(self, send_state: bool) -> None:
        """Log the new client; in lockstep, a client that only said HEARTBEAT gets the current
        state at once (it is waiting for one)."""
        self.log.write(f"sitl: client {self.client[0]}:{self.client[1]}\n")
        self.log.flush()
        if send_state and self.cfg.sim.mode == "lockstep":
            self._send(self._state, state=True)
            self._last_sent = time.monotonic()

    def _receive(self, data: bytes, addr: tuple) -> list[tuple[int, Sequence[float], int]]:
        """One datagram → actuator messages in it (time_usec, controls, mode)."""
        self.counters.datagrams += 1
        if self._loss_in > 0.0 and self._rng_in.random() < self._loss_in:
            self.counters.lost_actuator += 1
            return []
        r = self._act.parse(data)
        if r is None:
            return self._classify(data, addr)
        v = r[2]
        self.counters.actuator_in += 1
        if self._set_client(addr):
            self._on_new_client(send_state=False)
        return [(v[0], v[2:6], v[18])]

    # -- housekeeping -------------------------------------------------------------
    def status(self, prefix: str = "sitl: status") -> None:
        self.counters.state_clamped = self.vehicle.state_clamped
        self.log.write(f"{prefix} t={self.vehicle.t:.3f}s {self.counters.line()}\n")
        self.log.flush()

    def _housekeeping(self, now: float) -> float:
        """Heartbeat, status line, SIGUSR1; returns the next wall time it is due."""
        if now >= self._next_hb:
            self._heartbeat()
            self._next_hb = now + self._hb_period
        if now >= self._next_status:
            self.status()
            self._next_status = now + self._status_period
        if self._usr1:
            self._usr1 = False
            self.status("sitl: counters")
        return min(self._next_hb, self._next_status)

    def _record(self, row: tuple) -> None:
        if self.truth is not None and row[0] % self._truth_dec == 0:
            self.truth.write(row)

    # -- main loops -------------------------------------------------------------------
    def run(self) -> int:
        cfg = self.cfg.sim
        if self.tm is not None:
            self.tm.open()  # never raises: a failure is logged and the SITL runs without it
        self.log.write(f"sitl: listening on udp {cfg.host}:{self.port} ({cfg.mode}, dt {cfg.dt:g} s, "
                       f"speed {cfg.speed}, model {self.cfg.plant.model})\n")
        # The machine-readable line whoever started us waits for (ports bound, about to serve).
        self.log.write("sitl: ready " + json.dumps({"host": cfg.host, "port": self.port, "sysid": cfg.sysid,
                                                    "mode": cfg.mode}) + "\n")
        self.log.flush()
        now = time.monotonic()
        self._next_hb = now
        self._next_status = now + self._status_period
        self._last_sent = -math.inf
        try:
            if cfg.mode == "lockstep":
                self._lockstep()
            else:
                self._realtime()
        finally:
            if self.truth is not None:
                self.truth.close()
            if self.tm is not None:
                self.tm.close()
            self.status("sitl: exit")
            self.link.close()
        return self.exit_code

    def _step(self) -> None:
        if self.truth is not None or self.tm is not None:
            row = self.vehicle.step(True)
            self._record(row)
            if self.tm is not None and row[0] % self._tm_every == 0:
                self.tm.publish("truth", dict(zip(TRUTH_COLUMNS, (float(v) for v in row), strict=True)))
        else:
            self.vehicle.step(False)
        self.counters.steps += 1
        if self.vehicle.k == self._end_k:
            self.stop = True

    def _lockstep(self) -> None:
        veh = self.vehicle
        sock = self.sock
        resend = self.cfg.sim.resend_timeout
        speed = self.speed
        paced = math.isfinite(speed)
        wall_per_step = self.cfg.sim.dt / speed if paced else 0.0
        anchor_wall, anchor_k = time.monotonic(), veh.k
        next_house = self._housekeeping(time.monotonic())
        act_parse = self._act.parse
        monotonic = time.monotonic
        counters = self.counters
        state = self._build_state()
        # Wake up at least every `tick` s to resend, heartbeat and check signals.
        tick = min(resend / 2.0, 0.05, self._hb_period / 2.0)
        sock.settimeout(None)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                        struct.pack("ll", int(tick), int((tick - int(tick)) * 1e6) or 1))
        recvfrom = sock.recvfrom
        while not self.stop:
            now = monotonic()
            if now >= next_house or self._usr1:
                next_house = self._housekeeping(now)
            if self.client is not None and now - self._last_sent >= resend:
                if self._last_sent > -math.inf:
                    counters.resends += 1
                self._send(self._state, state=True)
                self._last_sent = now
                anchor_wall, anchor_k = now, veh.k  # a pause: do not catch up
            try:  # blocking, bounded by SO_RCVTIMEO (one syscall per datagram)
                data, addr = recvfrom(4096)
            except (TimeoutError, BlockingIOError, InterruptedError):
                continue
            except OSError:
                continue  # e.g. ICMP port unreachable from a client that went away
            # Fast path: one unsigned HIL_ACTUATOR_CONTROLS from the client, no injected loss.
            r = act_parse(data) if (addr == self.client and self._loss_in == 0.0) else None
            if r is not None:
                counters.datagrams += 1
                counters.actuator_in += 1
                v = r[2]
                acts = [(v[0], v[2:6], v[18])]
            else:
                acts = self._receive(data, addr)
            for t_us, controls, mode in acts:
                if t_us != veh.t_us:
                    counters.stale_actuator += 1
                    continue
                self._apply(controls, mode)
                self._step()
                state = self._build_state()
                if paced:
                    due = anchor_wall + (veh.k - anchor_k) * wall_per_step
                    lag = due - monotonic()
                    if lag > 0.0:
                        time.sleep(lag)
                    elif lag < -0.05:
                        anchor_wall, anchor_k = monotonic(), veh.k
                        counters.overruns += 1
                self._send(state, state=True)
                self._last_sent = monotonic()
                if self.stop:
                    break

    def _realtime(self) -> None:
        veh = self.vehicle
        sock = self.sock
        cfg = self.cfg.sim
        speed = self.speed
        paced = math.isfinite(speed)
        dt = cfg.dt
        every = max(1, int(round(1.0 / (cfg.state_rate_hz * dt))))
        max_chunk = max(every, int(0.1 / dt))  # at most 0.1 s of sim time per iteration
        cmd_timeout = cfg.command_timeout
        anchor_wall, anchor_k = time.monotonic(), veh.k
        last_cmd = -math.inf
        timed_out = True
        next_house = self._housekeeping(time.monotonic())
        sock.settimeout(0.0)
        while not self.stop:
            now = time.monotonic()
            if now >= next_house or self._usr1:
                next_house = self._housekeeping(now)
            # Inputs (bounded drain).
            for _ in range(256):
                try:
                    data, addr = sock.recvfrom(4096)
                except (BlockingIOError, InterruptedError, TimeoutError):
                    break
                except OSError:
                    continue
                acts = self._receive(data, addr)
                if acts:
                    _, controls, mode = acts[-1]
                    self._apply(controls, mode)
                    last_cmd = now
                    timed_out = False
            if not timed_out and now - last_cmd > cmd_timeout:
                timed_out = True
                self.counters.command_timeouts += 1
                veh.set_command((0.0, 0.0, 0.0, 0.0), veh.armed)
                self.log.write(f"sitl: no command for {cmd_timeout:g} s: rotors to 0\n")
                self.log.flush()
            # Integrate up to the wall clock.
            if paced:
                target_k = anchor_k + int((now - anchor_wall) * speed / dt)
                if target_k - veh.k > max_chunk:
                    self.counters.overruns += 1
                    anchor_wall, anchor_k = now, veh.k
                    target_k = veh.k + 1
            else:
                target_k = veh.k + every
            while veh.k < target_k and not self.stop:
                self._step()
                if veh.k % every == 0:
                    self._send(self._build_state(), state=True)
            # Wait for the next step or an input.
            if paced:
                due = anchor_wall + (veh.k + 1 - anchor_k) * dt / speed
                wait = min(due, next_house) - time.monotonic()
                if wait > 0:
                    select.select([sock], [], [], min(wait, 0.1))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attctl sitl",
                                description="The quadrotor attitude plant served over MAVLink/UDP "
                                            "(lockstep or real time).")
    p.add_argument("-c", "--config", help="SITL config YAML (see configs/sitl.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set sim.speed=max")
    p.add_argument("--instance", type=int, default=0, metavar="N",
                   help="vehicle instance N (as PX4's -i): sysid N+1, UDP port 4560+N (pairs with "
                        "`attctl run --instance N`); --set still overrides")
    p.add_argument("--print-config", action="store_true", help="print the effective config as YAML and exit")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """`attctl sitl` / `python -m sitl`. Exit 0 on SIGINT/SIGTERM, 2 on config or port errors."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        if not (0 <= args.instance <= 254):
            raise ConfigError(f"--instance: {args.instance} out of range [0, 254]")
        inst = [f"sim.sysid={args.instance + 1}", f"sim.port={4560 + args.instance}"] if args.instance else []
        cfg = load_sitl_config(args.config, inst + list(args.set))
    except ConfigError as exc:
        print(f"attctl sitl: config error: {exc}", file=sys.stderr)
        return 2
    if args.print_config:
        import yaml

        from attctl.config import to_dict

        print(yaml.safe_dump(to_dict(cfg), sort_keys=False), end="")
        return 0
    holder: dict[str, Any] = {"server": None, "stop": False, "usr1": False}

    def _stop(signum: int, _frame: Any) -> None:
        holder["stop"] = True
        if holder["server"] is not None:
            holder["server"].stop = True

    def _usr1(signum: int, _frame: Any) -> None:
        if holder["server"] is not None:
            holder["server"]._usr1 = True

    old = {s: signal.signal(s, h) for s, h in ((signal.SIGINT, _stop), (signal.SIGTERM, _stop),
                                                (signal.SIGUSR1, _usr1))}
    try:
        try:
            server = SitlServer(cfg)
        except LinkError as exc:
            print(f"attctl sitl: {exc} (sim.host/sim.port; is another SITL running?)", file=sys.stderr)
            return 2
        except OSError as exc:
            print(f"attctl sitl: cannot open {cfg.truth.file or 'the link'}: {exc}", file=sys.stderr)
            return 2
        holder["server"] = server
        server.stop = holder["stop"]
        return server.run()
    except Exception as exc:  # runtime failure: say what, exit 1
        print(f"attctl sitl: runtime error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


if __name__ == "__main__":
    sys.exit(main())


# ---------------------------------------------------------------------------
# A minimal lockstep client (tests, benchmarks, scripts): no pymavlink import,
# everything through attctl.mavlink_io.
# ---------------------------------------------------------------------------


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
    benchmark); `fast=False` decodes with MavCodec (pymavlink underneath).
    """

    def __init__(self, port: int, host: str = "127.0.0.1", sysid: int = 255, compid: int = 190,
                 fast: bool = False) -> None:
        self.link = UdpLink(f"udpout:{host}:{port}", name="sim-client")
        self.sock = self.link.sock
        self.remote = (host, port)
        self.codec = MavCodec(sysid, compid)
        self.enc = FastEncoder(sysid, compid)
        self._pack_act = self.enc.packer("hil_actuator_controls")
        self._pack_hb = self.enc.packer("heartbeat")
        self._att = FastDecoder("attitude")
        self._hsq = FastDecoder("hil_state_quaternion")
        self.fast = fast
        self._timeout: float | None = None
        self.heartbeats = 0
        self.other = 0

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.remote)

    def heartbeat(self) -> None:
        self.send_raw(self._pack_hb(0, MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 3))

    def send_controls(self, t_us: int, controls: Sequence[float], armed: bool = True,
                      lockstep: bool = True) -> None:
        c = list(controls)[:16]
        c += [0.0] * (16 - len(c))
        self.send_raw(self._pack_act(int(t_us), LOCKSTEP_FLAG if lockstep else 0, *c,
                                     ARMED_FLAG if armed else 0))

    def _parse(self, data: bytes) -> SimState | None:
        if self.fast and len(data) > 12 and data[0] == 0xFD:
            n1 = data[1] + 12
            a, h = self._att.parse(data[:n1]), self._hsq.parse(data[n1:])
            if a is not None and h is not None:
                av, hv = a[2], h[2]
                return SimState(hv[0], av[0], (av[1], av[2], av[3]), (av[4], av[5], av[6]),
                                (hv[1], hv[2], hv[3], hv[4]), (hv[5], hv[6], hv[7]))
        att = hsq = None
        for m in self.codec.decode(data):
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
        self.link.close()
