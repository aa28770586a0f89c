"""Plant models and RK4 integration (pure numpy, no I/O).

State layout (..., 6): [φ, θ, ψ, p, q, r] — angles in rad, rates in rad/s.
(The paper writes x = [φ, p, θ, q, ψ, r]; `from_paper_order` converts.)

`paper` model (eqs. 1–3, 7–8): ξ̇ = ω, ω̇ = u/J + f_ξ(ω), with p, q, r equal to
the Euler rates, the drag as printed (k·ω²) and Ω_r constant unless given.
The torque is held constant over each integration step (zero-order hold).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from attctl.model import lumped_dynamics

#: The paper's initial state x(0) = [φ, p, θ, q, ψ, r] of section IV.
PAPER_X0_PAPER_ORDER = (0.39, 0.48, 0.25, 1.0, 0.3, 0.1)


def from_paper_order(x: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """[φ, p, θ, q, ψ, r] → [φ, θ, ψ, p, q, r]."""
    x = np.asarray(x, dtype=float)
    return x[..., [0, 2, 4, 1, 3, 5]]


PAPER_X0 = from_paper_order(PAPER_X0_PAPER_ORDER)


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
