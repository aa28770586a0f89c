"""Scalar fast path of the per-tick control computation (one vehicle, pure Python `math`).

The vectorised core (`attctl.laws.law_torque`, `attctl.mixer.Mixer.allocate`,
`attctl.reference.SetpointFilter.update`, `attctl.model.wrap_angle`) is written
for batches: for ONE vehicle most of its time goes into creating small numpy
arrays. This module computes the same numbers with plain floats, for the
daemon's tick. Same equations, same evaluation order, same special cases:

- `ScalarLaw`     eqs. (9)–(16), (24)–(25) exactly as `law_torque` (incl. the
                  SFTBSC floor `SFTBSC_Z_FLOOR` on φ′ and NFTBSC's φ′(0) = 0),
                  with f_ξ of eq. (8) as `model.lumped_dynamics` (printed k·ω² drag).
- `ScalarMixer`   eq. (4) allocation with the same sequential desaturation
                  (roll/pitch kept first, then yaw, then collective thrust), the
                  same handling of non-finite and huge demands and the same
                  `saturated` flag as `Mixer.allocate`.
- `ScalarFilter`  the third-order setpoint filter of `SetpointFilter` (same
                  sub-steps, clamps, wrapping; same `params`/`angle`/`rate`/`accel`
                  attributes and `reset`/`update` methods).
- `wrap`          wrap_angle to (−π, π] for one float.
- `paper_reference` the section IV reference as the daemon uses it (angles wrapped).

Vectors are tuples of three floats ordered (roll, pitch, yaw): angles rad, rates
rad/s, accelerations rad/s², torques [u2, u3, u4] N·m; rotor speeds (Ω1..Ω4) rad/s.
tests/unit/test_fastpath.py checks every function against the vectorised core.
No numpy in the hot path (numpy is used once, at construction, to invert M the
same way `Mixer` does), no I/O, time passed in explicitly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from attctl.laws import LAW_NAMES, SFTBSC_Z_FLOOR, LawParams
from attctl.mixer import DEMAND_LIMIT, effectiveness
from attctl.model import Airframe
from attctl.reference import FilterParams

Vec3 = tuple[float, float, float]

_PI = math.pi
_TAU = 2.0 * math.pi
_INF = math.inf
_isfinite = math.isfinite
_exp = math.exp
_expm1 = math.expm1


def wrap(x: float) -> float:
    """Wrap an angle (rad) to (−π, π], exactly as `attctl.model.wrap_angle` (NaN/±inf → NaN)."""
    y = (x + _PI) % _TAU - _PI
    return _PI if y == -_PI else y


def _sig(z: float, a: float) -> float:
    """sig(z)^a = sign(z)·|z|^a (NaN stays NaN, sig(0) = 0)."""
    if z > 0.0:
        return z**a
    if z < 0.0:
        return -((-z) ** a)
    return z * 0.0  # 0 → 0, NaN → NaN (np.sign semantics)


def _pow_neg(x: float, e: float) -> float:
    """x**e for x > 0 and e < 0, +inf instead of OverflowError (numpy semantics)."""
    try:
        return x**e
    except OverflowError:
        return _INF


def _shape_cbsc(z: float) -> tuple[float, float]:
    return z, 1.0


class ScalarLaw:
    """CBSC / SFTBSC / NFTBSC for one vehicle, the scalar twin of `ControlLaw` / `law_torque`.

    `step(angles, rates, ref_angle, ref_rate, ref_accel) -> (u, z1, z2)`: angles (rad),
    rates (rad/s), ref_angle (rad), ref_rate (rad/s), ref_accel (rad/s²), each a sequence of
    three floats (roll, pitch, yaw); returns torques [u2, u3, u4] (N·m), z1 (rad), z2 (rad/s)
    as tuples. Time-invariant: `reset()` does nothing (kept for the law interface).
    """

    def __init__(self, name: str, params: LawParams, airframe: Airframe) -> None:
        if name not in LAW_NAMES:
            raise KeyError(f"unknown law {name!r}; choose one of {', '.join(LAW_NAMES)}")
        self.name = name
        self.params = params
        self.airframe = airframe
        self._a = params.a
        self._am1 = params.a - 1.0
        self._k1 = float(params.k1)
        self._k2 = float(params.k2)
        self._width = float(params.smoothing_width)
        jx, jy, jz = (float(v) for v in airframe.inertia)
        self._j = (jx, jy, jz)
        self._jdiff = (jy - jz, jz - jx, jx - jy)
        self._drag = tuple(float(v) for v in airframe.drag)
        # jr_or = Jr·Ω_r as lumped_dynamics forms it.
        self._jr_or = float(np.asarray(airframe.rotor_inertia) * np.asarray(airframe.residual_rotor_speed))
        self._shape = {"cbsc": _shape_cbsc, "sftbsc": self._shape_sftbsc, "nftbsc": self._shape_nftbsc}[name]
        self._linear_v = name == "cbsc"

    def reset(self) -> None:
        """Forget internal state (none for these laws)."""

    def _shape_sftbsc(self, z: float) -> tuple[float, float]:
        """φ(z) = sig(z)^a, φ′(z) = a·max(|z|, floor)^(a−1)."""
        a = self._a
        absz = abs(z)
        if z > 0.0:
            phi = absz**a
        elif z < 0.0:
            phi = -(absz**a)
        else:
            phi = z * 0.0
        zf = absz if not absz < SFTBSC_Z_FLOOR else SFTBSC_Z_FLOOR  # np.maximum: NaN propagates
        return phi, a * _pow_neg(zf, self._am1)

    def _shape_nftbsc(self, z: float) -> tuple[float, float]:
        """φ(z) = sig(z)^a (1 − e^{−(z/l)²}); φ′ = |z|^(a−1) [a (1 − e^{−x}) + 2x e^{−x}], φ′(0) = 0."""
        a = self._a
        zw = z / self._width
        x = zw * zw  # may be inf (tiny l): gate = 1, e^{−x} = 0
        gate = -_expm1(-x)
        ex = _exp(-x)
        absz = abs(z)
        pa = absz**a
        if z > 0.0:
            phi = pa * gate
        elif z < 0.0:
            phi = -pa * gate
        else:
            phi = z * 0.0 * gate
        if not absz > 0.0:  # z = 0 (or NaN): the limit 0
            return phi, 0.0
        xe = x * ex if _isfinite(x) else 0.0
        dphi = _pow_neg(absz, self._am1) * (a * gate + 2.0 * xe)
        return phi, (dphi if _isfinite(dphi) else 0.0)

    def step(self, angles: Sequence[float], rates: Sequence[float], ref_angle: Sequence[float],
             ref_rate: Sequence[float], ref_accel: Sequence[float]) -> tuple[Vec3, Vec3, Vec3]:
        """Torques [u2, u3, u4] (N·m), z1 (rad), z2 (rad/s) for one state against one reference."""
        a, k1, k2 = self._a, self._k1, self._k2
        shape = self._shape
        # Plain floats from here on (numpy scalars would be slower and would warn instead of following
        # the IEEE rules the core's np.errstate blocks choose).
        p, q, r = float(rates[0]), float(rates[1]), float(rates[2])
        ra0, ra1, ra2 = float(ref_angle[0]), float(ref_angle[1]), float(ref_angle[2])
        rr0, rr1, rr2 = float(ref_rate[0]), float(ref_rate[1]), float(ref_rate[2])
        # f_ξ of eq. (8), as model.lumped_dynamics (drag = (k·ω)·ω, printed form).
        jx, jy, jz = self._j
        dx, dy, dz = self._jdiff
        kd0, kd1, kd2 = self._drag
        jr_or = self._jr_or
        f0 = (q * r * dx - kd0 * p * p - jr_or * q) / jx
        f1 = (p * r * dy - kd1 * q * q + jr_or * p) / jy
        f2 = (p * q * dz - kd2 * r * r) / jz

        z1_0 = wrap(float(angles[0]) - ra0)
        z1_1 = wrap(float(angles[1]) - ra1)
        z1_2 = wrap(float(angles[2]) - ra2)
        phi0, dphi0 = shape(z1_0)
        phi1, dphi1 = shape(z1_1)
        phi2, dphi2 = shape(z1_2)
        z2_0 = p - (rr0 - k1 * phi0)
        z2_1 = q - (rr1 - k1 * phi1)
        z2_2 = r - (rr2 - k1 * phi2)
        ad0 = float(ref_accel[0]) - k1 * dphi0 * (p - rr0)
        ad1 = float(ref_accel[1]) - k1 * dphi1 * (q - rr1)
        ad2 = float(ref_accel[2]) - k1 * dphi2 * (r - rr2)
        if self._linear_v:
            s0, s1, s2 = z2_0, z2_1, z2_2
        else:
            s0, s1, s2 = _sig(z2_0, a), _sig(z2_1, a), _sig(z2_2, a)
        u = (jx * (-f0 + ad0 + (-z1_0 - k2 * s0)),
             jy * (-f1 + ad1 + (-z1_1 - k2 * s1)),
             jz * (-f2 + ad2 + (-z1_2 - k2 * s2)))
        return u, (z1_0, z1_1, z1_2), (z2_0, z2_1, z2_2)


class ScalarMixer:
    """Eq. (4) allocation with sequential desaturation for one vehicle (twin of `Mixer.allocate`).

    Rotor speed limits are scalars (rad/s). `allocate(thrust N, torque [u2,u3,u4] N·m)` returns
    (rotor_speed (Ω1..Ω4) rad/s, realised thrust N, realised torque [u2,u3,u4] N·m, saturated).
    """

    def __init__(self, arm_length: float, thrust_coeff: float, yaw_ratio: float, rotor_speed_min: float,
                 rotor_speed_max: float) -> None:
        if not (0 <= rotor_speed_min < rotor_speed_max):
            raise ValueError("need 0 <= rotor_speed_min < rotor_speed_max")
        self.c = float(thrust_coeff)
        m = effectiveness(arm_length, yaw_ratio)
        m_inv = np.linalg.inv(m)  # the same inverse as Mixer's
        self.rotor_speed_min = float(rotor_speed_min)
        self.rotor_speed_max = float(rotor_speed_max)
        self.t_min = self.c * rotor_speed_min**2
        self.t_max = self.c * rotor_speed_max**2
        self._span = self.t_max - self.t_min
        self._eps = 1e-12 * max(1.0, self._span)
        self._rp = tuple((float(m_inv[i, 1]), float(m_inv[i, 2])) for i in range(4))
        self._y = tuple(float(m_inv[i, 3]) for i in range(4))
        self._m = tuple(tuple(float(v) for v in row) for row in m)

    @classmethod
    def from_airframe(cls, af: Airframe) -> ScalarMixer:
        """The mixer of an airframe's eq. (4) geometry and rotor limits."""
        return cls(af.arm_length, af.thrust_coeff, af.yaw_ratio, af.rotor_speed_min, af.rotor_speed_max)

    def forward(self, rotor_speed: Sequence[float]) -> tuple[float, Vec3]:
        """Eq. (4) forward: Ω (rad/s) → (u1 N, [u2, u3, u4] N·m)."""
        c = self.c
        t = [c * w * w for w in rotor_speed]
        return self._apply_m(t)

    def _apply_m(self, t: Sequence[float]) -> tuple[float, Vec3]:
        r0, r1, r2, r3 = self._m
        t0, t1, t2, t3 = t
        return (r0[0] * t0 + r0[1] * t1 + r0[2] * t2 + r0[3] * t3,
                (r1[0] * t0 + r1[1] * t1 + r1[2] * t2 + r1[3] * t3,
                 r2[0] * t0 + r2[1] * t1 + r2[2] * t2 + r2[3] * t3,
                 r3[0] * t0 + r3[1] * t1 + r3[2] * t2 + r3[3] * t3))

    def allocate(self, thrust: float, torque: Sequence[float]) -> tuple[tuple[float, float, float, float], float,
                                                                        Vec3, bool]:
        """Rotor speeds for collective thrust (N) and torques [u2, u3, u4] (N·m); see the class doc."""
        lim = DEMAND_LIMIT
        th = float(thrust)
        th = 0.0 if not _isfinite(th) else (0.0 if th < 0.0 else (lim if th > lim else th))
        ur, up, uy = float(torque[0]), float(torque[1]), float(torque[2])
        ur = 0.0 if not _isfinite(ur) else (-lim if ur < -lim else (lim if ur > lim else ur))
        up = 0.0 if not _isfinite(up) else (-lim if up < -lim else (lim if up > lim else up))
        uy = 0.0 if not _isfinite(uy) else (-lim if uy < -lim else (lim if uy > lim else uy))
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
        y0, y1, y2, y3 = self._y
        e0, e1, e2, e3 = uy * y0, uy * y1, uy * y2, uy * y3
        g = _INF
        for di, dj, ei, ej in ((d0, d1, e0, e1), (d0, d2, e0, e2), (d0, d3, e0, e3),
                               (d1, d2, e1, e2), (d1, d3, e1, e3), (d2, d3, e2, e3)):
            b = ei - ej
            if b > 1e-300:
                gp = (span - (di - dj)) / b
            elif b < -1e-300:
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
        w = (sqrt(t0 / c), sqrt(t1 / c), sqrt(t2 / c), sqrt(t3 / c))
        u1, tau = self._apply_m((t0, t1, t2, t3))
        saturated = scale < 1.0 or g < 1.0 or abs(base - want) > self._eps
        return w, u1, tau, saturated


