"""Rotors: normalised command → bounded target speed, and the first-order lag τ Ω̇ = Ω_cmd − Ω.

Array and scalar forms side by side. Speeds in rad/s, commands Ω_i/Ω_max ∈ [0, 1],
time constants and steps in s. The lag is stepped exactly over a step dt with the
target held: Ω(t+dt) = Ω_cmd + (Ω − Ω_cmd) e^{−dt/τ}; its mean over the step,
Ω_cmd + (Ω − Ω_cmd) (τ/dt)(1 − e^{−dt/τ}), is what a plant applies over the step.
τ = 0 means ideal rotors (both equal the target).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def rotor_target_speed(command: np.ndarray, speed_min: float, speed_max: float,
                       armed: bool | np.ndarray = True) -> np.ndarray:
    """Commanded rotor speeds (rad/s, (..., 4)) from normalised commands Ω_i/Ω_max ∈ [0, 1].

    Non-finite commands count as 0 (NaN) or are clamped (±inf), commands are clamped to [0, 1],
    the speed to [Ω_min, Ω_max] when armed; disarmed rotors are commanded to 0 (stopped).
    """
    c = np.asarray(command, dtype=float)
    c = np.clip(np.where(np.isnan(c), 0.0, c), 0.0, 1.0)
    w = np.clip(c * speed_max, speed_min, speed_max)
    return np.where(np.asarray(armed, dtype=bool)[..., None], w, 0.0)


def rotor_target_speed_scalar(command: Sequence[float], speed_min: float, speed_max: float,
                              armed: bool = True) -> list[float]:
    """`rotor_target_speed` for one vehicle on floats (one command per rotor)."""
    if not armed:
        return [0.0] * len(command)
    out = []
    for c in command:
        c = 0.0 if c != c else (0.0 if c < 0.0 else (1.0 if c > 1.0 else c))
        w = c * speed_max
        out.append(speed_min if w < speed_min else (speed_max if w > speed_max else w))
    return out


def lag_factors(time_constant: float | np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{−dt/τ}, (τ/dt)(1 − e^{−dt/τ})) for τ (s, scalar or per run); (0, 0) where τ ≤ 0 (ideal)."""
    tau = np.asarray(time_constant, dtype=float)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        e = np.exp(-dt / np.maximum(tau, 1e-300))
        frac = np.where(tau > 0, tau / dt * (1.0 - e), 0.0)
    return np.where(tau > 0, e, 0.0), frac


class RotorLag:
    """The exact first-order lag of four rotors, array form: per-run τ (B,) or one τ for all.

    `step(speed, target)` returns (speed at the end of the step, mean speed over it); `step_into`
    does the same in place (speed updated, mean written to `mean_out`) for the Monte Carlo loop.
    """

    def __init__(self, time_constant: float | np.ndarray, dt: float) -> None:
        e, frac = lag_factors(time_constant, dt)
        self.e = e[..., None]
        self.frac = frac[..., None]
        self._diff: np.ndarray | None = None

    def step(self, speed: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        target = np.asarray(target, dtype=float)
        diff = np.asarray(speed, dtype=float) - target
        return target + diff * self.e, target + diff * self.frac

    def step_into(self, speed: np.ndarray, target: np.ndarray, mean_out: np.ndarray) -> None:
        """speed ← target + (speed − target) e; mean_out ← target + (speed − target) frac (same values
        as `step`, no temporaries)."""
        if self._diff is None or self._diff.shape != speed.shape:
            self._diff = np.empty_like(speed)
        diff = self._diff
        np.subtract(speed, target, out=diff)
        np.multiply(diff, self.frac, out=mean_out)
        mean_out += target
        np.multiply(diff, self.e, out=speed)
        speed += target


class ScalarRotorLag:
    """`RotorLag` for one vehicle on floats (one τ for every rotor)."""

    def __init__(self, time_constant: float, dt: float) -> None:
        self.ideal = not time_constant > 0.0
        self.e = 0.0 if self.ideal else math.exp(-dt / time_constant)
        self.frac = 0.0 if self.ideal else time_constant / dt * (1.0 - self.e)

    def step(self, speed: list[float], target: list[float]) -> tuple[list[float], list[float]]:
        """(speed at the end of the step, mean speed over it), rad/s."""
        if self.ideal:
            return list(target), list(target)
        e, fr = self.e, self.frac
        if len(speed) == 4:  # the quadrotors, unrolled (the SITL's step)
            s0, s1, s2, s3 = speed
            g0, g1, g2, g3 = target
            return ([g0 + (s0 - g0) * e, g1 + (s1 - g1) * e, g2 + (s2 - g2) * e, g3 + (s3 - g3) * e],
                    [g0 + (s0 - g0) * fr, g1 + (s1 - g1) * fr, g2 + (s2 - g2) * fr, g3 + (s3 - g3) * fr])
        return ([g + (s - g) * e for s, g in zip(speed, target, strict=True)],
                [g + (s - g) * fr for s, g in zip(speed, target, strict=True)])
