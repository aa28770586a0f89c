"""Lyapunov quantities of the NFTBSC analysis (eqs. 17–19, Lemmas 1–2).

Per channel, V = ½ z1² + ½ z2² (17) and, along the closed loop,
    V̇ = −k1 |z1|^{2s} (1 − e^{−(z1/l)²}) − k2 |z2|^{2s}       (18)
      ≤ −k̄ V^s + M,   k̄ = 2^s min(k1, k2)                     (19, Lemma 1)
with M = max_z k1 |z|^{2s} e^{−(z/l)²}. Putting x = z² and maximising
x^s e^{−x/l²} gives x* = s l², so M = k1 (s l²)^s e^{−s} (closed form).

Lemma 2 then gives practical finite-time stability: the trajectories reach
    V^s ≤ M / ((1 − θ) k̄)          (the convergence region)
within T_s ≤ V(x0)^{1−s} / (k̄ θ (1 − s)) for any 0 < θ < 1.

attctl's own SNFTBSC (attctl.core.snftbsc) has V̇ = −k1 z1 φε(z1) − k2 z2 φε(z2) (with an exact
disturbance estimate), and z φε(z) ≥ |z|^{2s} − ε^{2s} g*(a), g*(a) = max_y≥0 [y^{1+a} − y² (y² + 1)^{(a−1)/2}]
(put z = ε y), so the same V̇ ≤ −k̄ V^s + M holds with M = M_ε = (k1 + k2) ε^{2s} g*(a)
(`bound_M_smooth`), and Lemma 2 applies unchanged.

`LyapunovMonitor` is the live form for the daemon: per tick and axis V, whether it is inside the
region, when it entered (time since the monitor's start: mode entry), the bound T_s from V at
the start, and which axes just left the region after having entered it. Pure numpy / math.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


def bound_M(k1: float, s: float, width: float) -> float:
    """M = max_z k1 |z|^{2s} e^{−(z/l)²} = k1 (s l²)^s e^{−s}."""
    return float(k1 * (s * width**2) ** s * np.exp(-s))


def k_bar(k1: float, k2: float, s: float) -> float:
    """k̄ = 2^s min(k1, k2) (after eq. 19)."""
    return float(2.0**s * min(k1, k2))


def lyapunov_V(z1: np.ndarray, z2: np.ndarray) -> np.ndarray:
    """V = ½ z1² + ½ z2² (eq. 17)."""
    return 0.5 * np.asarray(z1) ** 2 + 0.5 * np.asarray(z2) ** 2


def lyapunov_V_dot(z1: np.ndarray, z2: np.ndarray, k1: float, k2: float, s: float, width: float) -> np.ndarray:
    """V̇ of eq. (18) for the NFTBSC closed loop (exact at the sampling instants)."""
    z1 = np.asarray(z1, dtype=float)
    z2 = np.asarray(z2, dtype=float)
    gate = -np.expm1(-((z1 / width) ** 2))
    return -k1 * np.abs(z1) ** (2 * s) * gate - k2 * np.abs(z2) ** (2 * s)


def V_dot_bound(V: np.ndarray, k1: float, k2: float, s: float, width: float) -> np.ndarray:
    """Right-hand side −k̄ V^s + M of the V̇ inequality."""
    return -k_bar(k1, k2, s) * np.asarray(V) ** s + bound_M(k1, s, width)


def region_V(k1: float, k2: float, s: float, width: float, theta: float = 0.5) -> float:
    """Largest V of the Lemma 2 convergence region: V = (M / ((1 − θ) k̄))^{1/s}."""
    _check_theta(theta)
    return float((bound_M(k1, s, width) / ((1.0 - theta) * k_bar(k1, k2, s))) ** (1.0 / s))


def settle_bound(V0: float, k1: float, k2: float, s: float, theta: float = 0.5) -> float:
    """Lemma 2 settling-time bound T_s ≤ V0^{1−s} / (k̄ θ (1 − s)), in s."""
    _check_theta(theta)
    return float(V0 ** (1.0 - s) / (k_bar(k1, k2, s) * theta * (1.0 - s)))


def _check_theta(theta: float) -> None:
    if not (0.0 < theta < 1.0):
        raise ValueError(f"theta must lie in (0, 1), got {theta}")


def smooth_gap_max(a: float) -> float:
    """g*(a) = max over y ≥ 0 of y^{1+a} − y² (y² + 1)^{(a−1)/2} (a grid on log y, then golden-section)."""
    def g(y: float) -> float:
        return y ** (1.0 + a) - y * y * (y * y + 1.0) ** ((a - 1.0) / 2.0)

    ys = np.logspace(-4.0, 4.0, 4001)
    vals = ys ** (1.0 + a) - ys * ys * (ys * ys + 1.0) ** ((a - 1.0) / 2.0)
    i = int(np.argmax(vals))
    lo, hi = math.log(ys[max(i - 1, 0)]), math.log(ys[min(i + 1, len(ys) - 1)])
    r = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(80):
        m1, m2 = hi - r * (hi - lo), lo + r * (hi - lo)
        if g(math.exp(m1)) < g(math.exp(m2)):
            lo = m1
        else:
            hi = m2
    return max(float(vals[i]), g(math.exp(0.5 * (lo + hi))))


def bound_M_smooth(k1: float, k2: float, s: float, eps: float) -> float:
    """M_ε = (k1 + k2) ε^{2s} g*(2s − 1): SNFTBSC's constant in V̇ ≤ −k̄ V^s + M (module docstring)."""
    return float((k1 + k2) * eps ** (2.0 * s) * smooth_gap_max(2.0 * s - 1.0))


