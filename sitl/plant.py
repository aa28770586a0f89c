"""Plant models and RK4 integration (pure numpy, no I/O).

State layout (..., 6): [φ, θ, ψ, p, q, r] — angles in rad, rates in rad/s.
(The paper writes x = [φ, p, θ, q, ψ, r]; `from_paper_order` converts.)

`paper` model (eqs. 1–3, 7–8): ξ̇ = ω, ω̇ = u/J + f_ξ(ω), with p, q, r equal to
the Euler rates, the drag as printed (k·ω²) and Ω_r constant unless given.
The torque is held constant over each integration step (zero-order hold).

`rigid_body` model: state (..., 7) [qw, qx, qy, qz, p, q, r], quaternion
kinematics with body rates (see the section below). Rotors: first-order lag
from command to speed, bounded (`rotor_target_speed`, `rotor_lag_step`);
Ω_r from the rotors is `residual_from_rotors` (Ω1 − Ω2 + Ω3 − Ω4, re-exported
from attctl.core.model), passed as `residual_rotor_speed` to either model.
Scalar single-vehicle steppers (`ScalarPaperStepper`, `ScalarRigidBodyStepper`)
implement the same RK4 on floats for the SITL server's hot path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from attctl.core.angles import euler_to_quat, quat_multiply, quat_to_dcm
from attctl.core.model import lumped_dynamics, lumped_dynamics_scalar

#: The paper's initial state x(0) = [φ, p, θ, q, ψ, r] of section IV.
PAPER_X0_PAPER_ORDER = (0.39, 0.48, 0.25, 1.0, 0.3, 0.1)


def from_paper_order(x: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """[φ, p, θ, q, ψ, r] → [φ, θ, ψ, p, q, r]."""
    x = np.asarray(x, dtype=float)
    return x[..., [0, 2, 4, 1, 3, 5]]


PAPER_X0 = from_paper_order(PAPER_X0_PAPER_ORDER)

__all__ = ["PAPER_X0", "PAPER_X0_PAPER_ORDER", "PaperBatchStepper", "PaperPlantParams", "RigidBodyParams",
           "ScalarPaperStepper", "ScalarRigidBodyStepper", "angular_momentum_ned", "from_paper_order", "paper_rhs",
           "paper_step", "rigid_body_rhs", "rigid_body_state", "rigid_body_step", "rk4_step", "rotational_energy"]


@dataclass(frozen=True)
class PaperPlantParams:
    """Parameters of the paper model; arrays broadcast over a batch axis.

    inertia (...,3) kg·m², drag (...,3) N·m·s², rotor_inertia kg·m², residual_rotor_speed
    rad/s (used when no rotor speeds are passed), signed_drag: k·ω|ω| instead of k·ω².
    """

    inertia: np.ndarray
    drag: np.ndarray
    rotor_inertia: float | np.ndarray
    residual_rotor_speed: float | np.ndarray
    signed_drag: bool = False


def paper_rhs(
    x: np.ndarray,
    torque: np.ndarray,
    params: PaperPlantParams,
    residual_rotor_speed: np.ndarray | float | None = None,
    disturbance: np.ndarray | float = 0.0,
) -> np.ndarray:
    """ẋ of the paper model for state x (...,6), torque [u2,u3,u4] N·m (...,3).

    residual_rotor_speed overrides the constant Ω_r (rad/s), e.g. Ω1−Ω2+Ω3−Ω4;
    disturbance is an external torque (N·m) added to u.
    """
    omega_r = params.residual_rotor_speed if residual_rotor_speed is None else residual_rotor_speed
    rates = x[..., 3:]
    f = lumped_dynamics(rates, params.inertia, params.drag, params.rotor_inertia, omega_r,
                        signed_drag=params.signed_drag)
    acc = (torque + disturbance) / params.inertia + f
    return np.concatenate([rates, acc], axis=-1)


def rk4_step(rhs, x: np.ndarray, dt: float, *args, **kwargs) -> np.ndarray:
    """One classical RK4 step of ẋ = rhs(x, *args) over dt (s), inputs held."""
    k1 = rhs(x, *args, **kwargs)
    k2 = rhs(x + 0.5 * dt * k1, *args, **kwargs)
    k3 = rhs(x + 0.5 * dt * k2, *args, **kwargs)
    k4 = rhs(x + dt * k3, *args, **kwargs)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def paper_step(
    x: np.ndarray,
    torque: np.ndarray,
    params: PaperPlantParams,
    dt: float,
    substeps: int = 1,
    residual_rotor_speed: np.ndarray | float | None = None,
    disturbance: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Advance the paper model by dt (s) with the torque held, in `substeps` RK4 steps."""
    h = dt / substeps
    for _ in range(substeps):
        x = rk4_step(paper_rhs, x, h, torque, params, residual_rotor_speed, disturbance)
    return x


