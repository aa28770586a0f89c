"""The three attitude control laws (eqs. 9–16, 24–25) behind one interface.

Pure numpy, no I/O, time passed in. All functions broadcast over a leading
batch axis: `angles`, `rates` and the reference are (..., 3) arrays ordered
(roll, pitch, yaw) in rad and rad/s; torques are (..., 3) [u2, u3, u4] in N·m.

Common structure (NOTES.md, "Control laws"):
    z1 = wrap(ξ − ξ_d)                                  (9)
    α  = ξ̇_d − k1 φ(z1)                                 (11)
    z2 = ω − α                                          (10)
    α̇  = ξ̈_d − k1 φ′(z1) ż1,  ż1 = ω − ξ̇_d              (analytic, never differenced)
    u  = J (−f_ξ + α̇ + v),    v = −z1 − k2 ψ(z2)        (14), (16), (24), (25)

with the shaping functions
    CBSC   φ(z) = z                      ψ(z) = z
    SFTBSC φ(z) = sig(z)^a               ψ(z) = sig(z)^a
    NFTBSC φ(z) = sig(z)^a (1 − e^{−(z/l)²})   ψ(z) = sig(z)^a
where a = 2s − 1 is a ratio of odd positive integers in (0, 1) and
sig(z)^a = sign(z)·|z|^a, the real odd root.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from attctl.model import Airframe, lumped_dynamics, wrap_angle

LAW_NAMES = ("cbsc", "sftbsc", "nftbsc")
LAW_IDS = {"cbsc": 0, "sftbsc": 1, "nftbsc": 2}  # ATC_LAW parameter values
LAW_LABELS = {"cbsc": "CBSC", "sftbsc": "SFTBSC", "nftbsc": "Proposed (NFTBSC)"}

#: |z1| (rad) below which SFTBSC's φ′ is evaluated at this floor. φ′ = a|z|^(a−1)
#: is infinite at z = 0 exactly; the floor keeps the output finite (the
#: singularity is still visible: at 1e-15 rad, φ′ ≈ 1e12).
SFTBSC_Z_FLOOR = 1e-15


def parse_exponent(value: str | float | int | Fraction) -> Fraction:
    """Parse the finite-time exponent a = 2s − 1 and validate it.

    Accepts "1/7", Fraction(1, 7) or a float that is close to such a ratio.
    Raises ValueError unless a = p/q with p, q odd positive integers and 0 < a < 1
    (equivalently 0.5 < s < 1, as section III requires).
    """
    if isinstance(value, bool):
        raise ValueError(f"exponent must be a ratio of odd integers like '1/7', got {value!r}")
    if isinstance(value, Fraction):
        frac = value
    elif isinstance(value, str) and "/" not in value:
        try:
            return parse_exponent(float(value))
        except ValueError as exc:
            raise ValueError(f"exponent {value!r} is not a ratio like '1/7'") from exc
    elif isinstance(value, str):
        try:
            frac = Fraction(value.strip())
        except (ValueError, ZeroDivisionError) as exc:
            raise ValueError(f"exponent {value!r} is not a ratio like '1/7'") from exc
    elif isinstance(value, int | float):
        if not np.isfinite(value):
            raise ValueError(f"exponent must be finite, got {value!r}")
        frac = Fraction(value).limit_denominator(999)
        if abs(float(frac) - float(value)) > 1e-6 * max(1.0, abs(float(value))):
            raise ValueError(f"exponent {value!r} is not a ratio of small odd integers")
    else:
        raise ValueError(f"exponent must be a ratio like '1/7', got {type(value).__name__}")
    if not (0 < frac < 1):
        raise ValueError(f"exponent a = 2s-1 must lie in (0, 1), got {frac}")
    if frac.numerator % 2 == 0 or frac.denominator % 2 == 0:
        raise ValueError(f"exponent a = 2s-1 must be a ratio of odd integers, got {frac}")
    return frac


def sig(z: np.ndarray, a: float) -> np.ndarray:
    """sig(z)^a = sign(z)·|z|^a, the real odd root for a = odd/odd."""
    return np.sign(z) * np.abs(z) ** a


@dataclass(frozen=True)
class LawParams:
    """Gains of the backstepping laws.

    k1, k2: positive gains (1/s); exponent: a = 2s − 1 (dimensionless, odd/odd
    in (0,1)); smoothing_width: l of eq. (11) in rad (not the arm length).
    """

    k1: float = 2.0
    k2: float = 2.0
    exponent: Fraction = Fraction(1, 7)
    smoothing_width: float = 0.1

    @property
    def a(self) -> float:
        """The exponent 2s − 1 as a float."""
        return float(self.exponent)

    @property
    def s(self) -> float:
        """s = (1 + a)/2, in (0.5, 1)."""
        return (1.0 + float(self.exponent)) / 2.0


def shaping(law: str, z: np.ndarray, a: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """The virtual-control shaping φ(z) and its derivative φ′(z) for `law`.

    z in rad; returns (φ, φ′). NFTBSC's φ′ is 0 at z = 0 (its limit).
    """
    if law == "cbsc":
        return z, np.ones_like(z)
    absz = np.abs(z)
    if law == "sftbsc":
        phi = np.sign(z) * absz**a
        dphi = a * np.maximum(absz, SFTBSC_Z_FLOOR) ** (a - 1.0)
        return phi, dphi
    if law == "nftbsc":
        with np.errstate(over="ignore"):
            x = (z / width) ** 2  # may overflow to inf for a tiny l: then gate = 1, e^{−x} = 0
        gate = -np.expm1(-x)  # 1 − e^{−(z/l)²}, accurate for small z
        ex = np.exp(-x)
        pa = absz**a
        phi = np.sign(z) * pa * gate
        nz = absz > 0.0
        safe = np.where(nz, absz, 1.0)
        # φ′ = |z|^(a−1) [a (1 − e^{−x}) + 2x e^{−x}], x = (z/l)²; the second term is
        # sig(z)^a (2z/l²) e^{−x} written without 1/l² (which overflows for a tiny l).
        with np.errstate(over="ignore", invalid="ignore"):
            xe = np.where(np.isfinite(x), x * ex, 0.0)
            dphi = safe ** (a - 1.0) * (a * gate + 2.0 * xe)
        # Non-finite only when |z| is so small that |z|^(a−1) overflows: φ′ → 0 there.
        return phi, np.where(nz & np.isfinite(dphi), dphi, 0.0)
    raise KeyError(f"unknown law {law!r}; choose one of {', '.join(LAW_NAMES)}")


def law_torque(
    law: str,
    angles: np.ndarray,
    rates: np.ndarray,
    ref_angle: np.ndarray,
    ref_rate: np.ndarray,
    ref_accel: np.ndarray,
    params: LawParams,
    inertia: np.ndarray,
    drag: np.ndarray,
    rotor_inertia: float | np.ndarray,
    residual_rotor_speed: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Torques [u2, u3, u4] (N·m) of `law`, with z1 (rad) and z2 (rad/s).

    Vectorised: every array argument broadcasts against (..., 3).
    """
    a = params.a
    k1, k2 = params.k1, params.k2
    z1 = wrap_angle(angles - ref_angle)  # eq. (9), wrapped to (−π, π]
    phi, dphi = shaping(law, z1, a, params.smoothing_width)
    alpha = ref_rate - k1 * phi  # eq. (11)
    z2 = rates - alpha  # eq. (10)
    alpha_dot = ref_accel - k1 * dphi * (rates - ref_rate)
    v = -z1 - k2 * (z2 if law == "cbsc" else sig(z2, a))
    f = lumped_dynamics(rates, inertia, drag, rotor_inertia, residual_rotor_speed)
    u = inertia * (-f + alpha_dot + v)  # eq. (14)
    return u, z1, z2


