"""Eq. (4) control allocation with sequential desaturation.

    [u1 u2 u3 u4]ᵀ = M · [cΩ1² cΩ2² cΩ3² cΩ4²]ᵀ,
    M = [[1, 1, 1, 1], [0, l, 0, −l], [−l, 0, l, 0], [−b, b, −b, b]]

u1 total thrust (N), u2..u4 roll/pitch/yaw torques (N·m), l the arm length
(m), b the yaw-torque-to-thrust ratio (m), c the thrust coefficient (N·s²).
Geometry this implies (body FRD, "+" frame): rotor 1 aft, 2 left, 3 front,
4 right; rotors 1 and 3 produce −b·T of yaw torque (spin one way), 2 and 4 +b·T.

Allocation inverts M for the per-rotor thrusts T_i = cΩ_i² and bounds them to
[cΩ_min², cΩ_max²]. When the demand does not fit, authority is given up in
this order (as PX4's sequential desaturation does): collective thrust first,
then yaw, then roll and pitch together (scaled, keeping their ratio). So roll
and pitch are kept first, then yaw, then thrust.

Pure numpy; all functions broadcast over a leading batch axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Demands larger than this (N or N·m) are treated as this: it keeps the
#: arithmetic finite for absurd inputs and is far beyond any airframe.
DEMAND_LIMIT = 1e6


def effectiveness(arm_length: float, yaw_ratio: float) -> np.ndarray:
    """M of eq. (4): maps per-rotor thrusts (N) to [u1 N, u2 u3 u4 N·m]."""
    el, b = arm_length, yaw_ratio
    return np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            [0.0, el, 0.0, -el],
            [-el, 0.0, el, 0.0],
            [-b, b, -b, b],
        ]
    )


@dataclass(frozen=True)
class Allocation:
    """Result of one allocation.

    rotor_speed: Ω_i (rad/s), (..., 4), within [Ω_min, Ω_max], finite.
    thrust_cmd / torque_cmd: the demand (N, N·m), non-finite entries replaced by 0.
    thrust / torque: what the rotor speeds realise (N, N·m).
    saturated: (...,) bool, True when anything of the demand was given up.
    """

    rotor_speed: np.ndarray
    thrust_cmd: np.ndarray
    torque_cmd: np.ndarray
    thrust: np.ndarray
    torque: np.ndarray
    saturated: np.ndarray


class Mixer:
    """Eq. (4) effectiveness and its bounded inverse for one airframe."""

    def __init__(
        self,
        arm_length: float,
        thrust_coeff: float,
        yaw_ratio: float,
        rotor_speed_min: float | np.ndarray,
        rotor_speed_max: float | np.ndarray,
    ) -> None:
        """rotor_speed_min/max (rad/s) are scalars, or arrays (...,) broadcasting over the
        batch axis of the demands (per-vehicle limits, e.g. Monte Carlo draws)."""
        self.c = float(thrust_coeff)
        self.M = effectiveness(arm_length, yaw_ratio)
        self.M_inv = np.linalg.inv(self.M)
        if np.ndim(rotor_speed_min) == 0 and np.ndim(rotor_speed_max) == 0:
            if not (0 <= rotor_speed_min < rotor_speed_max):
                raise ValueError("need 0 <= rotor_speed_min < rotor_speed_max")
            self.rotor_speed_min = float(rotor_speed_min)
            self.rotor_speed_max = float(rotor_speed_max)
            self.t_min = self.c * rotor_speed_min**2
            self.t_max = self.c * rotor_speed_max**2
        else:
            w_min = np.asarray(rotor_speed_min, dtype=float)
            w_max = np.asarray(rotor_speed_max, dtype=float)
            if not np.all((w_min >= 0) & (w_min < w_max)):
                raise ValueError("need 0 <= rotor_speed_min < rotor_speed_max (every element)")
            self.rotor_speed_min = w_min
            self.rotor_speed_max = w_max
            self.t_min = self.c * w_min**2
            self.t_max = self.c * w_max**2
        # Per-rotor thrust contributions of unit roll, pitch and yaw torque (zero sum).
        self._rp = self.M_inv[:, 1:3]  # (4, 2)
        self._y = self.M_inv[:, 3]  # (4,)
        # Rotor pairs (i, j) for the spread constraint of the yaw step.
        ii, jj = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
        mask = ii != jj
        self._pi, self._pj = ii[mask], jj[mask]

    def forward(self, rotor_speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (4) forward: Ω (rad/s, (...,4)) → (u1 N, [u2,u3,u4] N·m)."""
        w = np.asarray(rotor_speed, dtype=float)
        u = (self.c * w * w) @ self.M.T
        return u[..., 0], u[..., 1:]

    def allocate(self, thrust: np.ndarray | float, torque: np.ndarray) -> Allocation:
        """Rotor speeds for a demand of collective thrust (N) and torques [u2,u3,u4] (N·m)."""
        thrust = np.asarray(thrust, dtype=float)
        torque = np.asarray(torque, dtype=float)
        thrust = np.clip(np.where(np.isfinite(thrust), thrust, 0.0), 0.0, DEMAND_LIMIT)
        torque = np.clip(np.where(np.isfinite(torque), torque, 0.0), -DEMAND_LIMIT, DEMAND_LIMIT)
        span = self.t_max - self.t_min
        eps = 1e-12 * np.maximum(1.0, span)
        # Per-rotor forms of the bounds: scalars, or (..., 1) for per-vehicle limits.
        span_r = np.asarray(span)[..., None]
        t_min_r = np.asarray(self.t_min)[..., None]
        t_max_r = np.asarray(self.t_max)[..., None]

        # 1. roll/pitch: their zero-sum per-rotor contribution must fit in the range.
        d_rp = torque[..., :2] @ self._rp.T  # (..., 4)
        spread_rp = d_rp.max(axis=-1) - d_rp.min(axis=-1)
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # discarded branch of where
            scale_rp = np.where(spread_rp > span, span / np.maximum(spread_rp, 1e-300), 1.0)
        d_rp = d_rp * scale_rp[..., None]

        # 2. yaw: largest g in [0, 1] with spread(d_rp + g·d_y) <= span.
        d_y = torque[..., 2:3] * self._y  # (..., 4)
        a_diff = d_rp[..., self._pi] - d_rp[..., self._pj]
        b_diff = d_y[..., self._pi] - d_y[..., self._pj]
        pos = b_diff > 1e-300
        with np.errstate(over="ignore"):  # a huge ratio only means "no limit from this pair"
            g_pair = np.where(pos, (span_r - a_diff) / np.where(pos, b_diff, 1.0), np.inf)
        g = np.clip(g_pair.min(axis=-1), 0.0, 1.0)
        d = d_rp + g[..., None] * d_y

        # 3. collective: shift as close to u1/4 as the bounds allow.
        lo = self.t_min - d.min(axis=-1)
        hi = self.t_max - d.max(axis=-1)
        want = thrust / 4.0
        base = np.clip(want, lo, np.maximum(lo, hi))
        t_rotor = np.clip(base[..., None] + d, t_min_r, t_max_r)

        # sqrt(c·Ω²/c) can round a hair outside [Ω_min, Ω_max]: clip, and report what these
        # exact speeds realise (eq. 4 forward), so that torque == forward(rotor_speed).
        rotor_speed = np.clip(np.sqrt(t_rotor / self.c), np.asarray(self.rotor_speed_min)[..., None],
                              np.asarray(self.rotor_speed_max)[..., None])
        u = (self.c * rotor_speed * rotor_speed) @ self.M.T
        saturated = (scale_rp < 1.0) | (g < 1.0) | (np.abs(base - want) > eps)
        return Allocation(rotor_speed, thrust, torque, u[..., 0], u[..., 1:], saturated)
