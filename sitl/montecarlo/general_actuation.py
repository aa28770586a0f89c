"""The actuation stages for an airframe other than the paper's '+' (`airframe.preset` ≠ paper_plus).

The allocation is PX4's sequential desaturation (`attctl.core.rotor_allocation.RotorAllocator`, MC_AIRMODE =
the study's `airmode`) on the airframe's N-rotor geometry (`AirframeConfig.geometry()`), numpy only: the
compiled kernels (sitl/montecarlo/_kernels.py) cover the paper_plus path (actuation_stages.py); the law and
the plant, which do not depend on the rotors, still use them when numba is installed.

Units and the per-run rotor limits. The geometry's effectiveness E (6, n) is per unit normalised actuator
a_i = (Ω_i/Ω_af)², Ω_af = `airframe.rotor_speed_max` (its ct_i = c·Ω_af², the rotor's thrust at Ω_af), so
the physical wrench of rotor speeds Ω is E·(Ω/Ω_af)² whatever a run's limits (`forward`). A run with the
drawn limits (Ω_min,r, Ω_max,r) is `RotorAllocator(E·s_r-geometry, Ω_min,r, Ω_max,r)`: the same rotors (the
same c), full command at Ω_max,r, i.e. every ct_i scaled by (Ω_max,r/Ω_af)². `RotorAllocator` takes scalar
limits, and Ω_max is drawn from a continuous distribution (one distinct pair per run): one allocator per
run would cost one numpy call per run per step. The allocation is instead done per distinct ratio
q_r = Ω_min,r/Ω_max,r (one group when Ω_min is constant 0, the default) on a reference geometry, exactly
by the allocation's scale invariance:

    RotorAllocator(s·G, q·Ω, Ω_max = ...)'s normalised mix, a_min = q², a_max = 1 and desaturation do
    not depend on s (PX4's normalisation divides pinv(s·E) = pinv(E)/s by scales ∝ 1/s),

so with the reference G_ref (ct at Ω_ref = the smallest Ω_max the draws allow) and s_r = (Ω_max,r/Ω_ref)²
≥ 1, run r's allocation of the demand (T, τ) is `RotorAllocator(G_ref, q_r·Ω_ref, Ω_ref)` of (T/s_r, τ/s_r)
(no second clip at DEMAND_LIMIT: the demand is sanitised first and s_r ≥ 1) with the speeds scaled by
Ω_max,r/Ω_ref — equal to the per-run allocator up to rounding (tests/unit/sitl/test_montecarlo_airframes.py
checks it against `ScalarRotorAllocator` per run).

Speed: as on the paper_plus path, demands whose mix fits strictly inside [a_min, a_max] on every rotor
(before and after yaw: PX4's desaturation gains are then all 0) are realised directly, Ω_i = Ω_max,r·√a_i;
only the other rows go through `RotorAllocator.allocate`. The torque handed to the plant is always the
forward map of the rotor speeds (the step's mean speeds behind the rotor lag). Per-rotor arrays are
rotor-major (n, B), allocated once per group; every operation is elementwise per run, so a batch equals
its runs done one at a time.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from attctl.core.allocation import DEMAND_LIMIT
from attctl.core.geometry import Geometry
from attctl.core.model import Airframe
from attctl.core.rotor_allocation import (
    MIX_PITCH,
    MIX_ROLL,
    MIX_THRUST,
    MIX_YAW,
    P_HEADER,
    P_SCALE_PITCH,
    P_SCALE_ROLL,
    P_SCALE_THRUST,
    P_SCALE_YAW,
    RotorAllocator,
    build_params,
)
from attctl.core.rotors import RotorLag
from sitl.montecarlo.config import MonteCarloConfig
from sitl.montecarlo.draws import Draws


def scaled_geometry(geometry: Geometry, factor: float) -> Geometry:
    """`geometry` with every rotor's ct (N, thrust at full command) multiplied by `factor`."""
    return Geometry(tuple(dataclasses.replace(r, ct=r.ct * factor) for r in geometry.rotors))


def general_note(cfg: MonteCarloConfig) -> str | None:
    """The study's log line when its allocation is the general (numpy) one; None on the paper_plus path."""
    if cfg.allocation != "eq4" or cfg.airframe.model().is_paper_plus:
        return None
    return (f"airframe {cfg.airframe.preset}: general allocation in numpy ({cfg.airframe.geometry().n} rotors, "
            f"PX4 sequential desaturation, MC_AIRMODE {cfg.airmode}); the compiled kernels cover paper_plus")


class GeneralRotorLagStage:
    """The n rotors behind the general allocation: the exact first-order lag (per-run τ, s) from the hover
    speeds (rad/s, (n,)); the plant sees the torques E·(Ω̄/Ω_af)² of the step's mean rotor speeds Ω̄."""

    def __init__(self, tau: np.ndarray, dt: float, hover_speed: np.ndarray, forward: RotorAllocator) -> None:
        B = len(tau)
        n = len(hover_speed)
        self.lag = RotorLag(tau, dt)
        self.forward = forward
        self.w = np.repeat(np.asarray(hover_speed, dtype=float)[:, None], B, axis=1)  # (n, B), rad/s
        self.w_cmd = np.empty((n, B))  # commanded speeds (rad/s), written by the allocation
        self.w_mean = np.empty((n, B))
        self.tq = np.empty((B, 3))

    def torque(self) -> np.ndarray:
        """Step the lag towards `w_cmd`; the torques (B, 3), N·m, of the mean speeds (an internal buffer)."""
        self.lag.step_into(self.w.T, self.w_cmd.T, self.w_mean.T)
        np.copyto(self.tq, self.forward.forward(self.w_mean.T)[1])
        return self.tq