class ScalarFilter:
    """Scalar twin of `attctl.reference.SetpointFilter` (third-order filter, clamped rate and accel).

    Attributes `params` (FilterParams), `angle` (rad), `rate` (rad/s), `accel` (rad/s²), the
    last two as tuples of three floats; `reset(angle, rate=None)` and
    `update(dt, target, target_rate=None) -> (angle, rate, accel)` as SetpointFilter (which returns
    a `Reference` of arrays instead of the three tuples).
    """

    def __init__(self, params: FilterParams, initial: Sequence[float] | None = None) -> None:
        self.params = params
        self.angle: Vec3 = (0.0, 0.0, 0.0) if initial is None else _vec3(initial)
        self.rate: Vec3 = (0.0, 0.0, 0.0)
        self.accel: Vec3 = (0.0, 0.0, 0.0)

    def reset(self, angle: Sequence[float], rate: Sequence[float] | None = None) -> None:
        """Restart from `angle` (rad) with `rate` (rad/s, default 0) and zero acceleration."""
        self.angle = _vec3(angle)
        self.rate = (0.0, 0.0, 0.0) if rate is None else _vec3(rate)
        self.accel = (0.0, 0.0, 0.0)

    def update(self, dt: float, target: Sequence[float],
               target_rate: Sequence[float] | None = None) -> tuple[Vec3, Vec3, Vec3]:
        """Advance by dt (s) towards `target` (rad); returns (ξ_d rad, ξ̇_d rad/s, ξ̈_d rad/s²)."""
        p = self.params
        wn = p.bandwidth
        rl, al = p.rate_limit, p.accel_limit
        n = max(1, int(math.ceil(wn * dt / 0.25)))
        h = dt / n
        c3, c2, c1 = wn**3, 3 * wn**2, 3 * wn
        k_hi, k_lo = 3.0 * wn, -3.0 * wn
        if target_rate is None:
            ffs = (0.0, 0.0, 0.0)
        else:
            ffs = tuple(-rl if f < -rl else (rl if f > rl else f) for f in (float(v) for v in target_rate))
        angs, rates, accs = [], [], []
        for tg, ff, ang, rate, acc in zip(target, ffs, self.angle, self.rate, self.accel, strict=True):
            tg = float(tg)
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
            angs.append(ang)
            rates.append(rate)
            accs.append(acc)
        self.angle, self.rate, self.accel = tuple(angs), tuple(rates), tuple(accs)
        return self.angle, self.rate, self.accel


def _vec3(v: Sequence[float]) -> Vec3:
    a, b, c = (float(x) for x in v)
    return (a, b, c)


def paper_reference(t: float) -> tuple[Vec3, Vec3, Vec3]:
    """Section IV reference at t (s) as the daemon flies it: (wrapped ξ_d rad, ξ̇_d rad/s, ξ̈_d rad/s²).

    φ_d = 2 sin t + cos 2t, θ_d = 0.3 sin 0.8t, ψ_d = 0.1 sin t + cos t (reference.paper_trajectory).
    """
    s1, c1 = math.sin(t), math.cos(t)
    s2, c2 = math.sin(2 * t), math.cos(2 * t)
    s8, c8 = math.sin(0.8 * t), math.cos(0.8 * t)
    ang = (wrap(2 * s1 + c2), wrap(0.3 * s8), wrap(0.1 * s1 + c1))
    rate = (2 * c1 - 2 * s2, 0.24 * c8, 0.1 * c1 - s1)
    acc = (-2 * s1 - 4 * c2, -0.192 * s8, -0.1 * s1 - c1)
    return ang, rate, acc