@dataclass(frozen=True)
class Reference:
    """Desired attitude sample: angle ξ_d (rad), rate ξ̇_d (rad/s), acceleration ξ̈_d (rad/s²), each (..., 3)."""

    angle: np.ndarray
    rate: np.ndarray
    accel: np.ndarray


@dataclass(frozen=True)
class LawOutput:
    """Result of one law step: torque [u2,u3,u4] N·m, z1 rad, z2 rad/s."""

    torque: np.ndarray
    z1: np.ndarray
    z2: np.ndarray


class ControlLaw:
    """One of CBSC / SFTBSC / NFTBSC bound to gains and an airframe model.

    `step(t, angles, rates, ref)` is pure: the laws have no internal state, so
    `reset()` does nothing, but it is part of the interface for laws that do.
    """

    def __init__(self, name: str, params: LawParams, airframe: Airframe) -> None:
        if name not in LAW_NAMES:
            raise KeyError(f"unknown law {name!r}; choose one of {', '.join(LAW_NAMES)}")
        self.name = name
        self.params = params
        self.airframe = airframe
        self._inertia = airframe.inertia_array
        self._drag = airframe.drag_array

    def reset(self) -> None:
        """Forget internal state (none for these laws)."""

    def step(self, t: float, angles: np.ndarray, rates: np.ndarray, ref: Reference) -> LawOutput:
        """Torques for state (angles rad, rates rad/s) at time t (s) against `ref`."""
        del t  # the laws are time-invariant; t is part of the interface
        u, z1, z2 = law_torque(
            self.name,
            np.asarray(angles, dtype=float),
            np.asarray(rates, dtype=float),
            ref.angle,
            ref.rate,
            ref.accel,
            self.params,
            self._inertia,
            self._drag,
            self.airframe.rotor_inertia,
            self.airframe.residual_rotor_speed,
        )
        return LawOutput(u, z1, z2)


def make_law(name: str, params: LawParams, airframe: Airframe) -> ControlLaw:
    """Registry entry point: the law called `name` ("cbsc", "sftbsc", "nftbsc")."""
    return ControlLaw(name, params, airframe)
