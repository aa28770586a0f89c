"""Attitude references: the paper's section IV trajectories and a setpoint filter, array and scalar forms.

Pure, time passed in. Angles rad, rates rad/s, accelerations rad/s², jerks rad/s³;
vectors ordered (roll, pitch, yaw).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from attctl.core.angles import wrap_angle, wrap_angle_scalar
from attctl.core.laws import Reference, as_vec3

Vec3 = tuple[float, float, float]


def paper_trajectory(t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Section IV references and their first three derivatives at time t (s), unwrapped.

    φ_d = 2 sin t + cos 2t,  θ_d = 0.3 sin 0.8t,  ψ_d = 0.1 sin t + cos t.
    Returns (ξ_d, ξ̇_d, ξ̈_d, ξ⃛_d), each of shape t.shape + (3,).
    """
    t = np.asarray(t, dtype=float)
    s1, c1 = np.sin(t), np.cos(t)
    s2, c2 = np.sin(2 * t), np.cos(2 * t)
    s8, c8 = np.sin(0.8 * t), np.cos(0.8 * t)
    ang = np.stack([2 * s1 + c2, 0.3 * s8, 0.1 * s1 + c1], axis=-1)
    rate = np.stack([2 * c1 - 2 * s2, 0.24 * c8, 0.1 * c1 - s1], axis=-1)
    acc = np.stack([-2 * s1 - 4 * c2, -0.192 * s8, -0.1 * s1 - c1], axis=-1)
    jerk = np.stack([-2 * c1 + 8 * s2, -0.1536 * c8, -0.1 * c1 + s1], axis=-1)
    return ang, rate, acc, jerk


def paper_reference(t: float | np.ndarray) -> Reference:
    """The section IV reference at t (s) as a `Reference` of arrays, ξ_d wrapped to (−π, π]."""
    ang, rate, acc, _ = paper_trajectory(t)
    return Reference(wrap_angle(ang), rate, acc)


def paper_reference_scalar(t: float) -> Reference:
    """`paper_reference` on floats: a `Reference` of three tuples (ξ_d wrapped)."""
    s1, c1 = math.sin(t), math.cos(t)
    s2, c2 = math.sin(2 * t), math.cos(2 * t)
    s8, c8 = math.sin(0.8 * t), math.cos(0.8 * t)
    w = wrap_angle_scalar
    return Reference((w(2 * s1 + c2), w(0.3 * s8), w(0.1 * s1 + c1)),
                     (2 * c1 - 2 * s2, 0.24 * c8, 0.1 * c1 - s1),
                     (-2 * s1 - 4 * c2, -0.192 * s8, -0.1 * s1 - c1))


def level_reference(yaw: float = 0.0) -> Reference:
    """Level attitude (φ = θ = 0) at a fixed yaw (rad), at rest (array form)."""
    return Reference(np.array([0.0, 0.0, yaw]), np.zeros(3), np.zeros(3))


@dataclass(frozen=True)
class FilterParams:
    """Setpoint filter settings.

    bandwidth: ω_n of the triple pole, rad/s; rate_limit: |ξ̇_d| bound, rad/s;
    accel_limit: |ξ̈_d| bound, rad/s².
    """

    bandwidth: float = 8.0
    rate_limit: float = 6.0
    accel_limit: float = 60.0


def substeps(wn: float, dt: float) -> int:
    """Sub-steps that keep the semi-implicit Euler integration stable (ω_n·h ≤ 0.25)."""
    n = math.ceil(wn * dt / 0.25)
    return n if n > 1 else 1


class SetpointFilter:
    """Third-order reference filter turning step or sparse setpoints into smooth (ξ_d, ξ̇_d, ξ̈_d).

    Per axis, the linear prototype is three poles at −ω_n:
        ξ⃛_d = ω_n³ (r − ξ_d) + 3 ω_n² (r_ff − ξ̇_d) − 3 ω_n ξ̈_d
    where r is the setpoint and r_ff its rate feed-forward (0 unless given). The
    rate and acceleration states are clamped to their limits, so a large step is
    flown at bounded rate and acceleration; the acceleration stays continuous
    (|ξ̈_d| ≤ 3 ω_n (rate_limit ∓ ξ̇_d), shrinking to 0 as the rate nears its limit).
    The error r − ξ_d is wrapped to (−π, π] so a yaw setpoint crossing ±π takes the
    short way; ξ_d itself is kept wrapped. Array form; `ScalarFilter` is its twin.
    """

    def __init__(self, params: FilterParams, initial: np.ndarray | None = None) -> None:
        self.params = params
        self.angle = np.zeros(3) if initial is None else np.array(initial, dtype=float)
        self.rate = np.zeros(3)
        self.accel = np.zeros(3)

    def reset(self, angle: np.ndarray, rate: np.ndarray | None = None) -> None:
        """Restart from `angle` (rad) with `rate` (rad/s, default 0) and zero acceleration."""
        self.angle = np.array(angle, dtype=float)
        self.rate = np.zeros(3) if rate is None else np.array(rate, dtype=float)
        self.accel = np.zeros(3)

    def update(self, dt: float, target: np.ndarray, target_rate: np.ndarray | None = None) -> Reference:
        """Advance the filter by dt (s) towards `target` (rad) and return the new reference."""
        p = self.params
        wn = p.bandwidth
        ff = np.zeros(3) if target_rate is None else np.asarray(target_rate, dtype=float)
        ff = np.clip(ff, -p.rate_limit, p.rate_limit)
        n = substeps(wn, dt)
        h = dt / n
        ang, rate, acc = self.angle, self.rate, self.accel
        for _ in range(n):
            err = wrap_angle(np.asarray(target, dtype=float) - ang)
            jerk = wn**3 * err + 3 * wn**2 * (ff - rate) - 3 * wn * acc
            hi = np.clip(3.0 * wn * (p.rate_limit - rate), -p.accel_limit, p.accel_limit)
            lo = np.clip(-3.0 * wn * (p.rate_limit + rate), -p.accel_limit, p.accel_limit)
            acc = np.clip(acc + h * jerk, lo, hi)
            rate = np.clip(rate + h * acc, -p.rate_limit, p.rate_limit)
            ang = wrap_angle(ang + h * rate)
        self.angle, self.rate, self.accel = ang, rate, acc
        return Reference(ang.copy(), rate.copy(), acc.copy())


