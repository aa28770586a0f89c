"""The batched closed loop of the Monte Carlo study: one numpy array over a batch of runs.

A control step (`simulate_group`) is: measured state (true + noise, `SensorNoise`) →
the law (`attctl.core.registry.make_law`, array form, nominal model; `LawStage`) → output delay (`DelayLine`)
(those three in sitl/montecarlo/control_stages.py) → eq. (4) allocation (`Allocation`,
`attctl.core.allocation.Mixer`) → rotor lag (`RotorLagStage`, `attctl.core.rotors.RotorLag`; both in
sitl/montecarlo/actuation_stages.py) → `sitl.plant.PaperBatchStepper` (`paper_step`'s RK4,
torque held; `PlantStage`) → divergence check (`DivergenceGuard`) →
`attctl.core.metrics.MetricsAccumulator` (the one metrics implementation, fed the true
z1 and the commanded torque, as `attctl paper` does; `MetricsStage`; those three in
sitl/montecarlo/plant_stages.py). There is no Python loop over runs. This module holds the
step's assembly (`paths`, `simulate_group`), `simulate` over the control periods and the success
judgement (`judge`).

Which optional stages exist is decided from the configuration only (`paths`), never
from a batch's contents; hence a batch equals its runs done one at a time (bit for
bit), and results do not depend on --workers.

Speed: demands strictly inside the rotor limits are realised exactly by eq. (4)
(M·M⁻¹·u = u, no call needed); only the rows that would saturate go through
`Mixer.allocate` (desaturation), with their own per-run limits. Every array is a
contiguous (B, 3) (or rotor-major (4, B)) buffer allocated once per group: numpy's
loops over views such as x[:, 3:] of a (B, 6) array are 4× slower than over a
contiguous array. With numba installed (the `fast` extra) each stage runs its
arithmetic in a compiled kernel instead (sitl/montecarlo/compiled.py: the same
operations in the same order, numpy's transcendental functions; the same bits).

The rotor lag and its mean-speed torques: sitl/montecarlo/actuation_stages.py. All of the above is the
paper's '+' airframe (`airframe.preset` paper_plus, the default); on any other airframe the allocation and
the rotor lag are sitl/montecarlo/general_actuation.py's (PX4's sequential desaturation on the airframe's
N-rotor geometry, numpy only; `Paths.general`), the rest of the step is the same.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from attctl.core.model import Airframe
from sitl.montecarlo.actuation_stages import Allocation, RotorLagStage
from sitl.montecarlo.config import MonteCarloConfig
from sitl.montecarlo.control_stages import DelayLine, LawStage, SensorNoise
from sitl.montecarlo.draws import Draws
from sitl.montecarlo.general_actuation import GeneralAllocation, GeneralRotorLagStage
from sitl.montecarlo.plant_stages import DivergenceGuard, MetricsStage, PlantStage, initial_state, true_plant

RUN_METRICS = ("diverged", "sat_max_s", "sat_frac", "success")
PROGRESS_EVERY = 250  # control steps between progress reports


@dataclass(frozen=True)
class Paths:
    """Which optional stages are on — decided from the configuration only."""

    noise: bool
    delay: int  # length of the delay line (max delay + 1), 0 = no delay stage
    eq4: bool  # the paper's '+' with eq. (4) (`Allocation`, compiled kernels when numba is installed)
    lag: bool
    varying_limits: bool
    general: bool = False  # another airframe: PX4's allocation on its geometry (`GeneralAllocation`, numpy)


def paths(cfg: MonteCarloConfig) -> Paths:
    """The optional stages of every batch of the study `cfg`."""
    d = cfg.draws
    max_delay = int(d.delay_periods.support()[1])
    bounded = cfg.allocation == "eq4"
    general = bounded and not cfg.airframe.model().is_paper_plus
    return Paths(
        noise=d.angle_noise_std.support()[1] > 0 or d.rate_noise_std.support()[1] > 0,
        delay=max_delay + 1 if max_delay > 0 else 0,
        eq4=bounded and not general,
        lag=bounded and d.rotor_lag_tau.support()[1] > 0,
        varying_limits=d.rotor_speed_min.varies or d.rotor_speed_max.varies,
        general=general,
    )


def actuation(cfg: MonteCarloConfig, af: Airframe, d: Draws, dt: float, p: Paths
              ) -> tuple[Allocation | GeneralAllocation | None, RotorLagStage | GeneralRotorLagStage | None]:
    """The allocation and rotor-lag stages of a group (None where the configuration has none)."""
    if p.general:
        gen = GeneralAllocation(cfg, af, d)
        return gen, (GeneralRotorLagStage(d.rotor_lag_tau, dt, gen.hover_speed(), gen.forward) if p.lag else None)
    if not p.eq4:
        return None, None
    alloc = Allocation(cfg, af, d, p.varying_limits)
    return alloc, (RotorLagStage(d.rotor_lag_tau, dt, alloc.mixer, af.hover_thrust) if p.lag else None)


# ---------------------------------------------------------------------------
# One group (one control period), all runs of a batch, the success judgement
# ---------------------------------------------------------------------------


def simulate_group(law: str, cfg: MonteCarloConfig, d: Draws, dt: float,
                   progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Fly `law` for every run in `d` (all with control period dt, s); per-run metrics.

    Returns METRIC_NAMES arrays (n, 3) per axis and RUN_METRICS arrays (n,)
    (`success` is added by `judge`). `progress` gets the number of run-steps done.
    """
    B = d.n
    n = int(round(cfg.duration / dt))
    p = paths(cfg)
    af = cfg.airframe.model()
    control = LawStage(law, cfg, af, np.arange(n) * dt, SensorNoise(d) if p.noise else None, B)
    delay = DelayLine(p.delay, d.delay_periods) if p.delay else None
    alloc, rotors = actuation(cfg, af, d, dt, p)
    plant = PlantStage(true_plant(af, d), B)
    metrics = MetricsStage(dt, cfg.duration, B, cfg.spec.settle_tol)
    x = initial_state(d)
    # the state, double-buffered: (angles, rates) now and after the step, each (B, 3) C-contiguous
    ang, rates = np.ascontiguousarray(x[:, :3]), np.ascontiguousarray(x[:, 3:])
    ang_next, rates_next = np.empty_like(ang), np.empty_like(rates)
    guard = DivergenceGuard(B, cfg.max_rate)
    acc = metrics.acc
    substeps = cfg.plant_substeps
    with np.errstate(all="ignore"):
        for k in range(n):
            u, z1_true = control.step(k, ang, rates)
            u_cmd = delay.push(k, u) if delay is not None else u
            tq, sat = alloc.apply(u_cmd, rotors) if alloc is not None else (u_cmd, None)
            metrics.update(guard.mask(z1_true), u, sat)
            plant.step(ang, rates, tq, dt, substeps, ang_next, rates_next)
            guard.check(ang, rates, ang_next, rates_next)
            ang, ang_next, rates, rates_next = ang_next, ang, rates_next, rates
            if progress is not None and (k + 1) % PROGRESS_EVERY == 0:
                progress(B * PROGRESS_EVERY)
    if progress is not None and n % PROGRESS_EVERY:
        progress(B * (n % PROGRESS_EVERY))
    res = {name: np.array(v, dtype=float) for name, v in acc.result().items()}
    sat_res = acc.saturation()
    res["diverged"] = acc.diverged | guard.frozen
    res["sat_max_s"] = np.asarray(sat_res["sat_max_s"], dtype=float)
    res["sat_frac"] = np.asarray(sat_res["sat_frac"], dtype=float)
    return res


