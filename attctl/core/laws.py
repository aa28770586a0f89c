"""The attitude control laws (eqs. 9–16, 24–25) behind one `Law` protocol, array and scalar forms.

A law is an object with `reset()` and `step(t, state, ref) -> LawOutput`: t the
control-clock time (s), `state` an `AttitudeState` (angles rad, rates rad/s),
`ref` a `Reference` (ξ_d rad, ξ̇_d rad/s, ξ̈_d rad/s²); the output holds the torques
[u2, u3, u4] (N·m), z1 (rad) and z2 (rad/s). The array form (`BacksteppingLaw`)
broadcasts over leading batch axes of (..., 3) arrays (offline runs, Monte Carlo);
the scalar form (`ScalarBacksteppingLaw`) takes and returns tuples of three floats
(the daemon's tick). Both are the same arithmetic, checked pairwise by
tests/unit/test_twins.py.

Common structure (NOTES.md, "Control laws"):
    z1 = wrap(ξ − ξ_d)                                  (9)
    α  = ξ̇_d − k1 φ(z1)                                 (11)
    z2 = ω − α                                          (10)
    α̇  = ξ̈_d − k1 φ′(z1) ż1,  ż1 = ω − ξ̇_d              (analytic, never differenced)
    u  = J (−f_ξ + α̇ + v),    v = −z1 − k2 ψ(z2)        (14), (16), (24), (25)

with the shaping functions (attctl.core.shaping)
    CBSC   φ(z) = z                      ψ(z) = z
    SFTBSC φ(z) = sig(z)^a               ψ(z) = sig(z)^a
    NFTBSC φ(z) = sig(z)^a (1 − e^{−(z/l)²})   ψ(z) = sig(z)^a
where a = 2s − 1 is a ratio of odd positive integers in (0, 1) and
sig(z)^a = sign(z)·|z|^a, the real odd root.

`EulerKinematicsLaw` / `ScalarEulerKinematicsLaw` wrap any law for a rigid body whose
body rates are not the Euler rates (`controller.kinematics: euler`): the law runs on
(η, η̇ = W(η) ω); it asks for η̈* = u/J + f(η̇), which the body realises with
ω̇* = W⁻¹(η̈* − Ẇ ω), i.e. the torque τ = J (ω̇* − f_body(ω)) (eq. 8 with the body's
drag). Near θ = ±π/2 (|cos θ| < EULER_MIN_COS) the inner law runs on body rates.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, NamedTuple, Protocol

import numpy as np

from attctl.core.angles import (
    EULER_MIN_COS,
    body_accel,
    body_accel_scalar,
    euler_rates,
    euler_rates_scalar,
    wrap_angle,
    wrap_angle_scalar,
)
from attctl.core.model import Airframe, lumped_dynamics, lumped_dynamics_scalar
from attctl.core.shaping import PAPER_LAWS, SCALAR_SHAPES, shaping, sig, sig_scalar

__all__ = ["PAPER_LAWS", "AttitudeState", "BacksteppingLaw", "EulerKinematicsLaw", "Law", "LawOutput", "LawParams",
           "Reference", "ScalarBacksteppingLaw", "ScalarEulerKinematicsLaw", "as_vec3", "law_torque",
           "parse_exponent"]

Vec3 = tuple[float, float, float]


# ---------------------------------------------------------------------------
# Types shared by every law
# ---------------------------------------------------------------------------


class AttitudeState(NamedTuple):
    """Measured attitude: angles (φ, θ, ψ) rad, Euler ZYX body FRD w.r.t. NED; body rates (p, q, r)
    rad/s. Arrays (..., 3) for the array form, tuples of floats for the scalar form."""

    angles: Any
    rates: Any


class Reference(NamedTuple):
    """Desired attitude sample: angle ξ_d (rad), rate ξ̇_d (rad/s), acceleration ξ̈_d (rad/s²)."""

    angle: Any
    rate: Any
    accel: Any


class LawOutput(NamedTuple):
    """Result of one law step: torque [u2, u3, u4] N·m, z1 rad, z2 rad/s."""

    torque: Any
    z1: Any
    z2: Any


class Law(Protocol):
    """What every control law offers (array and scalar forms alike)."""

    name: str

    def reset(self) -> None:
        """Forget internal state (mode entry, arming, failsafe recovery)."""

    def set_params(self, params: LawParams) -> None:
        """New gains from the next step on; internal state (observers, filters) is kept."""

    def step(self, t: float, state: AttitudeState, ref: Reference) -> LawOutput:
        """Torques for `state` against `ref` at control-clock time t (s)."""


# ---------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------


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


@dataclass(frozen=True)
class LawParams:
    """Gains of the backstepping laws.

    k1, k2: positive gains (1/s); exponent: a = 2s − 1 (dimensionless, odd/odd
    in (0,1)); smoothing_width: l of eq. (11) in rad (not the arm length).
    attctl's own SNFTBSC (attctl.core.snftbsc) also uses smooth_eps: ε of its regularised
    powers (rad for z1, rad/s for z2) and observer_bw: ω_o of its disturbance observer (rad/s,
    0 = no observer); the paper's laws ignore both.
    """

    k1: float = 2.0
    k2: float = 2.0
    exponent: Fraction = Fraction(1, 7)
    smoothing_width: float = 0.1
    smooth_eps: float = 0.1
    observer_bw: float = 12.0

    @property
    def a(self) -> float:
        """The exponent 2s − 1 as a float."""
        return float(self.exponent)

    @property
    def s(self) -> float:
        """s = (1 + a)/2, in (0.5, 1)."""
        return (1.0 + float(self.exponent)) / 2.0


# ---------------------------------------------------------------------------
# The backstepping laws, array form
# ---------------------------------------------------------------------------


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
    z1 = np.subtract(angles, ref_angle)
    z1 = wrap_angle(z1, out=z1) if isinstance(z1, np.ndarray) else wrap_angle(z1)  # eq. (9), to (−π, π]
    phi, dphi = shaping(law, z1, a, params.smoothing_width)
    if not _batch_shaped(z1, (rates, ref_rate, ref_accel, inertia, drag)):
        alpha = ref_rate - k1 * phi  # eq. (11)
        z2 = rates - alpha  # eq. (10)
        alpha_dot = ref_accel - k1 * dphi * (rates - ref_rate)
        v = -z1 - k2 * (z2 if law == "cbsc" else sig(z2, a))
        f = lumped_dynamics(rates, inertia, drag, rotor_inertia, residual_rotor_speed)
        return inertia * (-f + alpha_dot + v), z1, z2  # eq. (14)
    # The same formulas, in place on temporaries of z1's shape (the batch's).
    t = np.multiply(phi, k1)
    alpha = np.subtract(ref_rate, t, out=t)  # eq. (11)
    z2 = rates - alpha  # eq. (10)
    alpha_dot = np.multiply(dphi, k1, out=dphi)
    alpha_dot *= np.subtract(rates, ref_rate, out=t)
    np.subtract(ref_accel, alpha_dot, out=alpha_dot)
    k2s = np.multiply(z2 if law == "cbsc" else sig(z2, a), k2, out=t)
    v = np.negative(z1)
    v -= k2s
    f = lumped_dynamics(rates, inertia, drag, rotor_inertia, residual_rotor_speed)
    if f.shape != z1.shape:
        return inertia * (-f + alpha_dot + v), z1, z2
    u = np.negative(f, out=f)
    u += alpha_dot
    u += v
    u *= inertia  # eq. (14)
    return u, z1, z2


def _batch_shaped(z: np.ndarray, others: tuple) -> bool:
    """True when z is an array of the full broadcast shape: each of `others` has z's shape, its last
    axis only, or none (the in-place forms of `law_torque` apply)."""
    if not isinstance(z, np.ndarray) or z.ndim == 0:
        return False
    shape = z.shape
    return all(np.shape(v) in (shape, shape[-1:], ()) for v in others)


class BacksteppingLaw:
    """CBSC / SFTBSC / NFTBSC bound to gains and an airframe model, array form (broadcasts).

    The laws have no internal state: `reset()` does nothing; t is part of the protocol.
    """

    def __init__(self, name: str, params: LawParams, airframe: Airframe) -> None:
        if name not in PAPER_LAWS:
            raise KeyError(f"unknown law {name!r}; choose one of {', '.join(PAPER_LAWS)}")
        self.name = name
        self.params = params
        self.airframe = airframe
        self._inertia = airframe.inertia_array
        self._drag = airframe.drag_array

    def reset(self) -> None:
        """Forget internal state (none for these laws)."""

    def set_params(self, params: LawParams) -> None:
        """New gains from the next step on."""
        self.params = params

    def step(self, t: float, state: AttitudeState, ref: Reference) -> LawOutput:
        """Torques for state (angles rad, rates rad/s) at time t (s) against `ref`."""
        u, z1, z2 = law_torque(
            self.name, np.asarray(state.angles, dtype=float), np.asarray(state.rates, dtype=float),
            np.asarray(ref.angle, dtype=float), np.asarray(ref.rate, dtype=float),
            np.asarray(ref.accel, dtype=float), self.params, self._inertia, self._drag,
            self.airframe.rotor_inertia, self.airframe.residual_rotor_speed)
        return LawOutput(u, z1, z2)


# ---------------------------------------------------------------------------
# The backstepping laws, scalar form
# ---------------------------------------------------------------------------


class ScalarBacksteppingLaw:
    """`BacksteppingLaw` for one vehicle on floats: same equations, same evaluation order and the
    same special cases (SFTBSC's floor on φ′, NFTBSC's φ′(0) = 0). State, reference and output
    vectors are tuples of three floats (roll, pitch, yaw)."""

    def __init__(self, name: str, params: LawParams, airframe: Airframe) -> None:
        if name not in PAPER_LAWS:
            raise KeyError(f"unknown law {name!r}; choose one of {', '.join(PAPER_LAWS)}")
        self.name = name
        self.airframe = airframe
        self.set_params(params)
        self._j: Vec3 = tuple(float(v) for v in airframe.inertia)  # type: ignore[assignment]
        self._drag: Vec3 = tuple(float(v) for v in airframe.drag)  # type: ignore[assignment]
        self._jr_or = float(np.asarray(airframe.rotor_inertia) * np.asarray(airframe.residual_rotor_speed))
        self._shape = SCALAR_SHAPES[name]
        self._linear_v = name == "cbsc"

    def reset(self) -> None:
        """Forget internal state (none for these laws)."""

    def set_params(self, params: LawParams) -> None:
        """New gains from the next step on."""
        self.params = params
        self._a = params.a
        self._k1 = float(params.k1)
        self._k2 = float(params.k2)
        self._width = float(params.smoothing_width)

    def constants(self) -> tuple[float, ...]:
        """What `step` computes with: k1, k2 (1/s), a, l (rad), J (kg·m², 3), drag (N·m·s², 3), Jr·Ω_r (kg·m²/s)."""
        return (self._k1, self._k2, self._a, self._width, *self._j, *self._drag, self._jr_or)

    def step(self, t: float, state: AttitudeState, ref: Reference) -> LawOutput:
        """Torques [u2, u3, u4] (N·m), z1 (rad), z2 (rad/s) for one state against one reference."""
        a, k1, k2, width = self._a, self._k1, self._k2, self._width
        shape = self._shape
        angles, rates = state
        # Plain floats from here on (numpy scalars would be slower and would warn instead of following
        # the IEEE rules the array form's np.errstate blocks choose).
        p, q, r = float(rates[0]), float(rates[1]), float(rates[2])
        ra, rr, rc = ref.angle, ref.rate, ref.accel
        rr0, rr1, rr2 = float(rr[0]), float(rr[1]), float(rr[2])
        f0, f1, f2 = lumped_dynamics_scalar(p, q, r, self._j, self._drag, self._jr_or)
        z1_0 = wrap_angle_scalar(float(angles[0]) - float(ra[0]))
        z1_1 = wrap_angle_scalar(float(angles[1]) - float(ra[1]))
        z1_2 = wrap_angle_scalar(float(angles[2]) - float(ra[2]))
        phi0, dphi0 = shape(z1_0, a, width)
        phi1, dphi1 = shape(z1_1, a, width)
        phi2, dphi2 = shape(z1_2, a, width)
        z2_0 = p - (rr0 - k1 * phi0)
        z2_1 = q - (rr1 - k1 * phi1)
        z2_2 = r - (rr2 - k1 * phi2)
        ad0 = float(rc[0]) - k1 * dphi0 * (p - rr0)
        ad1 = float(rc[1]) - k1 * dphi1 * (q - rr1)
        ad2 = float(rc[2]) - k1 * dphi2 * (r - rr2)
        if self._linear_v:
            s0, s1, s2 = z2_0, z2_1, z2_2
        else:
            s0, s1, s2 = sig_scalar(z2_0, a), sig_scalar(z2_1, a), sig_scalar(z2_2, a)
        jx, jy, jz = self._j
        u = (jx * (-f0 + ad0 + (-z1_0 - k2 * s0)),
             jy * (-f1 + ad1 + (-z1_1 - k2 * s1)),
             jz * (-f2 + ad2 + (-z1_2 - k2 * s2)))
        return LawOutput(u, (z1_0, z1_1, z1_2), (z2_0, z2_1, z2_2))


# ---------------------------------------------------------------------------
# Euler kinematics wrapper (controller.kinematics: euler), both forms
# ---------------------------------------------------------------------------


class EulerKinematicsLaw:
    """Any array-form law flown on Euler rates with its torque mapped through the rigid-body kinematics
    (module docstring). `signed_drag`: the body's drag model in f_body (k·ω|ω| when True)."""

    def __init__(self, inner: Law, airframe: Airframe, signed_drag: bool = True) -> None:
        self.inner = inner
        self.name = inner.name
        self.airframe = airframe
        self.signed_drag = signed_drag
        self._j = airframe.inertia_array
        self._drag = airframe.drag_array

    def reset(self) -> None:
        self.inner.reset()

    def set_params(self, params: LawParams) -> None:
        self.inner.set_params(params)

    def step(self, t: float, state: AttitudeState, ref: Reference) -> LawOutput:
        angles = np.asarray(state.angles, dtype=float)
        rates = np.asarray(state.rates, dtype=float)
        ok = np.abs(np.cos(angles[..., 1])) >= EULER_MIN_COS
        with np.errstate(all="ignore"):
            eta_dot = np.where(ok[..., None], euler_rates(angles, rates), rates)
        out = self.inner.step(t, AttitudeState(angles, eta_dot), ref)
        af, J = self.airframe, self._j
        with np.errstate(all="ignore"):
            f_eta = lumped_dynamics(eta_dot, J, self._drag, af.rotor_inertia, af.residual_rotor_speed)
            eta_ddot = np.asarray(out.torque) / J + f_eta
            omega_dot = body_accel(angles, rates, eta_dot, eta_ddot)
            f_body = lumped_dynamics(rates, J, self._drag, af.rotor_inertia, af.residual_rotor_speed,
                                     signed_drag=self.signed_drag)
            tau = J * (omega_dot - f_body)
        return LawOutput(np.where(ok[..., None], tau, out.torque), out.z1, out.z2)