def filter_coefficients(p: FilterParams) -> tuple[float, ...]:
    """What `ScalarFilter` (and the compiled tick) integrate with: the array form's coefficients evaluated the
    same way — ω_n³, 3·ω_n², 3·ω_n, ±3.0·ω_n — then the rate limit (rad/s) and the accel limit (rad/s²)."""
    wn = p.bandwidth
    return (wn**3, 3 * wn**2, 3 * wn, 3.0 * wn, -3.0 * wn, p.rate_limit, p.accel_limit)


class ScalarFilter:
    """`SetpointFilter` for one vehicle on floats: same sub-steps, clamps and wrapping; `angle`,
    `rate`, `accel` are tuples of three floats and `update` returns a `Reference` of tuples."""

    def __init__(self, params: FilterParams, initial: Sequence[float] | None = None) -> None:
        self.params = params
        self.angle: Vec3 = (0.0, 0.0, 0.0) if initial is None else as_vec3(initial)
        self.rate: Vec3 = (0.0, 0.0, 0.0)
        self.accel: Vec3 = (0.0, 0.0, 0.0)

    def reset(self, angle: Sequence[float], rate: Sequence[float] | None = None) -> None:
        """Restart from `angle` (rad) with `rate` (rad/s, default 0) and zero acceleration."""
        self.angle = as_vec3(angle)
        self.rate = (0.0, 0.0, 0.0) if rate is None else as_vec3(rate)
        self.accel = (0.0, 0.0, 0.0)

    def update(self, dt: float, target: Sequence[float], target_rate: Sequence[float] | None = None) -> Reference:
        """Advance by dt (s) towards `target` (rad); returns (ξ_d rad, ξ̇_d rad/s, ξ̈_d rad/s²)."""
        p = self.params
        wn = p.bandwidth
        rl = p.rate_limit
        n = substeps(wn, dt)
        h = dt / n
        k = (*filter_coefficients(p), h, n)
        if target_rate is None:
            f0 = f1 = f2 = 0.0
        else:
            f0, f1, f2 = float(target_rate[0]), float(target_rate[1]), float(target_rate[2])
            f0 = -rl if f0 < -rl else (rl if f0 > rl else f0)
            f1 = -rl if f1 < -rl else (rl if f1 > rl else f1)
            f2 = -rl if f2 < -rl else (rl if f2 > rl else f2)
        (a0, a1, a2), (r0, r1, r2), (c0, c1, c2) = self.angle, self.rate, self.accel
        a0, r0, c0 = _filter_axis(k, float(target[0]), f0, a0, r0, c0)
        a1, r1, c1 = _filter_axis(k, float(target[1]), f1, a1, r1, c1)
        a2, r2, c2 = _filter_axis(k, float(target[2]), f2, a2, r2, c2)
        self.angle, self.rate, self.accel = (a0, a1, a2), (r0, r1, r2), (c0, c1, c2)
        return Reference(self.angle, self.rate, self.accel)


def _filter_axis(k: tuple, tg: float, ff: float, ang: float, rate: float, acc: float) -> tuple[float, float, float]:
    """`ScalarFilter.update` on one axis: n sub-steps of h (s) from (ang rad, rate rad/s, acc rad/s²) towards
    target tg (rad) with rate feed-forward ff (rad/s); `k` the coefficients `update` prepared."""
    c3, c2, c1, k_hi, k_lo, rl, al, h, n = k
    wrap = wrap_angle_scalar
    for _ in range(n):
        err = wrap(tg - ang)
        jerk = c3 * err + c2 * (ff - rate) - c1 * acc
        hi = k_hi * (rl - rate)
        hi = -al if hi < -al else (al if hi > al else hi)
        lo = k_lo * (rl + rate)
        lo = -al if lo < -al else (al if lo > al else lo)
        acc = acc + h * jerk
        acc = lo if acc < lo else (hi if acc > hi else acc)  # np.clip(x, lo, hi): max then min
        rate = rate + h * acc
        rate = -rl if rate < -rl else (rl if rate > rl else rate)
        ang = wrap(ang + h * rate)
    return ang, rate, acc
