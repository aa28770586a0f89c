"""Angles, attitude representations and Euler kinematics — array and scalar forms side by side.

Frames: body FRD w.r.t. NED; Euler angles are ZYX (roll φ, pitch θ, yaw ψ) in rad;
quaternions are unit, Hamilton, scalar first [w, x, y, z]; body rates [p, q, r] rad/s.

Every numeric here exists once per form: `name` works on numpy arrays (any leading
batch axes, last axis the components), `name_scalar` on Python floats for one vehicle
(the daemon's tick and the SITL's step, where a numpy call costs more than the maths).
tests/unit/test_twins.py checks each pair on the same (hostile) inputs.
"""

from __future__ import annotations

import math

import numpy as np

_PI = math.pi
_TAU = 2.0 * math.pi

# ---------------------------------------------------------------------------
# Wrapping to (−π, π]
# ---------------------------------------------------------------------------


def wrap_angle(x: np.ndarray | float, out: np.ndarray | None = None) -> np.ndarray:
    """Wrap angles (rad) to (−π, π]; NaN and ±inf give NaN. `out` (same shape, float) is filled in place.

    y = (x + π) mod 2π − π. When every x + π already lies in [0, 2π) (the usual case: errors near
    zero), the mod is the identity (fmod is exact, and numpy's mod of +0 is +0), so it is skipped:
    same bits, ~10× cheaper (float mod is the slowest ufunc on the Monte Carlo path)."""
    if out is None:
        y = np.array(x, dtype=float)
        y += _PI
    else:
        y = np.add(x, _PI, out=out)
    if y.size and not (y.min() >= 0.0 and y.max() < _TAU):  # NaN fails both: the full path
        np.mod(y, _TAU, out=y)
    y -= _PI
    if y.size and not y.min() > -_PI:  # (NaN too)
        np.copyto(y, _PI, where=(y == -_PI))
    return y


def wrap_angle_scalar(x: float) -> float:
    """`wrap_angle` for one float, rad → (−π, π]."""
    y = (x + _PI) % _TAU - _PI
    return _PI if y == -_PI else y


# ---------------------------------------------------------------------------
# Quaternion <-> Euler ZYX
# ---------------------------------------------------------------------------


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """Unit quaternion [w, x, y, z] (..., 4) → Euler ZYX [φ, θ, ψ] rad (..., 3); θ clamped to [−π/2, π/2]."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_to_euler_scalar(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """`quat_to_euler` on floats: (φ, θ, ψ) rad."""
    s = 2.0 * (w * y - z * x)
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    return (math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)), math.asin(s),
            math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def euler_to_quat(euler: np.ndarray) -> np.ndarray:
    """Euler ZYX [φ, θ, ψ] rad (..., 3) → unit quaternion [w, x, y, z] (..., 4)."""
    e = np.asarray(euler, dtype=float)
    cr, sr = np.cos(0.5 * e[..., 0]), np.sin(0.5 * e[..., 0])
    cp, sp = np.cos(0.5 * e[..., 1]), np.sin(0.5 * e[..., 1])
    cy, sy = np.cos(0.5 * e[..., 2]), np.sin(0.5 * e[..., 2])
    return np.stack([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ], axis=-1)


def euler_to_quat_scalar(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """`euler_to_quat` on floats: (w, x, y, z)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (..., 4) scalar-first quaternions."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_multiply_scalar(a: tuple[float, float, float, float],
                         b: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """Hamilton product a ⊗ b of two scalar-first quaternions (w, x, y, z); `quat_multiply`'s scalar twin."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """Rotation matrix R (..., 3, 3) taking body FRD vectors to NED for unit quaternion q (..., 4)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


# ---------------------------------------------------------------------------
# Euler kinematics: η̇ = W(η) ω, η̈ = Ẇ ω + W ω̇
# ---------------------------------------------------------------------------
#
#   W = [[1, sφ tθ, cφ tθ], [0, cφ, −sφ], [0, sφ/cθ, cφ/cθ]]
#   W⁻¹ = [[1, 0, −sθ], [0, cφ, sφ cθ], [0, −sφ, cφ cθ]]
#   Ẇ = ∂W/∂φ φ̇ + ∂W/∂θ θ̇
# Singular at θ = ±π/2: callers keep away from it (|cos θ| ≥ EULER_MIN_COS).