class PaperBatchStepper:
    """`paper_step` for a batch of B runs, in place, on separate C-contiguous angle and rate arrays.

    The same arithmetic as `paper_step(x, torque, params, dt, substeps)` (same operations in the same
    order, so the same bits; tests/unit/test_plant.py) with what does not change between calls
    hoisted: the per-run constants of eq. (8) (J_y − J_z, …, J_r Ω_r), the torque term (u + 0)/J
    (held over the step), the RK4 intermediate angles (the paper model's ẋ does not depend on
    them) and every temporary (buffers allocated once). Ω_r is the constant of `params`; no
    external disturbance. For the Monte Carlo loop (sitl/montecarlo/simulation.py).
    """

    def __init__(self, params: PaperPlantParams, n: int) -> None:
        def rows(v: float | np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
            return np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=float), shape))

        J = rows(params.inertia, (n, 3))
        self.J, self.drag, self.signed = J, rows(params.drag, (n, 3)), params.signed_drag
        jx, jy, jz = J[:, 0], J[:, 1], J[:, 2]
        self.cross = (jy - jz, jz - jx, jx - jy)  # the Euler terms' inertia differences, eqs. (1)–(3)
        self.jr_or = rows(np.asarray(params.rotor_inertia) * np.asarray(params.residual_rotor_speed), (n,))
        e = lambda: np.empty((n, 3))  # noqa: E731
        self.a, self.f, self.d, self.w, self.sw, self.sa, self.tmp = e(), e(), e(), e(), e(), e(), e()
        self.t1 = np.empty(n)

    def _acc(self, w: np.ndarray, out: np.ndarray) -> np.ndarray:
        """ω̇ = (u + 0)/J + f_ξ(ω) (eq. 8, `lumped_dynamics`' order of operations) into `out`."""
        f, d, t1, (cx, cy, cz), jr_or = self.f, self.d, self.t1, self.cross, self.jr_or
        p, q, r = w[:, 0], w[:, 1], w[:, 2]
        np.multiply(self.drag, w, out=d)
        if self.signed:
            np.multiply(d, np.abs(w, out=out), out=d)
        else:
            d *= w
        f0, f1, f2 = f[:, 0], f[:, 1], f[:, 2]
        np.multiply(q, r, out=f0)
        f0 *= cx
        f0 -= d[:, 0]
        f0 -= np.multiply(jr_or, q, out=t1)
        np.multiply(p, r, out=f1)
        f1 *= cy
        f1 -= d[:, 1]
        f1 += np.multiply(jr_or, p, out=t1)
        np.multiply(p, q, out=f2)
        f2 *= cz
        f2 -= d[:, 2]
        f /= self.J
        return np.add(self.a, f, out=out)

    def step(self, angles: np.ndarray, rates: np.ndarray, torque: np.ndarray, dt: float, substeps: int = 1,
             angles_out: np.ndarray | None = None, rates_out: np.ndarray | None = None) -> None:
        """Advance (angles (B, 3) rad, rates (B, 3) rad/s) by dt (s) with the torque [u2, u3, u4] (B, 3)
        N·m held, in `substeps` RK4 steps; the new state goes to (angles_out, rates_out), by default the
        inputs themselves (in place)."""
        angles_out = angles if angles_out is None else angles_out
        rates_out = rates if rates_out is None else rates_out
        a, w, sw, sa, tmp = self.a, self.w, self.sw, self.sa, self.tmp
        np.add(torque, 0.0, out=a)  # (u + disturbance)/J, as paper_rhs (−0 + 0 = +0 included)
        a /= self.J
        h = dt / substeps
        hh, c = 0.5 * h, h / 6.0
        for _ in range(substeps):
            # k_i = (ω_i, ω̇(ω_i)); ω2 = ω + h/2 ω̇1, ω3 = ω + h/2 ω̇2, ω4 = ω + h ω̇3 (the stages' angles are
            # never needed); running sums Σ = ((k1 + 2 k2) + 2 k3) + k4, in paper_step's order.
            self._acc(rates, sw)  # sw: Σ of the rate derivatives, = ω̇1
            np.multiply(sw, hh, out=w)
            w += rates  # ω2
            np.multiply(w, 2.0, out=sa)
            sa += rates  # sa: Σ of the angle derivatives, = ω1 + 2 ω2
            for stage in (2, 3, 4):
                self._acc(w, tmp)  # ω̇2, ω̇3, ω̇4
                if stage == 4:
                    sw += tmp
                    sa += w
                    break
                sw += np.multiply(tmp, 2.0, out=self.d)  # (d is free between calls of _acc)
                np.multiply(tmp, hh if stage == 2 else h, out=w)
                w += rates  # ω3, ω4
                if stage == 2:
                    sa += np.multiply(w, 2.0, out=self.d)
            sa *= c
            np.add(angles, sa, out=angles_out)
            sw *= c
            np.add(rates, sw, out=rates_out)
            angles, rates = angles_out, rates_out