class ScalarEulerKinematicsLaw:
    """`EulerKinematicsLaw` for one vehicle on floats."""

    def __init__(self, inner: Law, airframe: Airframe, signed_drag: bool = True) -> None:
        self.inner = inner
        self.name = inner.name
        self.airframe = airframe
        self.signed_drag = signed_drag
        self._j: Vec3 = tuple(float(v) for v in airframe.inertia)  # type: ignore[assignment]
        self._drag: Vec3 = tuple(float(v) for v in airframe.drag)  # type: ignore[assignment]
        self._jr_or = float(np.asarray(airframe.rotor_inertia) * np.asarray(airframe.residual_rotor_speed))

    def reset(self) -> None:
        self.inner.reset()

    def set_params(self, params: LawParams) -> None:
        self.inner.set_params(params)

    def step(self, t: float, state: AttitudeState, ref: Reference) -> LawOutput:
        angles, rates = state
        if not abs(math.cos(angles[1])) >= EULER_MIN_COS:
            return self.inner.step(t, state, ref)
        eta_dot = euler_rates_scalar(angles, rates)
        out = self.inner.step(t, AttitudeState(angles, eta_dot), ref)
        J, drag, jr_or = self._j, self._drag, self._jr_or
        fe = lumped_dynamics_scalar(eta_dot[0], eta_dot[1], eta_dot[2], J, drag, jr_or)
        u = out.torque
        eta_ddot = (u[0] / J[0] + fe[0], u[1] / J[1] + fe[1], u[2] / J[2] + fe[2])
        wd = body_accel_scalar(angles, rates, eta_dot, eta_ddot)
        fb = lumped_dynamics_scalar(rates[0], rates[1], rates[2], J, drag, jr_or, self.signed_drag)
        tau = (J[0] * (wd[0] - fb[0]), J[1] * (wd[1] - fb[1]), J[2] * (wd[2] - fb[2]))
        return LawOutput(tau, out.z1, out.z2)


def as_vec3(v: Sequence[float]) -> Vec3:
    """Three floats from any sequence (tuple, list, numpy array)."""
    a, b, c = (float(x) for x in v)
    return (a, b, c)
