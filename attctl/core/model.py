"""Airframe parameters and the paper's lumped attitude dynamics f_ξ (eqs. 1–3, 8).

Pure, no I/O. The array form accepts arrays whose last axis is the channel axis
(roll, pitch, yaw) so that one code serves one vehicle or a batch (Monte Carlo);
parameters broadcast against the state. The scalar form is the same arithmetic on
floats (daemon tick, SITL step).

Frames: body FRD; angles are Euler ZYX (roll φ, pitch θ, yaw ψ) of body w.r.t.
NED. In the paper model the body rates are taken equal to the Euler rates
(p = φ̇, q = θ̇, r = ψ̇).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from attctl.core.geometry import Geometry, preset

GRAVITY = 9.80665  # m/s²


@dataclass(frozen=True)
class Airframe:
    """Rotational model of a quadrotor (section II, eqs. 1–4).

    Attributes:
        inertia: principal moments (Jxx, Jyy, Jzz) in kg·m².
        drag: aerodynamic drag coefficients (k4, k5, k6) in N·m·s² (torque k·ω²).
        rotor_inertia: Jr, rotor inertia in kg·m².
        residual_rotor_speed: Ω_r in rad/s, the constant used by the paper model.
        mass: vehicle mass in kg (hover thrust u1 = m·g).
        arm_length: l of eq. (4), centre to rotor axis, in m.
        thrust_coeff: c of eq. (4), thrust per squared rotor speed, N·s².
        yaw_ratio: b of eq. (4), yaw reaction torque per unit thrust, in m.
        rotor_speed_min / rotor_speed_max: bounds of Ω_i in rad/s.
        geometry: the rotors (attctl.core.geometry); None: the paper's eq. (4) '+' layout built from
            arm_length, thrust_coeff·Ω_max² and yaw_ratio (`rotors`).
    """

    inertia: tuple[float, float, float] = (3.83e-3, 3.67e-3, 7.32e-3)
    drag: tuple[float, float, float] = (5.567e-4, 5.567e-4, 6.354e-4)
    rotor_inertia: float = 6.0e-5
    residual_rotor_speed: float = 10.0
    mass: float = 0.52
    arm_length: float = 0.232
    thrust_coeff: float = 3.13e-5
    yaw_ratio: float = 7.5e-7 / 3.13e-5
    rotor_speed_min: float = 0.0
    rotor_speed_max: float = 400.0
    geometry: Geometry | None = None

    @property
    def rotors(self) -> Geometry:
        """The rotor geometry: `geometry`, or eq. (4)'s '+' layout (preset paper_plus) when None."""
        return self.geometry if self.geometry is not None else self._paper_plus()

    @property
    def is_paper_plus(self) -> bool:
        """Whether the rotors are eq. (4)'s layout of this airframe's l, c, b (Mixer / ScalarMixer apply)."""
        return self.geometry is None or self.geometry == self._paper_plus()

    def _paper_plus(self) -> Geometry:
        return preset("paper_plus", self.arm_length, self.thrust_coeff * self.rotor_speed_max ** 2, self.yaw_ratio)

    @property
    def inertia_array(self) -> np.ndarray:
        """(Jxx, Jyy, Jzz) as an array, kg·m²."""
        return np.asarray(self.inertia, dtype=float)

    @property
    def drag_array(self) -> np.ndarray:
        """(k4, k5, k6) as an array, N·m·s²."""
        return np.asarray(self.drag, dtype=float)

    @property
    def hover_thrust(self) -> float:
        """Collective thrust u1 = m·g that holds altitude at level attitude, N."""
        return self.mass * GRAVITY

    @property
    def max_thrust(self) -> float:
        """Collective thrust with every rotor at Ω_max, N (eq. 4, first row; Σ ct_i of the rotors)."""
        if self.geometry is None:
            return 4.0 * self.thrust_coeff * self.rotor_speed_max**2
        return float(sum(r.ct for r in self.geometry.rotors))