#: Below this |cos θ| the Euler-kinematics law falls back to the paper's p = φ̇ (W is near singular).
EULER_MIN_COS = 0.1


def euler_rates(angles: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """η̇ = W(η) ω: Euler ZYX rates (rad/s, (..., 3)) from angles (rad) and body rates (rad/s)."""
    angles = np.asarray(angles, dtype=float)
    rates = np.asarray(rates, dtype=float)
    sp, cp = np.sin(angles[..., 0]), np.cos(angles[..., 0])
    st, ct = np.sin(angles[..., 1]), np.cos(angles[..., 1])
    p, q, r = rates[..., 0], rates[..., 1], rates[..., 2]
    a = sp * q + cp * r
    return np.stack([p + st / ct * a, cp * q - sp * r, a / ct], axis=-1)


def euler_rates_scalar(angles: tuple[float, float, float],
                       rates: tuple[float, float, float]) -> tuple[float, float, float]:
    """`euler_rates` on floats."""
    sp, cp = math.sin(angles[0]), math.cos(angles[0])
    st, ct = math.sin(angles[1]), math.cos(angles[1])
    p, q, r = rates
    a = sp * q + cp * r
    return (p + st / ct * a, cp * q - sp * r, a / ct)


def body_accel(angles: np.ndarray, rates: np.ndarray, eta_dot: np.ndarray,
               eta_ddot: np.ndarray) -> np.ndarray:
    """ω̇ = W⁻¹ (η̈ − Ẇ ω): the body angular acceleration (rad/s², (..., 3)) that realises the Euler
    acceleration η̈ (rad/s²) at angles η (rad), body rates ω and Euler rates η̇ = W ω (rad/s)."""
    angles = np.asarray(angles, dtype=float)
    sp, cp = np.sin(angles[..., 0]), np.cos(angles[..., 0])
    st, ct = np.sin(angles[..., 1]), np.cos(angles[..., 1])
    q, r = rates[..., 1], rates[..., 2]
    dphi, dth = eta_dot[..., 0], eta_dot[..., 1]
    tt, c2 = st / ct, ct * ct
    # Ẇ ω (the first column of Ẇ is zero, so p drops out)
    g0 = (cp * tt * dphi + sp / c2 * dth) * q + (-sp * tt * dphi + cp / c2 * dth) * r
    g1 = -sp * dphi * q - cp * dphi * r
    g2 = (cp / ct * dphi + sp * st / c2 * dth) * q + (-sp / ct * dphi + cp * st / c2 * dth) * r
    v0, v1, v2 = eta_ddot[..., 0] - g0, eta_ddot[..., 1] - g1, eta_ddot[..., 2] - g2
    return np.stack([v0 - st * v2, cp * v1 + sp * ct * v2, -sp * v1 + cp * ct * v2], axis=-1)


def body_accel_scalar(angles: tuple[float, float, float], rates: tuple[float, float, float],
                      eta_dot: tuple[float, float, float],
                      eta_ddot: tuple[float, float, float]) -> tuple[float, float, float]:
    """`body_accel` on floats."""
    sp, cp = math.sin(angles[0]), math.cos(angles[0])
    st, ct = math.sin(angles[1]), math.cos(angles[1])
    q, r = rates[1], rates[2]
    dphi, dth = eta_dot[0], eta_dot[1]
    tt, c2 = st / ct, ct * ct
    g0 = (cp * tt * dphi + sp / c2 * dth) * q + (-sp * tt * dphi + cp / c2 * dth) * r
    g1 = -sp * dphi * q - cp * dphi * r
    g2 = (cp / ct * dphi + sp * st / c2 * dth) * q + (-sp / ct * dphi + cp * st / c2 * dth) * r
    v0, v1, v2 = eta_ddot[0] - g0, eta_ddot[1] - g1, eta_ddot[2] - g2
    return (v0 - st * v2, cp * v1 + sp * ct * v2, -sp * v1 + cp * ct * v2)