def judge(cfg: MonteCarloConfig, res: dict[str, np.ndarray]) -> np.ndarray:
    """Success per run: not diverged, every axis inside ±settle_tol from settle_within s on, and
    no allocation saturation longer than max_saturation s."""
    st = res["settle_time_s"]
    settled = np.all(np.isfinite(st) & (st <= cfg.spec.settle_within + 1e-12), axis=1)
    return ~res["diverged"] & settled & (res["sat_max_s"] <= cfg.spec.max_saturation + 1e-12)


def simulate(law: str, cfg: MonteCarloConfig, d: Draws,
             progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Fly `law` for all runs in `d`, one rectangular array per control period; per-run metrics."""
    out: dict[str, np.ndarray] = {}
    for dt in np.unique(d.control_period):
        idx = np.flatnonzero(d.control_period == dt)
        res = simulate_group(law, cfg, d.take(idx), float(dt), progress)
        for name, v in res.items():
            if name not in out:
                out[name] = np.empty((d.n,) + v.shape[1:], dtype=v.dtype)
            out[name][idx] = v
    out["success"] = judge(cfg, out)
    return out


def work_units(cfg: MonteCarloConfig, d: Draws) -> int:
    """Run-steps of simulating `d` once (for progress)."""
    return int(sum(round(cfg.duration / dt) for dt in d.control_period))
