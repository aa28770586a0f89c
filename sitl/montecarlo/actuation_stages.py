"""The actuation stages of the Monte Carlo control step: eq. (4) allocation and the rotor lag behind it.

Speed: demands strictly inside the rotor limits are realised exactly by eq. (4)
(M·M⁻¹·u = u, no call needed); only the rows that would saturate go through
`attctl.core.allocation.Mixer.allocate` (desaturation), with their own per-run limits (`Allocation`).
Per-rotor arrays are rotor-major (4, B) buffers allocated once per group; torques are (B, 3), N·m.

Rotor lag (`RotorLagStage`): the first-order lag τ Ω̇ = Ω_cmd − Ω (τ in s, Ω in rad/s) is stepped
exactly over each control period in place (per-run τ) by `attctl.core.rotors.RotorLag`:
Ω ← Ω_cmd + (Ω − Ω_cmd) e^{−dt/τ}, and the plant is driven by the eq. (4)
torques (`attctl.core.allocation.wrench`) of the mean speed over the step,
Ω_cmd + (Ω − Ω_cmd) (τ/dt)(1 − e^{−dt/τ}).

With numba installed each stage runs its arithmetic in a compiled kernel instead
(sitl/montecarlo/compiled.py: the same operations in the same order; the same bits).

These stages are the paper's '+' airframe's (`airframe.preset` paper_plus); any other airframe's allocation
and rotor lag are sitl/montecarlo/general_actuation.py's.
"""

from __future__ import annotations

import math

import numpy as np

from attctl.core.allocation import Mixer, wrench
from attctl.core.model import Airframe
from attctl.core.rotors import RotorLag
from sitl.montecarlo.compiled import KERNELS
from sitl.montecarlo.config import MonteCarloConfig
from sitl.montecarlo.draws import Draws


class RotorLagStage:
    """The rotors behind the allocation: exact first-order lag (per-run τ, s) from hover speed; the
    plant sees the eq. (4) torques of the step's mean rotor speeds.

    Rotor arrays are held rotor-major, (4, B), and handed to the core functions as their (B, 4)
    transposes: every per-rotor column is then contiguous (numpy's fast loops)."""

    def __init__(self, tau: np.ndarray, dt: float, mixer: Mixer, hover_thrust: float) -> None:
        B = len(tau)
        self.lag = RotorLag(tau, dt)
        self.c, self.arm_length, self.yaw_ratio = mixer.c, mixer.arm_length, mixer.yaw_ratio
        self.w = np.full((4, B), math.sqrt(hover_thrust / (4.0 * self.c)))  # rotor speeds, rad/s
        self.w_cmd = np.empty((4, B))  # commanded speeds (rad/s), written by the allocation
        self.w_mean = np.empty((4, B))
        self.wr = np.empty((4, B))
        self.tq = np.empty((B, 3))

    def torque(self) -> np.ndarray:
        """Step the lag towards `w_cmd`; the torques [u2, u3, u4] (B, 3), N·m, of the mean speeds
        (an internal buffer)."""
        if KERNELS is not None:
            KERNELS.lag_wrench(self.w, self.w_cmd, self.lag.e[:, 0], self.lag.frac[:, 0], self.c, self.arm_length,
                               self.yaw_ratio, self.tq)
            return self.tq
        w_mean = self.w_mean
        self.lag.step_into(self.w.T, self.w_cmd.T, w_mean.T)
        w_mean *= w_mean
        w_mean *= self.c  # per-rotor thrust cΩ² (N) of the mean speed
        wrench(w_mean.T, self.arm_length, self.yaw_ratio, out=self.wr.T)
        np.copyto(self.tq, self.wr.T[:, 1:])
        return self.tq