# ---------------------------------------------------------------------------
# Rigid-body model (quaternion state)
# ---------------------------------------------------------------------------
#
# State layout (..., 7): [qw, qx, qy, qz, p, q, r] — unit quaternion of body FRD
# w.r.t. NED (Hamilton convention, scalar first) and body rates in rad/s.
#
#   q̇ = ½ q ⊗ (0, ω)
#   J ω̇ = τ + τ_ext − ω × Jω − ω × (0, 0, Jr Ω_r) − drag(ω)
#
# The gyroscopic term −ω × (0, 0, Jr Ω_r) = (−Jr q Ω_r, +Jr p Ω_r, 0) and the
# Euler term −ω × Jω are exactly those of eqs. (1)–(3), so ω̇ reuses
# `lumped_dynamics` (eq. 8); what differs from the paper model is the
# kinematics: here p, q, r are body rates, not the Euler rates. (The reaction
# torque Jr Ω̇_r about z of accelerating rotors is neglected, as in the paper.)
# Drag is k·ω|ω| (opposing the motion) by default for this model.


@dataclass(frozen=True)
class RigidBodyParams:
    """Rigid-body parameters; same meaning and units as `PaperPlantParams`.

    signed_drag defaults to True here: drag torque −k·ω|ω| opposes the rotation.
    """

    inertia: np.ndarray
    drag: np.ndarray
    rotor_inertia: float | np.ndarray
    residual_rotor_speed: float | np.ndarray
    signed_drag: bool = True


