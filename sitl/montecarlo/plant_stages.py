"""The true side of the Monte Carlo control step: each run's plant and what the study records of it.

`true_plant` and `initial_state` (angles rad, rates rad/s) are each run's drawn plant and x(0);
`PlantStage` steps it (`sitl.plant.PaperBatchStepper`'s RK4, torque N·m held; or its compiled twin);
`DivergenceGuard` freezes a run whose rates leave ±max_rate rad/s (or turn non-finite); `MetricsStage`
feeds `attctl.core.metrics.MetricsAccumulator` (the one metrics implementation) the true z1 and the
commanded torque. Arrays are (B, 3) over the B runs of a group.
"""

from __future__ import annotations

import numpy as np

from attctl.core.metrics import MetricsAccumulator
from attctl.core.model import Airframe
from sitl.montecarlo.compiled import KERNELS
from sitl.montecarlo.draws import Draws
from sitl.plant import PAPER_X0, PaperBatchStepper, PaperPlantParams


class DivergenceGuard:
    """Non-finite state or |rate| beyond max_rate (rad/s): the run is frozen at its last sane state
    (and its metrics see NaN from then on)."""

    def __init__(self, n: int, max_rate: float) -> None:
        self.max_rate = max_rate
        self.frozen = np.zeros(n, dtype=bool)
        self.any_frozen = False
        self.z1 = np.empty((n, 3))
        self.abs_rate = np.empty((n, 3))

    def mask(self, z1: np.ndarray) -> np.ndarray:
        """z1 with NaN rows for the frozen runs."""
        if not self.any_frozen:
            return z1
        np.copyto(self.z1, z1)
        self.z1[self.frozen] = np.nan
        return self.z1

    def check(self, ang: np.ndarray, rates: np.ndarray, ang_new: np.ndarray, rates_new: np.ndarray) -> None:
        """The state after the step (ang_new, rates_new, fixed in place): the runs that diverged now or
        before are kept at (ang, rates)."""
        if KERNELS is not None:
            within = KERNELS.rates_within(rates_new, self.max_rate)
        else:
            within = np.abs(rates_new, out=self.abs_rate).max() <= self.max_rate  # NaN fails too
        if not within:
            a = np.abs(rates_new, out=self.abs_rate)
            rate_ok = a <= self.max_rate
            self.frozen |= ~rate_ok.all(axis=1)
            self.any_frozen = True
            ang_new[self.frozen] = ang[self.frozen]
            rates_new[self.frozen] = rates[self.frozen]


class PlantStage:
    """The true plant: `sitl.plant.PaperBatchStepper` (or its compiled twin), state double-buffered."""

    def __init__(self, params: PaperPlantParams, n: int) -> None:
        self.stepper = PaperBatchStepper(params, n)
        self.cross = np.ascontiguousarray(np.stack(self.stepper.cross, axis=1))

    def step(self, ang: np.ndarray, rates: np.ndarray, tq: np.ndarray, dt: float, substeps: int,
             ang_out: np.ndarray, rates_out: np.ndarray) -> None:
        """(ang, rates) advanced by dt (s) under the torque tq (B, 3), N·m, into (ang_out, rates_out)."""
        st = self.stepper
        if KERNELS is not None:
            KERNELS.paper_rk4(ang, rates, np.ascontiguousarray(tq), st.J, st.drag, self.cross, st.jr_or, st.signed,
                              dt, substeps, ang_out, rates_out)
        else:
            st.step(ang, rates, tq, dt, substeps, ang_out, rates_out)


class MetricsStage:
    """`attctl.core.metrics.MetricsAccumulator` over the batch (or its update compiled, on its arrays)."""

    def __init__(self, dt: float, duration: float, n: int, tol: float) -> None:
        self.acc = MetricsAccumulator(dt, duration, (n, 3), tol=tol)
        self.no_sat = np.zeros(n, dtype=bool)

    def update(self, z1: np.ndarray, u: np.ndarray, sat: np.ndarray | None) -> None:
        """One sample: the true z1 (B, 3) rad, the commanded torque u (B, 3) N·m, saturated (B,) or None."""
        a = self.acc
        if KERNELS is None:
            a.update(z1, u, saturated=sat)
            return
        first = a._u_prev is None
        if first:
            a._u_prev = np.empty(u.shape)
        tail = a.k * a.dt >= a.tail_start - 1e-12
        KERNELS.metrics_update(np.ascontiguousarray(z1), np.ascontiguousarray(u), a._u_prev, first, a.k, a.dt,
                               float(a.tol), tail, self.no_sat if sat is None else sat, a.last_out, a.iae, a.u_peak,
                               a.du_peak, a.final_error, a.diverged, a.sat_run, a.sat_max, a.sat_count)
        a.k += 1


def true_plant(af: Airframe, d: Draws) -> PaperPlantParams:
    """Each run's plant: the nominal airframe with the drawn inertia, drag, Jr and Ω_r."""
    return PaperPlantParams(af.inertia_array * d.inertia_scale, af.drag_array * d.drag_scale, d.rotor_inertia,
                            d.residual_rotor_speed)


def initial_state(d: Draws) -> np.ndarray:
    """x(0) (B, 6): the paper's [φ, θ, ψ] rad, [p, q, r] rad/s plus each run's drawn offsets."""
    x = np.empty((d.n, 6))
    x[:, :3] = PAPER_X0[:3] + d.x0_angle_offset
    x[:, 3:] = PAPER_X0[3:] + d.x0_rate_offset
    return x