def lumped_dynamics(
    rates: np.ndarray,
    inertia: np.ndarray,
    drag: np.ndarray,
    rotor_inertia: float | np.ndarray,
    residual_rotor_speed: float | np.ndarray,
    signed_drag: bool = False,
) -> np.ndarray:
    """f_ξ of eq. (8), exactly as printed in eqs. (1)–(3), in rad/s².

    f_φ = [q r (Jyy − Jzz) − k4 p² − Jr q Ω_r] / Jxx
    f_θ = [p r (Jzz − Jxx) − k5 q² + Jr p Ω_r] / Jyy
    f_ψ = [p q (Jxx − Jyy) − k6 r²] / Jzz

    Args:
        rates: (..., 3) body rates [p, q, r] in rad/s.
        inertia: (..., 3) [Jxx, Jyy, Jzz] in kg·m².
        drag: (..., 3) [k4, k5, k6] in N·m·s².
        rotor_inertia: Jr in kg·m² (scalar or (...,)).
        residual_rotor_speed: Ω_r in rad/s (scalar or (...,)).
        signed_drag: use k·ω|ω| (physically opposing drag) instead of the
            printed k·ω². Off by default: the paper model keeps the printed form.
    """
    rates = np.asarray(rates, dtype=float)
    inertia = np.asarray(inertia, dtype=float)
    p, q, r = rates[..., 0], rates[..., 1], rates[..., 2]
    jx, jy, jz = inertia[..., 0], inertia[..., 1], inertia[..., 2]
    d = np.multiply(drag, rates)
    d *= np.abs(rates) if signed_drag else rates  # k·ω|ω| or k·ω²
    jr_or = np.asarray(rotor_inertia) * np.asarray(residual_rotor_speed)
    shape = rates.shape if inertia.shape == rates.shape[-1:] else np.broadcast_shapes(rates.shape, inertia.shape)
    out = np.empty(shape, dtype=float)
    # out[..., i] = (the printed formula), evaluated in place, in its order: ((a·b)·c − d) ∓ e, then / J
    o0, o1, o2 = out[..., 0], out[..., 1], out[..., 2]
    np.multiply(q, r, out=o0)
    o0 *= jy - jz
    o0 -= d[..., 0]
    o0 -= jr_or * q
    o0 /= jx
    np.multiply(p, r, out=o1)
    o1 *= jz - jx
    o1 -= d[..., 1]
    o1 += jr_or * p
    o1 /= jy
    np.multiply(p, q, out=o2)
    o2 *= jx - jy
    o2 -= d[..., 2]
    o2 /= jz
    return out


def lumped_dynamics_scalar(p: float, q: float, r: float, inertia: tuple[float, float, float],
                           drag: tuple[float, float, float], jr_or: float,
                           signed_drag: bool = False) -> tuple[float, float, float]:
    """`lumped_dynamics` for one vehicle on floats: body rates p, q, r (rad/s), inertia (kg·m²),
    drag (N·m·s²), jr_or = Jr·Ω_r (kg·m²/s) → (f_φ, f_θ, f_ψ) rad/s²."""
    jx, jy, jz = inertia
    k4, k5, k6 = drag
    if signed_drag:
        d0, d1, d2 = k4 * p * abs(p), k5 * q * abs(q), k6 * r * abs(r)
    else:
        d0, d1, d2 = k4 * p * p, k5 * q * q, k6 * r * r
    return ((q * r * (jy - jz) - d0 - jr_or * q) / jx,
            (p * r * (jz - jx) - d1 + jr_or * p) / jy,
            (p * q * (jx - jy) - d2) / jz)


def residual_from_rotors(rotor_speed: np.ndarray) -> np.ndarray:
    """Ω_r = Ω1 − Ω2 + Ω3 − Ω4 (rad/s) with the spin directions of eq. (4); (..., 4) → (...)."""
    w = np.asarray(rotor_speed, dtype=float)
    return w[..., 0] - w[..., 1] + w[..., 2] - w[..., 3]


def residual_from_rotors_scalar(w1: float, w2: float, w3: float, w4: float) -> float:
    """`residual_from_rotors` on floats, rad/s."""
    return w1 - w2 + w3 - w4
