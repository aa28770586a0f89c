"""Attitude references: the paper's section IV trajectories and a setpoint filter.

Pure numpy, time passed in. Angles rad, rates rad/s, accelerations rad/s²,
jerks rad/s³; arrays ordered (roll, pitch, yaw).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from attctl.laws import Reference
from attctl.model import wrap_angle


def paper_trajectory(t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Section IV references and their first three derivatives at time t (s).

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


def paper_reference(t: float) -> Reference:
    """The section IV reference at time t (s) as a `Reference`."""
    ang, rate, acc, _ = paper_trajectory(t)
    return Reference(ang, rate, acc)


def level_reference(yaw: float = 0.0) -> Reference:
    """Level attitude (φ = θ = 0) at a fixed yaw (rad), at rest."""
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


class SetpointFilter:
    """Third-order reference filter turning step or sparse setpoints into smooth (ξ_d, ξ̇_d, ξ̈_d).

    Per axis, the linear prototype is three poles at −ω_n:
        ξ⃛_d = ω_n³ (r − ξ_d) + 3 ω_n² (r_ff − ξ̇_d) − 3 ω_n ξ̈_d
    where r is the setpoint and r_ff its rate feed-forward (0 unless given). The
    rate and acceleration states are clamped to their limits, so a large step is
    flown at bounded rate and acceleration; the acceleration stays continuous.
    The error r − ξ_d is wrapped to (−π, π] so a yaw setpoint crossing ±π takes the
    short way; ξ_d itself is kept wrapped.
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
        # Integrate in a few sub-steps so that the filter is stable for any ω_n·dt
        # the configuration allows (semi-implicit Euler is stable for ω_n·h ≲ 0.5).
        n = max(1, int(np.ceil(wn * dt / 0.25)))
        h = dt / n
        ang, rate, acc = self.angle, self.rate, self.accel
        for _ in range(n):
            err = wrap_angle(np.asarray(target, dtype=float) - ang)
            jerk = wn**3 * err + 3 * wn**2 * (ff - rate) - 3 * wn * acc
            # The acceleration bound shrinks to 0 as the rate nears its limit,
            # |ξ̈_d| ≤ 3 ω_n (rate_limit ∓ ξ̇_d), so ξ̈_d stays continuous (cutting it to 0 only
            # once the limit is hit made it jump by up to accel_limit in one step).
            hi = np.clip(3.0 * wn * (p.rate_limit - rate), -p.accel_limit, p.accel_limit)
            lo = np.clip(-3.0 * wn * (p.rate_limit + rate), -p.accel_limit, p.accel_limit)
            acc = np.clip(acc + h * jerk, lo, hi)
            rate = np.clip(rate + h * acc, -p.rate_limit, p.rate_limit)
            ang = wrap_angle(ang + h * rate)
        self.angle, self.rate, self.accel = ang, rate, acc
        return Reference(ang.copy(), rate.copy(), acc.copy())
