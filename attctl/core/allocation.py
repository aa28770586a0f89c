"""Eq. (4) control allocation with sequential desaturation, array and scalar forms.

    [u1 u2 u3 u4]ᵀ = M · [cΩ1² cΩ2² cΩ3² cΩ4²]ᵀ,
    M = [[1, 1, 1, 1], [0, l, 0, −l], [−l, 0, l, 0], [−b, b, −b, b]]

u1 total thrust (N), u2..u4 roll/pitch/yaw torques (N·m), l the arm length
(m), b the yaw-torque-to-thrust ratio (m), c the thrust coefficient (N·s²).
Geometry this implies (body FRD, "+" frame): rotor 1 aft, 2 left, 3 front,
4 right; rotors 1 and 3 produce −b·T of yaw torque (spin one way), 2 and 4 +b·T.

The forward map (`wrench` / `wrench_scalar`) is written once per form, as
    u1 = T1 + T2 + T3 + T4,  u2 = l (T2 − T4),  u3 = l (T3 − T1),  u4 = b (T2 − T1 − T3 + T4).

Allocation inverts M for the per-rotor thrusts T_i = cΩ_i² and bounds them to
[cΩ_min², cΩ_max²]. When the demand does not fit, authority is given up in
this order (as PX4's sequential desaturation does): collective thrust first,
then yaw, then roll and pitch together (scaled, keeping their ratio). So roll
and pitch are kept first, then yaw, then thrust. Non-finite demands count as 0,
huge ones are clipped to ±DEMAND_LIMIT; the result is always finite.

`Mixer` (numpy, broadcasting over a batch axis, per-run limits allowed) and
`ScalarMixer` (one vehicle, floats) are the same arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from attctl.core.model import Airframe

#: Demands larger than this (N or N·m) are treated as this: it keeps the
#: arithmetic finite for absurd inputs and is far beyond any airframe.
DEMAND_LIMIT = 1e6

#: Entries of the inverse effectiveness smaller than this, relative to the largest entry of their
#: column, are set to exactly 0 (as PX4's ControlAllocationPseudoInverse clears the small elements of
#: its mix). A numerical inverse leaves ~1e-16 where the geometry has a zero (eq. (4)'s roll column on
#: rotors 1 and 3); that noise decided near-ties of the desaturation differently on CPUs whose matmul
#: rounds differently (FMA / SIMD width), moving a rotor's thrust by up to 0.5 %.
CLEAN_REL = 1e-9

#: Two rotors whose yaw contributions agree to this relative tolerance spin the same way: the yaw
#: step does not change their difference, so the pair puts no bound on yaw (|e_i − e_j| ≤
#: YAW_TIE_REL·(|e_i| + |e_j|) in every form of the yaw step).
YAW_TIE_REL = 1e-9

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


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


def clean_inverse(m_inv: np.ndarray) -> np.ndarray:
    """`m_inv` with every entry below CLEAN_REL × its column's largest magnitude set to exactly 0."""
    out = np.array(m_inv, dtype=float)
    col_max = np.abs(out).max(axis=0, keepdims=True)
    out[np.abs(out) <= CLEAN_REL * col_max] = 0.0
    return out


def wrench(thrusts: np.ndarray, arm_length: float, yaw_ratio: float,
           out: np.ndarray | None = None) -> np.ndarray:
    """Eq. (4) forward from per-rotor thrusts T (N, (..., 4)) to [u1 N, u2 u3 u4 N·m] (..., 4).

    `out` ((..., 4) float) is filled in place when given (no temporaries beyond numpy's own)."""
    T = np.asarray(thrusts, dtype=float)
    if out is None:
        out = np.empty(T.shape, dtype=float)
    t1, t2, t3, t4 = T[..., 0], T[..., 1], T[..., 2], T[..., 3]
    np.add(t1, t2, out=out[..., 0])
    out[..., 0] += t3
    out[..., 0] += t4
    np.subtract(t2, t4, out=out[..., 1])
    out[..., 1] *= arm_length
    np.subtract(t3, t1, out=out[..., 2])
    out[..., 2] *= arm_length
    np.subtract(t2, t1, out=out[..., 3])
    out[..., 3] -= t3
    out[..., 3] += t4
    out[..., 3] *= yaw_ratio
    return out