def rigid_body_state(angles: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """State (...,7) from Euler ZYX angles (rad) and body rates (rad/s)."""
    return np.concatenate([euler_to_quat(angles), np.asarray(rates, dtype=float)], axis=-1)


def rigid_body_rhs(
    x: np.ndarray,
    torque: np.ndarray,
    params: RigidBodyParams,
    residual_rotor_speed: np.ndarray | float | None = None,
    disturbance: np.ndarray | float = 0.0,
) -> np.ndarray:
    """ẋ of the rigid body for state x (...,7), torque [u2,u3,u4] N·m (...,3), external torque N·m."""
    omega_r = params.residual_rotor_speed if residual_rotor_speed is None else residual_rotor_speed
    quat, rates = x[..., :4], x[..., 4:]
    pure = np.concatenate([np.zeros(rates.shape[:-1] + (1,)), rates], axis=-1)
    qdot = 0.5 * quat_multiply(quat, pure)
    f = lumped_dynamics(rates, params.inertia, params.drag, params.rotor_inertia, omega_r,
                        signed_drag=params.signed_drag)
    wdot = (torque + disturbance) / params.inertia + f
    return np.concatenate([qdot, wdot], axis=-1)


def rigid_body_step(
    x: np.ndarray,
    torque: np.ndarray,
    params: RigidBodyParams,
    dt: float,
    substeps: int = 1,
    residual_rotor_speed: np.ndarray | float | None = None,
    disturbance: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Advance the rigid body by dt (s), inputs held, in `substeps` RK4 steps; the quaternion is
    renormalised after each step."""
    h = dt / substeps
    for _ in range(substeps):
        x = rk4_step(rigid_body_rhs, x, h, torque, params, residual_rotor_speed, disturbance)
        norm = np.linalg.norm(x[..., :4], axis=-1, keepdims=True)
        x = np.concatenate([x[..., :4] / norm, x[..., 4:]], axis=-1)
    return x


def rotational_energy(rates: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """½ ωᵀ J ω (J), for body rates (...,3) rad/s and principal inertia (...,3) kg·m²."""
    rates = np.asarray(rates, dtype=float)
    return 0.5 * np.sum(inertia * rates * rates, axis=-1)


def angular_momentum_ned(x: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """Angular momentum R(q) J ω in NED (kg·m²/s) of rigid-body states x (...,7)."""
    h_body = inertia * x[..., 4:]
    return np.einsum("...ij,...j->...i", quat_to_dcm(x[..., :4]), h_body)


# ---------------------------------------------------------------------------
# Scalar single-vehicle steppers (the SITL server's hot path)
# ---------------------------------------------------------------------------
#
# The same equations and the same RK4 as `paper_step` / `rigid_body_step`,
# written on Python floats for one vehicle: a numpy call costs about a
# microsecond, and a batch-friendly RK4 step of a 6-state makes ~100 of them.
# tests/unit/test_plant.py keeps these equal to the numpy versions (to
# rounding, ~1e-15 relative).


class ScalarPaperStepper:
    """`paper_step` for one vehicle on floats: state [φ, θ, ψ, p, q, r] (rad, rad/s) as a list."""

    def __init__(self, params: PaperPlantParams) -> None:
        j = np.broadcast_to(np.asarray(params.inertia, dtype=float), (3,))
        k = np.broadcast_to(np.asarray(params.drag, dtype=float), (3,))
        self.jx, self.jy, self.jz = (float(v) for v in j)
        self.inertia = (self.jx, self.jy, self.jz)
        self.drag = tuple(float(v) for v in k)
        self.jr = float(params.rotor_inertia)
        self.omega_r = float(params.residual_rotor_speed)
        self.signed = bool(params.signed_drag)

    def _acc(self, p: float, q: float, r: float, a0: float, a1: float, a2: float,
             jro: float) -> tuple[float, float, float]:
        """ω̇ = u/J + f_ξ(ω) (eq. 8), u/J = (a0, a1, a2) precomputed."""
        f0, f1, f2 = lumped_dynamics_scalar(p, q, r, self.inertia, self.drag, jro, self.signed)
        return (a0 + f0, a1 + f1, a2 + f2)

    def step(self, x: list[float], torque: tuple[float, float, float], dt: float, substeps: int = 1,
             residual_rotor_speed: float | None = None,
             disturbance: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> list[float]:
        """Advance x by dt (s) with torque [u2,u3,u4] N·m and external torque held."""
        jro = self.jr * (self.omega_r if residual_rotor_speed is None else residual_rotor_speed)
        a0 = (torque[0] + disturbance[0]) / self.jx
        a1 = (torque[1] + disturbance[1]) / self.jy
        a2 = (torque[2] + disturbance[2]) / self.jz
        f, g, s, p, q, r = x
        h = dt / substeps
        acc = self._acc
        for _ in range(substeps):
            k1 = acc(p, q, r, a0, a1, a2, jro)
            p2, q2, r2 = p + 0.5 * h * k1[0], q + 0.5 * h * k1[1], r + 0.5 * h * k1[2]
            k2 = acc(p2, q2, r2, a0, a1, a2, jro)
            p3, q3, r3 = p + 0.5 * h * k2[0], q + 0.5 * h * k2[1], r + 0.5 * h * k2[2]
            k3 = acc(p3, q3, r3, a0, a1, a2, jro)
            p4, q4, r4 = p + h * k3[0], q + h * k3[1], r + h * k3[2]
            k4 = acc(p4, q4, r4, a0, a1, a2, jro)
            c = h / 6.0
            f = f + c * (p + 2.0 * p2 + 2.0 * p3 + p4)
            g = g + c * (q + 2.0 * q2 + 2.0 * q3 + q4)
            s = s + c * (r + 2.0 * r2 + 2.0 * r3 + r4)
            p = p + c * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            q = q + c * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            r = r + c * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        return [f, g, s, p, q, r]


class ScalarRigidBodyStepper(ScalarPaperStepper):
    """`rigid_body_step` for one vehicle on floats: state [qw, qx, qy, qz, p, q, r] as a list."""

    def step(self, x: list[float], torque: tuple[float, float, float], dt: float, substeps: int = 1,
             residual_rotor_speed: float | None = None,
             disturbance: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> list[float]:
        jro = self.jr * (self.omega_r if residual_rotor_speed is None else residual_rotor_speed)
        a0 = (torque[0] + disturbance[0]) / self.jx
        a1 = (torque[1] + disturbance[1]) / self.jy
        a2 = (torque[2] + disturbance[2]) / self.jz
        w, x1, y, z, p, q, r = x
        h = dt / substeps
        acc = self._acc
        for _ in range(substeps):
            c1 = (-0.5 * (x1 * p + y * q + z * r), 0.5 * (w * p + y * r - z * q),
                  0.5 * (w * q + z * p - x1 * r), 0.5 * (w * r + x1 * q - y * p))
            k1 = acc(p, q, r, a0, a1, a2, jro)
            hh = 0.5 * h
            w2, x2, y2, z2 = w + hh * c1[0], x1 + hh * c1[1], y + hh * c1[2], z + hh * c1[3]
            p2, q2, r2 = p + hh * k1[0], q + hh * k1[1], r + hh * k1[2]
            c2 = (-0.5 * (x2 * p2 + y2 * q2 + z2 * r2), 0.5 * (w2 * p2 + y2 * r2 - z2 * q2),
                  0.5 * (w2 * q2 + z2 * p2 - x2 * r2), 0.5 * (w2 * r2 + x2 * q2 - y2 * p2))
            k2 = acc(p2, q2, r2, a0, a1, a2, jro)
            w3, x3, y3, z3 = w + hh * c2[0], x1 + hh * c2[1], y + hh * c2[2], z + hh * c2[3]
            p3, q3, r3 = p + hh * k2[0], q + hh * k2[1], r + hh * k2[2]
            c3 = (-0.5 * (x3 * p3 + y3 * q3 + z3 * r3), 0.5 * (w3 * p3 + y3 * r3 - z3 * q3),
                  0.5 * (w3 * q3 + z3 * p3 - x3 * r3), 0.5 * (w3 * r3 + x3 * q3 - y3 * p3))
            k3 = acc(p3, q3, r3, a0, a1, a2, jro)
            w4, x4, y4, z4 = w + h * c3[0], x1 + h * c3[1], y + h * c3[2], z + h * c3[3]
            p4, q4, r4 = p + h * k3[0], q + h * k3[1], r + h * k3[2]
            c4 = (-0.5 * (x4 * p4 + y4 * q4 + z4 * r4), 0.5 * (w4 * p4 + y4 * r4 - z4 * q4),
                  0.5 * (w4 * q4 + z4 * p4 - x4 * r4), 0.5 * (w4 * r4 + x4 * q4 - y4 * p4))
            k4 = acc(p4, q4, r4, a0, a1, a2, jro)
            c = h / 6.0
            w = w + c * (c1[0] + 2.0 * c2[0] + 2.0 * c3[0] + c4[0])
            x1 = x1 + c * (c1[1] + 2.0 * c2[1] + 2.0 * c3[1] + c4[1])
            y = y + c * (c1[2] + 2.0 * c2[2] + 2.0 * c3[2] + c4[2])
            z = z + c * (c1[3] + 2.0 * c2[3] + 2.0 * c3[3] + c4[3])
            p = p + c * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            q = q + c * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            r = r + c * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
            n = math.sqrt(w * w + x1 * x1 + y * y + z * z)
            w, x1, y, z = w / n, x1 / n, y / n, z / n
        return [w, x1, y, z, p, q, r]
