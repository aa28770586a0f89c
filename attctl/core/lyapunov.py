"""Lyapunov quantities of the NFTBSC analysis (eqs. 17–19, Lemmas 1–2).

Per channel, V = ½ z1² + ½ z2² (17) and, along the closed loop,
    V̇ = −k1 |z1|^{2s} (1 − e^{−(z1/l)²}) − k2 |z2|^{2s}       (18)
      ≤ −k̄ V^s + M,   k̄ = 2^s min(k1, k2)                     (19, Lemma 1)
with M = max_z k1 |z|^{2s} e^{−(z/l)²}. Putting x = z² and maximising
x^s e^{−x/l²} gives x* = s l², so M = k1 (s l²)^s e^{−s} (closed form).

Lemma 2 then gives practical finite-time stability: the trajectories reach
    V^s ≤ M / ((1 − θ) k̄)          (the convergence region)
within T_s ≤ V(x0)^{1−s} / (k̄ θ (1 − s)) for any 0 < θ < 1.
Pure numpy.
"""

from __future__ import annotations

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
