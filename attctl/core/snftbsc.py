"""SNFTBSC: attctl's own law — smooth non-singular finite-time backstepping with an extended-state observer.

The paper's NFTBSC (eqs. 11, 14) has two weaknesses our reproduction shows (docs/snftbsc.md):
its v term −k2 sig(z2)^a has an unbounded slope at z2 = 0, so a sampled controller chatters
at the sample rate; and it has no means to reject model error (inertia, drag), so it settles
to a band and fails the Monte Carlo spec in ~8 % of runs. SNFTBSC changes both, per axis:

    z1 = wrap(ξ − ξ_d)                                      (9, unchanged)
    α  = ξ̇_d − k1 φε(z1)                                    (replaces eq. 11)
    z2 = ω − α                                              (10, unchanged)
    α̇  = ξ̈_d − k1 φε′(z1) (ω − ξ̇_d)                        (analytic, as the paper's laws)
    u  = J (−f_ξ(ω) − d̂ + α̇ − z1 − k2 φε(z2))               (replaces eq. 14)

with the regularised power (smooth everywhere, odd, bounded slope)

    φε(z)  = z (z² + ε²)^((a−1)/2)           ≈ sig(z)^a for |z| ≫ ε,   ≈ ε^(a−1) z for |z| ≪ ε
    φε′(z) = (z² + ε²)^((a−3)/2) (a z² + ε²)  ≤ ε^(a−1)   (its maximum, at z = 0)

and a linear extended-state observer (ESO) of the lumped disturbance d in
ω̇ = u/J + f_ξ(ω) + d (model error, external torque), bandwidth ω_o (double pole at −ω_o),
explicit Euler on the control clock:

    e  = ω − ω̂,   ω̂ ← ω̂ + Δt (u_prev/J + f_ξ(ω) + d̂ + 2 ω_o e),   d̂ ← d̂ + Δt ω_o² e

(Δt = t − t_prev from the control clock; a repeated t does not advance it; the first step
after `reset()` starts at ω̂ = ω, d̂ = 0; |d̂| is kept ≤ D_HAT_LIMIT, a non-finite estimate
restarts the observer). ω_o = 0 turns the observer off (d̂ ≡ 0).

Stability (docs/snftbsc.md): with d̂ = d, V = ½ z1² + ½ z2² gives
V̇ = −k1 z1 φε(z1) − k2 z2 φε(z2) ≤ −k̄ V^s + M_ε with k̄ = 2^s min(k1, k2) (the paper's) and
M_ε = (k1 + k2) max_z (|z|^(2s) − z φε(z)) (`attctl.core.lyapunov.bound_M_smooth`): the
paper's Lemma 2 applies unchanged (practical finite-time convergence to V^s ≤ M_ε/((1−θ)k̄)
within T_s ≤ V0^(1−s)/(k̄ θ (1−s))), and inside |z| < ε the loop is exponentially stable.
The observer error d − d̂ enters as an input (ISS); its bound is observed, not proved.

Parameters (`LawParams`): k1, k2 (1/s), a = 2s − 1, ε = `smooth_eps` (rad for z1, rad/s for z2),
ω_o = `observer_bw` (rad/s). Array form `SNFTBSCLaw` (batches (..., 3)), scalar form
`ScalarSNFTBSCLaw` (tuples of three floats), the same arithmetic (tests/unit/test_twins.py).
"""

from __future__ import annotations

import math

import numpy as np

from attctl.core.angles import wrap_angle, wrap_angle_scalar
from attctl.core.laws import AttitudeState, LawOutput, LawParams, Reference
from attctl.core.model import Airframe, lumped_dynamics, lumped_dynamics_scalar

NAME = "snftbsc"
#: |d̂| bound, rad/s² (well above any attitude authority of a small quadrotor; a safety net for windup).
D_HAT_LIMIT = 1000.0
#: Longest control-clock step (s) the observer integrates in one go (a pause is not integrated over).
MAX_DT = 0.1