class GeneralAllocation:
    """PX4's sequential desaturation (`RotorAllocator`) of the torque demand at hover thrust on the
    airframe's geometry, with each run's rotor-speed limits (see the module doc)."""

    def __init__(self, cfg: MonteCarloConfig, af: Airframe, d: Draws) -> None:
        B = d.n
        g = af.rotors
        self.n = n = g.n
        self.airmode = cfg.airmode
        w_af = af.rotor_speed_max
        #: the physical forward map: E·(Ω/Ω_af)² (its limits are not used)
        self.forward = RotorAllocator(g, 0.0, w_af, cfg.airmode)
        self.w_ref = w_ref = float(cfg.draws.rotor_speed_max.support()[0])  # <= every run's Ω_max
        self.g_ref = scaled_geometry(g, (w_ref / w_af) ** 2)
        self.thrust = af.hover_thrust
        lo = np.asarray(d.rotor_speed_min, dtype=float)
        hi = np.asarray(d.rotor_speed_max, dtype=float)
        self.lo, self.hi = lo, hi
        self.s = (hi / w_ref) ** 2  # (B,) >= 1
        self.speed_scale = hi / w_ref  # reference-allocator speeds → the run's speeds
        self.q = lo / hi  # Ω_min/Ω_max per run: one reference allocator per distinct value
        self._alloc: dict[float, RotorAllocator] = {}
        P = build_params(self.g_ref, 0.0, w_ref, cfg.airmode)  # the mix and scales do not depend on the limits
        mix = np.asarray(P[P_HEADER + n:P_HEADER + 5 * n]).reshape(n, 4)
        self.m_roll, self.m_pitch, self.m_yaw, self.m_thrust = (mix[:, j:j + 1].copy()
                                                                for j in (MIX_ROLL, MIX_PITCH, MIX_YAW, MIX_THRUST))
        self.sc_roll, self.sc_pitch, self.sc_yaw, self.sc_thrust = (P[P_SCALE_ROLL], P[P_SCALE_PITCH],
                                                                    P[P_SCALE_YAW], P[P_SCALE_THRUST])
        a_min = (lo / hi) ** 2
        margin = 1e-9 * (1.0 - a_min)  # strictly inside: no doubt that the desaturation would do nothing
        self.a_lo_in, self.a_hi_in = a_min + margin, 1.0 - margin
        self.th_s = self.thrust / self.s  # (B,) the thrust demand in the reference allocator's units
        self.cz = -self.th_s * self.sc_thrust
        self.v = np.empty((n, B))
        self.a = np.empty((n, B))
        self.tq_s = np.empty((B, 3))
        self.no_sat = np.zeros(B, dtype=bool)

    def allocator(self, q: float) -> RotorAllocator:
        """The reference allocator for runs with Ω_min/Ω_max = q (built on first use)."""
        al = self._alloc.get(q)
        if al is None:
            al = self._alloc[q] = RotorAllocator(self.g_ref, q * self.w_ref, self.w_ref, self.airmode)
        return al

    def hover_speed(self) -> np.ndarray:
        """Rotor speeds (rad/s, (n,)) that realise hover thrust with zero torque (the lag's start)."""
        return self.forward.allocate(self.thrust, np.zeros(3)).rotor_speed

    def apply(self, u_cmd: np.ndarray, rotors: GeneralRotorLagStage | None) -> tuple[np.ndarray, np.ndarray]:
        """Torque demand (B, 3), N·m → (torque applied to the plant (B, 3), N·m; saturated (B,))."""
        tq_s, v, a = self.tq_s, self.v, self.a
        # the allocator's sanitising (non-finite → 0, ±DEMAND_LIMIT), then the reference units
        np.clip(np.where(np.isfinite(u_cmd), u_cmd, 0.0), -DEMAND_LIMIT, DEMAND_LIMIT, out=tq_s)
        tq_s /= self.s[:, None]
        cr, cp, cy = tq_s[:, 0] * self.sc_roll, tq_s[:, 1] * self.sc_pitch, tq_s[:, 2] * self.sc_yaw
        np.add(self.m_roll * cr + self.m_pitch * cp, self.m_thrust * self.cz, out=v)  # without yaw
        np.add(v, self.m_yaw * cy, out=a)  # the full mix
        inside = ((v.min(axis=0) >= self.a_lo_in) & (v.max(axis=0) <= self.a_hi_in)
                  & (a.min(axis=0) >= self.a_lo_in) & (a.max(axis=0) <= self.a_hi_in))
        w_cmd = rotors.w_cmd if rotors is not None else np.empty_like(a)
        np.clip(self.hi * np.sqrt(np.maximum(a, 0.0)), self.lo, self.hi, out=w_cmd)
        sat = self.no_sat
        if not inside.all():
            sat = self.no_sat.copy()
            out = np.flatnonzero(~inside)
            qs = self.q[out]
            for q in np.unique(qs):
                idx = out[qs == q]
                al = self.allocator(float(q)).allocate(self.th_s[idx], tq_s[idx])
                w = np.clip(al.rotor_speed * self.speed_scale[idx, None], self.lo[idx, None], self.hi[idx, None])
                w_cmd[:, idx] = w.T
                sat[idx] = al.saturated
        if rotors is not None:
            return rotors.torque(), sat
        return self.forward.forward(w_cmd.T)[1], sat