def wrench_scalar(t1: float, t2: float, t3: float, t4: float, arm_length: float,
                  yaw_ratio: float) -> tuple[float, Vec3]:
    """`wrench` on floats: (u1 N, (u2, u3, u4) N·m)."""
    return (t1 + t2 + t3 + t4,
            (arm_length * (t2 - t4), arm_length * (t3 - t1), yaw_ratio * (t2 - t1 - t3 + t4)))


def clean_demand(thrust: float, torque: Sequence[float], lim: float = DEMAND_LIMIT) -> Vec4:
    """A scalar demand made safe: (thrust N in [0, lim], τx, τy, τz N·m in [−lim, lim]), non-finite values 0."""
    isfinite = math.isfinite
    th = float(thrust)
    th = 0.0 if not isfinite(th) else (0.0 if th < 0.0 else (lim if th > lim else th))
    ur, up, uy = float(torque[0]), float(torque[1]), float(torque[2])
    ur = 0.0 if not isfinite(ur) else (-lim if ur < -lim else (lim if ur > lim else ur))
    up = 0.0 if not isfinite(up) else (-lim if up < -lim else (lim if up > lim else up))
    uy = 0.0 if not isfinite(uy) else (-lim if uy < -lim else (lim if uy > lim else uy))
    return th, ur, up, uy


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
    """Eq. (4) effectiveness and its bounded inverse for one airframe (array form)."""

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
        self.arm_length = float(arm_length)
        self.yaw_ratio = float(yaw_ratio)
        self.c = float(thrust_coeff)
        self.M = effectiveness(arm_length, yaw_ratio)
        self.M_inv = clean_inverse(np.linalg.inv(self.M))
        if np.ndim(rotor_speed_min) == 0 and np.ndim(rotor_speed_max) == 0:
            if not (0 <= rotor_speed_min < rotor_speed_max):
                raise ValueError("need 0 <= rotor_speed_min < rotor_speed_max")
            self.rotor_speed_min: float | np.ndarray = float(rotor_speed_min)
            self.rotor_speed_max: float | np.ndarray = float(rotor_speed_max)
        else:
            w_min = np.asarray(rotor_speed_min, dtype=float)
            w_max = np.asarray(rotor_speed_max, dtype=float)
            if not np.all((w_min >= 0) & (w_min < w_max)):
                raise ValueError("need 0 <= rotor_speed_min < rotor_speed_max (every element)")
            self.rotor_speed_min, self.rotor_speed_max = w_min, w_max
        self.t_min: float | np.ndarray = self.c * self.rotor_speed_min**2
        self.t_max: float | np.ndarray = self.c * self.rotor_speed_max**2
        # Per-rotor thrust contributions of unit roll, pitch and yaw torque (zero sum).
        self._rp = self.M_inv[:, 1:3]  # (4, 2)
        self._y = self.M_inv[:, 3]  # (4,)
        # Rotor pairs (i, j) for the spread constraint of the yaw step.
        ii, jj = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
        mask = ii != jj
        self._pi, self._pj = ii[mask], jj[mask]

    @classmethod
    def from_airframe(cls, af: Airframe) -> Mixer:
        """The mixer of an airframe's eq. (4) geometry and rotor limits."""
        return cls(af.arm_length, af.thrust_coeff, af.yaw_ratio, af.rotor_speed_min, af.rotor_speed_max)

    def subset(self, rows: np.ndarray) -> Mixer:
        """This mixer (per-run limits (B,)) restricted to the runs `rows`: equal to constructing it with
        rotor_speed_min[rows], rotor_speed_max[rows], without the set-up cost."""
        sub = object.__new__(Mixer)
        sub.__dict__.update(self.__dict__)
        # per-run limits are arrays (a mixer of scalar limits has no runs to restrict): the casts only say so
        sub.rotor_speed_min = cast(np.ndarray, self.rotor_speed_min)[rows]
        sub.rotor_speed_max = cast(np.ndarray, self.rotor_speed_max)[rows]
        sub.t_min = cast(np.ndarray, self.t_min)[rows]
        sub.t_max = cast(np.ndarray, self.t_max)[rows]
        return sub

    def forward(self, rotor_speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (4) forward: Ω (rad/s, (..., 4)) → (u1 N, [u2, u3, u4] N·m)."""
        w = np.asarray(rotor_speed, dtype=float)
        u = wrench(self.c * w * w, self.arm_length, self.yaw_ratio)
        return u[..., 0], u[..., 1:]

    def allocate(self, thrust: np.ndarray | float, torque: np.ndarray) -> Allocation:
        """Rotor speeds for a demand of collective thrust (N) and torques [u2,u3,u4] (N·m)."""
        thrust = np.asarray(thrust, dtype=float)
        torque = np.asarray(torque, dtype=float)
        thrust = np.clip(np.where(np.isfinite(thrust), thrust, 0.0), 0.0, DEMAND_LIMIT)
        torque = np.clip(np.where(np.isfinite(torque), torque, 0.0), -DEMAND_LIMIT, DEMAND_LIMIT)
        span = self.t_max - self.t_min
        eps = 1e-12 * span  # relative to the thrust range (tiny airframes have tiny thrusts)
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
        pos = b_diff > YAW_TIE_REL * (np.abs(d_y[..., self._pi]) + np.abs(d_y[..., self._pj]))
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
        u1, tau = self.forward(rotor_speed)
        saturated = (scale_rp < 1.0) | (g < 1.0) | (np.abs(base - want) > eps)
        return Allocation(rotor_speed, thrust, torque, u1, tau, saturated)


class ScalarMixer:
    """`Mixer` for one vehicle on floats (scalar rotor limits, rad/s).

    `allocate(thrust N, torque [u2,u3,u4] N·m)` returns (rotor_speed (Ω1..Ω4) rad/s, realised
    thrust N, realised torque [u2,u3,u4] N·m, saturated) with the same desaturation order, the same
    handling of non-finite and huge demands and the same `saturated` flag as `Mixer.allocate`.
    """

    def __init__(self, arm_length: float, thrust_coeff: float, yaw_ratio: float, rotor_speed_min: float,
                 rotor_speed_max: float) -> None:
        if not (0 <= rotor_speed_min < rotor_speed_max):
            raise ValueError("need 0 <= rotor_speed_min < rotor_speed_max")
        self.arm_length = float(arm_length)
        self.yaw_ratio = float(yaw_ratio)
        self.c = float(thrust_coeff)
        m_inv = clean_inverse(np.linalg.inv(effectiveness(arm_length, yaw_ratio)))  # the same as Mixer's
        self.rotor_speed_min = float(rotor_speed_min)
        self.rotor_speed_max = float(rotor_speed_max)
        self.t_min = self.c * rotor_speed_min**2
        self.t_max = self.c * rotor_speed_max**2
        self._span = self.t_max - self.t_min
        self._eps = 1e-12 * self._span
        self._rp = tuple((float(m_inv[i, 1]), float(m_inv[i, 2])) for i in range(4))
        self._y = tuple(float(m_inv[i, 3]) for i in range(4))

    @classmethod
    def from_airframe(cls, af: Airframe) -> ScalarMixer:
        """The mixer of an airframe's eq. (4) geometry and rotor limits."""
        return cls(af.arm_length, af.thrust_coeff, af.yaw_ratio, af.rotor_speed_min, af.rotor_speed_max)

    def constants(self) -> tuple[float, ...]:
        """What `allocate` computes with: the thrust span, T_min, T_max, the span's tolerance (N), c (N·s²),
        Ω_min, Ω_max (rad/s), l, b (m), DEMAND_LIMIT, then M⁻¹'s roll/pitch columns row by row (8) and its
        yaw column (4)."""
        rp = tuple(v for pair in self._rp for v in pair)
        return (self._span, self.t_min, self.t_max, self._eps, self.c, self.rotor_speed_min, self.rotor_speed_max,
                self.arm_length, self.yaw_ratio, DEMAND_LIMIT, *rp, *self._y)

    def forward(self, rotor_speed: Sequence[float]) -> tuple[float, Vec3]:
        """Eq. (4) forward: Ω (rad/s) → (u1 N, [u2, u3, u4] N·m)."""
        c = self.c
        w0, w1, w2, w3 = rotor_speed
        return wrench_scalar(c * w0 * w0, c * w1 * w1, c * w2 * w2, c * w3 * w3, self.arm_length, self.yaw_ratio)

    def allocate(self, thrust: float, torque: Sequence[float]) -> tuple[Vec4, float, Vec3, bool]:
        """Rotor speeds for collective thrust (N) and torques [u2, u3, u4] (N·m); see the class doc."""
        th, ur, up, uy = clean_demand(thrust, torque)
        span = self._span
        t_min, t_max = self.t_min, self.t_max

        # 1. roll/pitch: their zero-sum per-rotor contribution must fit in the range.
        (a0, b0), (a1, b1), (a2, b2), (a3, b3) = self._rp
        d0, d1, d2, d3 = ur * a0 + up * b0, ur * a1 + up * b1, ur * a2 + up * b2, ur * a3 + up * b3
        spread = max(d0, d1, d2, d3) - min(d0, d1, d2, d3)
        scale = 1.0
        if spread > span:
            scale = span / max(spread, 1e-300)
            d0, d1, d2, d3 = d0 * scale, d1 * scale, d2 * scale, d3 * scale

        # 2. yaw: largest g in [0, 1] with spread(d_rp + g·d_y) <= span, i.e. for every ordered pair
        # (i, j) with b = y_i − y_j > 0: g <= (span − (d_i − d_j)) / b. The pair (j, i) has exactly
        # the negated differences, so each unordered pair is looked at once, in its positive order.
        # A pair whose yaw contributions tie (same spin direction) bounds nothing.
        tie = YAW_TIE_REL
        y0, y1, y2, y3 = self._y
        e0, e1, e2, e3 = uy * y0, uy * y1, uy * y2, uy * y3
        g = math.inf
        for di, dj, ei, ej in ((d0, d1, e0, e1), (d0, d2, e0, e2), (d0, d3, e0, e3),
                               (d1, d2, e1, e2), (d1, d3, e1, e3), (d2, d3, e2, e3)):
            b = ei - ej
            lim_b = tie * (abs(ei) + abs(ej))
            if b > lim_b:
                gp = (span - (di - dj)) / b
            elif b < -lim_b:
                gp = (span - (dj - di)) / (ej - ei)
            else:
                continue
            if gp < g:
                g = gp
        g = 0.0 if g < 0.0 else (1.0 if g > 1.0 else g)
        d0, d1, d2, d3 = d0 + g * e0, d1 + g * e1, d2 + g * e2, d3 + g * e3

        # 3. collective: shift as close to u1/4 as the bounds allow.
        lo = t_min - min(d0, d1, d2, d3)
        hi = t_max - max(d0, d1, d2, d3)
        want = th / 4.0
        top = hi if hi > lo else lo
        base = lo if want < lo else (top if want > top else want)
        t0, t1, t2, t3 = base + d0, base + d1, base + d2, base + d3
        t0 = t_min if t0 < t_min else (t_max if t0 > t_max else t0)
        t1 = t_min if t1 < t_min else (t_max if t1 > t_max else t1)
        t2 = t_min if t2 < t_min else (t_max if t2 > t_max else t2)
        t3 = t_min if t3 < t_min else (t_max if t3 > t_max else t3)
        c = self.c
        sqrt = math.sqrt
        wl, wh = self.rotor_speed_min, self.rotor_speed_max
        w0, w1, w2, w3 = sqrt(t0 / c), sqrt(t1 / c), sqrt(t2 / c), sqrt(t3 / c)
        w0 = wl if w0 < wl else (wh if w0 > wh else w0)
        w1 = wl if w1 < wl else (wh if w1 > wh else w1)
        w2 = wl if w2 < wl else (wh if w2 > wh else w2)
        w3 = wl if w3 < wl else (wh if w3 > wh else w3)
        u1, tau = wrench_scalar(c * w0 * w0, c * w1 * w1, c * w2 * w2, c * w3 * w3, self.arm_length, self.yaw_ratio)
        saturated = scale < 1.0 or g < 1.0 or abs(base - want) > self._eps
        return (w0, w1, w2, w3), u1, tau, saturated