class Allocation:
    """Eq. (4) allocation of the torque demand at hover thrust with each run's rotor-speed limits.

    Demands strictly inside the limits are realised exactly (M·M⁻¹·u = u); the others go through
    `Mixer.allocate`'s sequential desaturation. With `rotors`, the rotor speeds go to the lag
    stage and the plant gets its torques. Per-rotor thrusts are held rotor-major, (4, B)."""

    def __init__(self, cfg: MonteCarloConfig, af: Airframe, d: Draws, varying_limits: bool) -> None:
        B = d.n
        self.thrust = af.hover_thrust
        # the drawn limits, when they are the same for every run (else `run_mixer`)
        self.mixer = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, cfg.draws.rotor_speed_min.support()[0],
                           cfg.draws.rotor_speed_max.support()[0])
        self.run_mixer = (Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, d.rotor_speed_min,
                                d.rotor_speed_max) if varying_limits else None)
        c = self.mixer.c
        minv = self.mixer.M_inv
        self.t_base = (minv[:, 0] * self.thrust)[:, None]  # (4, 1) thrust share of each rotor
        self.m_roll, self.m_pitch, self.m_yaw = minv[:, 1:2], minv[:, 2:3], minv[:, 3:4]  # (4, 1) each
        t_lo = c * d.rotor_speed_min**2
        t_hi = c * d.rotor_speed_max**2
        margin = 1e-9 * (t_hi - t_lo)  # strictly inside: no doubt that Mixer.allocate would not saturate
        self.t_lo_in, self.t_hi_in = t_lo + margin, t_hi - margin
        self.T = np.empty((4, B))
        self.t_a, self.t_b = np.empty(B), np.empty(B)
        self.tmp = np.empty((4, B))
        self.no_sat = np.zeros(B, dtype=bool)
        self.cols = tuple(np.ascontiguousarray(v[:, 0]) for v in (self.t_base, self.m_roll, self.m_pitch, self.m_yaw))

    def apply(self, u_cmd: np.ndarray, rotors: RotorLagStage | None) -> tuple[np.ndarray, np.ndarray]:
        """Torque demand (B, 3), N·m → (torque applied to the plant (B, 3), N·m; saturated (B,))."""
        T, tmp, t_a, t_b = self.T, self.tmp, self.t_a, self.t_b
        if KERNELS is not None:  # the same arithmetic, compiled
            inside = KERNELS.alloc_inside(u_cmd, *self.cols, self.t_lo_in, self.t_hi_in, self.mixer.c, T,
                                          rotors.w_cmd if rotors is not None else T, rotors is not None)
        else:
            # T_i = M⁻¹[i, 0] u1 + M⁻¹[i, 1] u2 + M⁻¹[i, 2] u3 + M⁻¹[i, 3] u4, in this order
            np.add(self.t_base, np.multiply(u_cmd[:, 0], self.m_roll, out=tmp), out=T)
            T += np.multiply(u_cmd[:, 1], self.m_pitch, out=tmp)
            T += np.multiply(u_cmd[:, 2], self.m_yaw, out=tmp)
            np.minimum(np.minimum(T[0], T[1], out=t_a), np.minimum(T[2], T[3], out=t_b), out=t_a)
            inside = t_a >= self.t_lo_in
            np.maximum(np.maximum(T[0], T[1], out=t_a), np.maximum(T[2], T[3], out=t_b), out=t_a)
            inside &= t_a <= self.t_hi_in
            if rotors is not None:
                np.sqrt(np.divide(T, self.mixer.c, out=rotors.w_cmd), out=rotors.w_cmd)
        tq, sat = u_cmd, self.no_sat
        if not inside.all():
            idx = np.flatnonzero(~inside)
            m = len(idx)
            # numpy's matmul takes another (BLAS gemv) route for a single row, rounding the
            # last bit differently; two rows keep a run's arithmetic independent of its batch.
            rows = np.repeat(idx, 2) if m == 1 else idx
            mx = self.run_mixer.subset(rows) if self.run_mixer is not None else self.mixer
            al = mx.allocate(self.thrust, u_cmd[rows])
            sat = self.no_sat.copy()
            sat[idx] = al.saturated[:m]
            if rotors is not None:
                rotors.w_cmd[:, idx] = al.rotor_speed[:m].T
            else:
                tq = u_cmd.copy()
                tq[idx] = al.torque[:m]
        if rotors is not None:
            tq = rotors.torque()
        return tq, sat
