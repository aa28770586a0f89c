"""Airframe parameters and the paper's lumped attitude dynamics f_ξ (eqs. 1–3, 8).

Pure numpy, no I/O. Every function accepts arrays whose last axis is the
channel axis (roll, pitch, yaw) so that the same code serves one vehicle or a
batch of vehicles (Monte Carlo); parameters broadcast against the state.

Frames: body FRD; angles are Euler ZYX (roll φ, pitch θ, yaw ψ) of body w.r.t.
NED. In the paper model the body rates are taken equal to the Euler rates
(p = φ̇, q = θ̇, r = ψ̇).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    p, q, r = rates[..., 0], rates[..., 1], rates[..., 2]
    jx, jy, jz = inertia[..., 0], inertia[..., 1], inertia[..., 2]
    if signed_drag:
        d = drag * rates * np.abs(rates)
    else:
        d = drag * rates * rates
    jr_or = np.asarray(rotor_inertia) * np.asarray(residual_rotor_speed)
    out = np.empty(np.broadcast_shapes(rates.shape, np.shape(inertia)), dtype=float)
    out[..., 0] = (q * r * (jy - jz) - d[..., 0] - jr_or * q) / jx
    out[..., 1] = (p * r * (jz - jx) - d[..., 1] + jr_or * p) / jy
    out[..., 2] = (p * q * (jx - jy) - d[..., 2]) / jz
    return out


def residual_from_rotors(rotor_speed: np.ndarray) -> np.ndarray:
    """Ω_r = Ω1 − Ω2 + Ω3 − Ω4 (rad/s) with the spin directions of eq. (4)."""
    w = np.asarray(rotor_speed, dtype=float)
    return w[..., 0] - w[..., 1] + w[..., 2] - w[..., 3]


def wrap_angle(x: np.ndarray | float) -> np.ndarray:
    """Wrap angles (rad) to (−π, π]."""
    y = np.mod(np.asarray(x, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(y == -np.pi, np.pi, y)


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """Unit quaternion [w, x, y, z] (body FRD w.r.t. NED) → Euler ZYX [φ, θ, ψ] in rad.

    θ is clamped to [−π/2, π/2]; broadcasts over leading axes.
    """
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def euler_to_quat(euler: np.ndarray) -> np.ndarray:
    """Euler ZYX [φ, θ, ψ] (rad) → unit quaternion [w, x, y, z] (body FRD w.r.t. NED)."""
    e = np.asarray(euler, dtype=float)
    cr, sr = np.cos(e[..., 0] / 2), np.sin(e[..., 0] / 2)
    cp, sp = np.cos(e[..., 1] / 2), np.sin(e[..., 1] / 2)
    cy, sy = np.cos(e[..., 2] / 2), np.sin(e[..., 2] / 2)
    return np.stack([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ], axis=-1)


def euler_rate_matrix(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """W(φ, θ) with η̇ = W ω (Euler ZYX rates from body rates) and its inverse, for one attitude (rad).

    W = [[1, sφ tθ, cφ tθ], [0, cφ, −sφ], [0, sφ/cθ, cφ/cθ]],  W⁻¹ = [[1, 0, −sθ], [0, cφ, sφ cθ], [0, −sφ, cφ cθ]].
    Singular at θ = ±π/2; callers keep away from it.
    """
    sp, cp = np.sin(angles[0]), np.cos(angles[0])
    st, ct = np.sin(angles[1]), np.cos(angles[1])
    tt = st / ct
    W = np.array([[1.0, sp * tt, cp * tt], [0.0, cp, -sp], [0.0, sp / ct, cp / ct]])
    W_inv = np.array([[1.0, 0.0, -st], [0.0, cp, sp * ct], [0.0, -sp, cp * ct]])
    return W, W_inv


def euler_rate_matrix_dot(angles: np.ndarray, euler_rates: np.ndarray) -> np.ndarray:
    """Ẇ = ∂W/∂φ φ̇ + ∂W/∂θ θ̇ (1/s), so that η̈ = Ẇ ω + W ω̇."""
    sp, cp = np.sin(angles[0]), np.cos(angles[0])
    st, ct = np.sin(angles[1]), np.cos(angles[1])
    tt, c2 = st / ct, ct * ct
    dphi, dth = euler_rates[0], euler_rates[1]
    dW_dphi = np.array([[0.0, cp * tt, -sp * tt], [0.0, -sp, -cp], [0.0, cp / ct, -sp / ct]])
    dW_dth = np.array([[0.0, sp / c2, cp / c2], [0.0, 0.0, 0.0], [0.0, sp * st / c2, cp * st / c2]])
    return dW_dphi * dphi + dW_dth * dth
