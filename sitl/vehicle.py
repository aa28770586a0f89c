"""The simulated vehicle of the SITL: rotors, plant, faults and the observation (no I/O).

`sitl.server.SitlServer` wraps one `Vehicle` in the UDP MAVLink endpoint; the
benchmarks step one directly.

Plant per step (see sitl/plant.py): normalised commands (one per rotor, the airframe's output
order) → rotor target speeds, bounded to [Ω_min, Ω_max] (airframe) → first-order lag
(`rotor.time_constant`, exact exponential; the step's mean speed is applied) → torques
[u2, u3, u4] and thrust from the airframe's rotor geometry (`airframe.preset` / `airframe.rotors`:
PX4's effectiveness, attctl.core.geometry; for paper_plus eq. (4) forward; per-rotor efficiency
from `faults.rotor`) → RK4 of the `paper` or `rigid_body` model with the torque, the external
disturbance and Ω_r (constant, or Σ sᵢΩᵢ with sᵢ the spin of rotor i: Ω1−Ω2+Ω3−Ω4 for paper_plus)
held over the step.

Faults (`faults.*`, seeded by `faults.seed`, reproducible): sensor noise and bias
on the reported angles and rates; the reported state delayed by `delay_steps`
steps (its time stamps stay the current sim time); external torque (constant,
step from `start`, sinusoid from `start`); inertia/drag mismatch; a weakened or
failed rotor from a given time. (Packet loss per direction is the server's:
sitl/traffic.py.)

The initial state is `initial`'s (sitl/config.py): at rest unless a preset or values say
otherwise.

The truth row of a step (`step(record=True)`) has the columns of
`sitl.truth.truth_columns(n)` of its n rotors.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from attctl.core.allocation import wrench_scalar
from attctl.core.angles import euler_to_quat_scalar, quat_to_euler_scalar, wrap_angle_scalar
from attctl.core.rotors import ScalarRotorLag, rotor_target_speed_scalar
from sitl.config import SitlConfig
from sitl.plant import (
    PaperPlantParams,
    RigidBodyParams,
    ScalarPaperStepper,
    ScalarRigidBodyStepper,
    paper_step,
    rigid_body_step,
)

#: Body rates are kept within ±RATE_LIMIT rad/s (counted as `state_clamped`): the paper
#: model's printed k·ω² drag makes negative rates run away in finite time.
RATE_LIMIT = 1000.0
#: Paper-model angles are brought back by multiples of 2π beyond this (rad), keeping precision.
ANGLE_RENORM = 1000.0 * math.pi

_ZERO3 = (0.0, 0.0, 0.0)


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
            self.x = [*ini.angles0, *ini.rates0]
        else:
            self.params = RigidBodyParams(inertia, drag, af.rotor_inertia, af.residual_rotor_speed, signed)
            self.stepper = ScalarRigidBodyStepper(self.params)
            self.x = [*euler_to_quat_scalar(*ini.angles0), *ini.rates0]
        self.residual_from_rotors = cfg.plant.residual == "rotors"
        self.omega_r_const = float(af.residual_rotor_speed)
        # Rotors and their wrench (the airframe's geometry, attctl.core.geometry: PX4's effectiveness per unit
        # a_i = (Ω_i/Ω_max)², so rotor i gives thrust ct_i·a_i along its axis).
        model = af.model()
        self.geometry = model.rotors
        self.n = n = self.geometry.n
        self.w_min, self.w_max = float(af.rotor_speed_min), float(af.rotor_speed_max)
        E = self.geometry.effectiveness()
        inv_w2 = 1.0 / (self.w_max * self.w_max)
        # per rotor, per unit Ω² (rad²/s²): (Mx, My, Mz N·m, thrust along body −z N)
        self._wrench = [(float(E[0, i]) * inv_w2, float(E[1, i]) * inv_w2, float(E[2, i]) * inv_w2,
                         -float(E[5, i]) * inv_w2) for i in range(n)]
        self._spin = self.geometry.spin
        # eq. (4) as printed for its own layout (paper_plus): the same arithmetic as the paper's reproduction
        self._eq4 = (float(af.thrust_coeff), float(af.arm_length), float(af.yaw_ratio)) \
            if model.is_paper_plus else None
        self.lag = ScalarRotorLag(cfg.rotor.time_constant, self.dt)
        self.speed = [float(ini.rotor_speed)] * n
        self.target = [0.0] * n
        self.command: tuple[float, ...] = (0.0,) * n
        self.armed = False
        self.eff = [1.0] * n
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
        self.last_applied = (0.0,) * 3, 0.0, (0.0,) * 3, (0.0,) * self.n
        self._obs = self._make_obs()

    # -- inputs ---------------------------------------------------------------
    def set_command(self, c: tuple[float, ...], armed: bool) -> None:
        """Normalised commands Ω_i/Ω_max (one per rotor, output order), already finite and within [0, 1]."""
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
        if self._eq4 is not None:
            c, arm, yaw = self._eq4
            e0, e1, e2, e3 = self.eff
            w0, w1, w2, w3 = mean
            u1, torque = wrench_scalar(c * e0 * w0 * w0, c * e1 * w1 * w1, c * e2 * w2 * w2, c * e3 * w3 * w3,
                                       arm, yaw)
        else:
            mx = my = mz = u1 = 0.0
            for (ex, ey, ez, ef), e, w in zip(self._wrench, self.eff, mean, strict=True):
                a = e * w * w
                mx += ex * a
                my += ey * a
                mz += ez * a
                u1 += ef * a
            torque = (mx, my, mz)
        if self.residual_from_rotors:
            omega_r = 0.0
            for s_i, w in zip(self._spin, mean, strict=True):
                omega_r += s_i * w
        else:
            omega_r = self.omega_r_const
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
        """Reported (roll, pitch, yaw rad in (−π, π]; p, q, r rad/s; qw, qx, qy, qz) for the current sim time."""
        return self._obs