def smooth_power(z: np.ndarray, a: float, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """(φε(z), φε′(z)) of the module docstring, arrays."""
    r = z * z + eps * eps
    return z * r ** ((a - 1.0) / 2.0), r ** ((a - 3.0) / 2.0) * (a * z * z + eps * eps)


def smooth_power_scalar(z: float, a: float, eps: float) -> tuple[float, float]:
    """`smooth_power` on a float."""
    r = z * z + eps * eps
    return z * r ** ((a - 1.0) / 2.0), r ** ((a - 3.0) / 2.0) * (a * z * z + eps * eps)


class SNFTBSCLaw:
    """SNFTBSC, array form (broadcasts over leading batch axes; the observer state has the batch's shape)."""

    name = NAME

    def __init__(self, params: LawParams, airframe: Airframe) -> None:
        self.params = params
        self.airframe = airframe
        self._j = airframe.inertia_array
        self._drag = airframe.drag_array
        self.reset()

    def set_params(self, params: LawParams) -> None:
        """New gains from the next step on; the observer's estimates are kept."""
        self.params = params

    def reset(self) -> None:
        self.w_hat: np.ndarray | None = None
        self.d_hat: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None
        self._t_prev: float | None = None

    def _observe(self, t: float, rates: np.ndarray, f0: np.ndarray) -> np.ndarray:
        wo = self.params.observer_bw
        if self.w_hat is None or self._u_prev is None or self._t_prev is None or wo <= 0.0:
            self.w_hat, self.d_hat = rates.copy(), np.zeros_like(rates)
        else:
            dt = min(t - self._t_prev, MAX_DT)
            if dt > 0.0:
                e = rates - self.w_hat
                self.w_hat = self.w_hat + dt * (self._u_prev / self._j + f0 + self.d_hat + 2.0 * wo * e)
                d = np.clip(self.d_hat + dt * (wo * wo * e), -D_HAT_LIMIT, D_HAT_LIMIT)
                bad = ~np.isfinite(d) | ~np.isfinite(self.w_hat)
                self.d_hat = np.where(bad, 0.0, d)
                self.w_hat = np.where(bad, rates, self.w_hat)
        self._t_prev = t
        return self.d_hat  # type: ignore[return-value]

    def step(self, t: float, state: AttitudeState, ref: Reference) -> LawOutput:
        p = self.params
        a, k1, k2, eps = p.a, p.k1, p.k2, p.smooth_eps
        angles = np.asarray(state.angles, dtype=float)
        rates = np.asarray(state.rates, dtype=float)
        af = self.airframe
        f0 = lumped_dynamics(rates, self._j, self._drag, af.rotor_inertia, af.residual_rotor_speed)
        with np.errstate(all="ignore"):
            d_hat = self._observe(t, rates, f0)
            z1 = wrap_angle(angles - np.asarray(ref.angle, dtype=float))
            phi, dphi = smooth_power(z1, a, eps)
            rr = np.asarray(ref.rate, dtype=float)
            z2 = rates - (rr - k1 * phi)
            adot = np.asarray(ref.accel, dtype=float) - k1 * dphi * (rates - rr)
            psi, _ = smooth_power(z2, a, eps)
            u = self._j * (-f0 - d_hat + adot + (-z1 - k2 * psi))
        self._u_prev = u
        return LawOutput(u, z1, z2)


class ScalarSNFTBSCLaw:
    """`SNFTBSCLaw` for one vehicle on floats."""

    name = NAME

    def __init__(self, params: LawParams, airframe: Airframe) -> None:
        self.airframe = airframe
        self.set_params(params)
        self._j = tuple(float(v) for v in airframe.inertia)
        self._drag = tuple(float(v) for v in airframe.drag)
        self._jr_or = float(np.asarray(airframe.rotor_inertia) * np.asarray(airframe.residual_rotor_speed))
        self.reset()

    def set_params(self, params: LawParams) -> None:
        """New gains from the next step on; the observer's estimates are kept."""
        self.params = params
        self._a, self._k1, self._k2 = params.a, float(params.k1), float(params.k2)
        self._eps, self._wo = float(params.smooth_eps), float(params.observer_bw)

    def reset(self) -> None:
        self.w_hat: list[float] | None = None
        self.d_hat = [0.0, 0.0, 0.0]
        self._u_prev: tuple[float, float, float] | None = None
        self._t_prev: float | None = None

    def _observe(self, t: float, rates: tuple[float, float, float], f0: tuple[float, float, float]) -> list[float]:
        wo = self._wo
        if self.w_hat is None or self._u_prev is None or self._t_prev is None or wo <= 0.0:
            self.w_hat, self.d_hat = list(rates), [0.0, 0.0, 0.0]
        else:
            dt = min(t - self._t_prev, MAX_DT)
            if dt > 0.0:
                j, u, wh, dh = self._j, self._u_prev, self.w_hat, self.d_hat
                for i in range(3):
                    e = rates[i] - wh[i]
                    w = wh[i] + dt * (u[i] / j[i] + f0[i] + dh[i] + 2.0 * wo * e)
                    d = dh[i] + dt * (wo * wo * e)
                    d = -D_HAT_LIMIT if d < -D_HAT_LIMIT else (D_HAT_LIMIT if d > D_HAT_LIMIT else d)
                    if math.isfinite(d) and math.isfinite(w):
                        wh[i], dh[i] = w, d
                    else:
                        wh[i], dh[i] = rates[i], 0.0
        self._t_prev = t
        return self.d_hat

    def step(self, t: float, state: AttitudeState, ref: Reference) -> LawOutput:
        a, k1, k2, eps = self._a, self._k1, self._k2, self._eps
        angles, rates = state
        p, q, r = float(rates[0]), float(rates[1]), float(rates[2])
        f0 = lumped_dynamics_scalar(p, q, r, self._j, self._drag, self._jr_or)  # type: ignore[arg-type]
        dh = self._observe(t, (p, q, r), f0)
        z1, z2, u = [], [], []
        for i, w in enumerate((p, q, r)):
            z = wrap_angle_scalar(float(angles[i]) - float(ref.angle[i]))
            phi, dphi = smooth_power_scalar(z, a, eps)
            rr = float(ref.rate[i])
            zz = w - (rr - k1 * phi)
            adot = float(ref.accel[i]) - k1 * dphi * (w - rr)
            psi, _ = smooth_power_scalar(zz, a, eps)
            u.append(self._j[i] * (-f0[i] - dh[i] + adot + (-z - k2 * psi)))
            z1.append(z)
            z2.append(zz)
        out = (u[0], u[1], u[2])
        self._u_prev = out
        return LawOutput(out, (z1[0], z1[1], z1[2]), (z2[0], z2[1], z2[2]))