class LyapunovSample(NamedTuple):
    """One tick of the monitor: V per axis, the region's bound, inside it per axis, the time (s since the
    monitor started) each axis first entered it (None: not yet), the settling bounds T_s per axis (s), and
    the axes (0 roll, 1 pitch, 2 yaw) that left the region this tick after having entered it (each axis
    reported once until the monitor is reset)."""

    V: tuple[float, float, float]
    V_region: float
    in_region: tuple[bool, bool, bool]
    t_entry_s: tuple[float | None, float | None, float | None]
    T_s_bound: tuple[float, float, float]
    left: tuple[int, ...]


class LyapunovMonitor:
    """The live Lyapunov certificate for one vehicle (scalar form): `reset()` at mode entry / arming,
    `update(t, z1, z2)` every tick (t control clock s, z1 rad, z2 rad/s) → `LyapunovSample`."""

    def __init__(self, M: float, k1: float, k2: float, s: float, theta: float = 0.5) -> None:
        self.set_bounds(M, k1, k2, s, theta)
        self.reset()

    def set_bounds(self, M: float, k1: float, k2: float, s: float, theta: float = 0.5) -> None:
        """New gains (a live parameter change): the region and the settling bounds of the next start are
        recomputed; the entry times and the axes already reported are kept."""
        self.M, self.k1, self.k2, self.s, self.theta = M, k1, k2, s, theta
        self.V_region = region_V_from_M(M, k1, k2, s, theta)

    def reset(self) -> None:
        self._t0: float | None = None
        self._bound: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._entry: tuple[float | None, float | None, float | None] = (None, None, None)
        self._was_in: tuple[bool, bool, bool] = (False, False, False)
        self._reported = [False, False, False]

    def update(self, t: float, z1: tuple[float, float, float], z2: tuple[float, float, float]) -> LyapunovSample:
        V = (0.5 * (z1[0] * z1[0] + z2[0] * z2[0]), 0.5 * (z1[1] * z1[1] + z2[1] * z2[1]),
             0.5 * (z1[2] * z1[2] + z2[2] * z2[2]))
        if self._t0 is None:
            self._t0 = t
            self._bound = tuple(settle_bound(v, self.k1, self.k2, self.s, self.theta) if math.isfinite(v)
                                else math.inf for v in V)  # type: ignore[assignment]
        vr = self.V_region
        inside = (V[0] <= vr, V[1] <= vr, V[2] <= vr)
        if inside == self._was_in:  # no axis crossed: an axis inside now was inside before and has its entry time
            return LyapunovSample(V, vr, inside, self._entry, self._bound, ())
        left = []
        entry = list(self._entry)
        for i in range(3):
            if inside[i] and entry[i] is None:
                entry[i] = t - self._t0
            if self._was_in[i] and not inside[i] and not self._reported[i]:
                left.append(i)  # once per axis until the next reset
                self._reported[i] = True
        self._entry = (entry[0], entry[1], entry[2])
        self._was_in = inside
        return LyapunovSample(V, vr, inside, self._entry, self._bound, tuple(left))


def region_V_from_M(M: float, k1: float, k2: float, s: float, theta: float = 0.5) -> float:
    """The Lemma 2 region V = (M / ((1 − θ) k̄))^{1/s} for a given M."""
    _check_theta(theta)
    return float((M / ((1.0 - theta) * k_bar(k1, k2, s))) ** (1.0 / s))
