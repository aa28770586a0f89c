"""The batched closed loop of the Monte Carlo study: one numpy array over a batch of runs.

A control step (`simulate_group`) is: measured state (true + noise, `SensorNoise`) →
the law (`attctl.core.registry.make_law`, array form, nominal model; `LawStage`) → output delay (`DelayLine`)
→ eq. (4) allocation (`Allocation`, `attctl.core.allocation.Mixer`) → rotor lag
(`RotorLagStage`, `attctl.core.rotors.RotorLag`) → `sitl.plant.paper_step` (RK4,
torque held) → divergence check (`DivergenceGuard`) →
`attctl.core.metrics.MetricsAccumulator` (the one metrics implementation, fed the true
z1 and the commanded torque, as `attctl paper` does). There is no Python loop over runs.

Which optional stages exist is decided from the configuration only (`paths`), never
from a batch's contents; hence a batch equals its runs done one at a time (bit for
bit), and results do not depend on --workers.

Speed: demands strictly inside the rotor limits are realised exactly by eq. (4)
(M·M⁻¹·u = u, no call needed); only the rows that would saturate go through
`Mixer.allocate` (desaturation), with their own per-run limits.

Rotor lag: the first-order lag τ Ω̇ = Ω_cmd − Ω is stepped exactly over each
control period in place (per-run τ) by `attctl.core.rotors.RotorLag`:
Ω ← Ω_cmd + (Ω − Ω_cmd) e^{−dt/τ}, and the plant is driven by the eq. (4)
torques (`attctl.core.allocation.wrench`) of the mean speed over the step,
Ω_cmd + (Ω − Ω_cmd) (τ/dt)(1 − e^{−dt/τ}).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from attctl.core.allocation import Mixer, wrench
from attctl.core.angles import wrap_angle
from attctl.core.laws import AttitudeState, Reference
from attctl.core.metrics import MetricsAccumulator
from attctl.core.model import Airframe
from attctl.core.reference import paper_trajectory
from attctl.core.registry import make_law
from attctl.core.rotors import RotorLag
from sitl.montecarlo.config import MonteCarloConfig
from sitl.montecarlo.draws import CounterNoise, Draws
from sitl.plant import PAPER_X0, PaperPlantParams, paper_step

RUN_METRICS = ("diverged", "sat_max_s", "sat_frac", "success")
PROGRESS_EVERY = 250  # control steps between progress reports


@dataclass(frozen=True)
class Paths:
    """Which optional stages are on — decided from the configuration only."""

    noise: bool
    delay: int  # length of the delay line (max delay + 1), 0 = no delay stage
    eq4: bool
    lag: bool
    varying_limits: bool


def paths(cfg: MonteCarloConfig) -> Paths:
    """The optional stages of every batch of the study `cfg`."""
    d = cfg.draws
    max_delay = int(d.delay_periods.support()[1])
    return Paths(
        noise=d.angle_noise_std.support()[1] > 0 or d.rate_noise_std.support()[1] > 0,
        delay=max_delay + 1 if max_delay > 0 else 0,
        eq4=cfg.allocation == "eq4",
        lag=cfg.allocation == "eq4" and d.rotor_lag_tau.support()[1] > 0,
        varying_limits=d.rotor_speed_min.varies or d.rotor_speed_max.varies,
    )


# ---------------------------------------------------------------------------
# The stages of one control step (buffers allocated once per group)
# ---------------------------------------------------------------------------


class SensorNoise:
    """Measured state = true state + σ·n(key, k): angles (rad) and rates (rad/s) with the per-run
    σ of the draws and the counter-based normals of `CounterNoise`."""

    def __init__(self, d: Draws) -> None:
        self.noise = CounterNoise(d.noise_key)
        self.sig = np.empty((d.n, 6))
        self.sig[:, :3] = d.angle_noise_std[:, None]
        self.sig[:, 3:] = d.rate_noise_std[:, None]
        self.meas = np.empty((d.n, 6))
        self.z1_true = np.empty((d.n, 3))

    def measure(self, x: np.ndarray, k: int) -> np.ndarray:
        """The measured state (B, 6) at step k (an internal buffer)."""
        np.multiply(self.noise.normals(k), self.sig, out=self.meas)
        self.meas += x
        return self.meas

    def true_error(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """The true tracking error z1 = wrap(ξ − ξ_d) (B, 3), rad, for the metrics (an internal buffer)."""
        np.subtract(x[:, :3], ref, out=self.z1_true)
        wrap_angle(self.z1_true, out=self.z1_true)
        return self.z1_true


class LawStage:
    """The law (array form, `attctl.core.registry.make_law`; one instance per group, so a law with an
    observer keeps one state per run) on the measured state with the NOMINAL model (what the law knows)
    along the section IV references, at control-clock time t_k = k·dt."""

    def __init__(self, law: str, cfg: MonteCarloConfig, af: Airframe, ts: np.ndarray,
                 noise: SensorNoise | None) -> None:
        self.law = make_law(law, cfg.gains.law_params(), af)
        self.ts = ts
        self.ref, self.ref_rate, self.ref_acc, _ = paper_trajectory(ts)
        self.noise = noise

    def step(self, k: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Torque command u (B, 3), N·m, at step k, and the true z1 (B, 3), rad."""
        ref, noise = self.ref[k], self.noise
        r = Reference(ref, self.ref_rate[k], self.ref_acc[k])
        t = float(self.ts[k])
        if noise is not None:
            meas = noise.measure(x, k)
            u, _, _ = self.law.step(t, AttitudeState(meas[:, :3], meas[:, 3:]), r)
            return u, noise.true_error(x, ref)
        u, z1, _ = self.law.step(t, AttitudeState(x[:, :3], x[:, 3:]), r)
        return u, z1


class DelayLine:
    """Output delay: the torque applied at step k is the one commanded at k − delay_periods (per run);
    zero before the start."""

    def __init__(self, length: int, delay_periods: np.ndarray) -> None:
        self.L, self.B = length, len(delay_periods)
        self.line = np.zeros((length * self.B, 3))  # torque commands of the last L periods
        self.ar = np.arange(self.B)
        self.delay = delay_periods

    def push(self, k: int, u: np.ndarray) -> np.ndarray:
        """Store the command u (B, 3) of step k; the command to apply now (B, 3), N·m."""
        L, B = self.L, self.B
        slot = k % L
        self.line[slot * B:(slot + 1) * B] = u
        return self.line[((k - self.delay) % L) * B + self.ar]


class RotorLagStage:
    """The rotors behind the allocation: exact first-order lag (per-run τ, s) from hover speed; the
    plant sees the eq. (4) torques of the step's mean rotor speeds."""

    def __init__(self, tau: np.ndarray, dt: float, mixer: Mixer, hover_thrust: float) -> None:
        B = len(tau)
        self.lag = RotorLag(tau, dt)
        self.c, self.arm_length, self.yaw_ratio = mixer.c, mixer.arm_length, mixer.yaw_ratio
        self.w = np.full((B, 4), math.sqrt(hover_thrust / (4.0 * self.c)))  # rotor speeds, rad/s
        self.w_cmd = np.empty((B, 4))  # commanded speeds (rad/s), written by the allocation
        self.w_mean = np.empty((B, 4))
        self.wr = np.empty((B, 4))

    def torque(self) -> np.ndarray:
        """Step the lag towards `w_cmd`; the torques [u2, u3, u4] (B, 3), N·m, of the mean speeds."""
        w_mean = self.w_mean
        self.lag.step_into(self.w, self.w_cmd, w_mean)
        w_mean *= w_mean
        w_mean *= self.c  # per-rotor thrust cΩ² (N) of the mean speed
        return wrench(w_mean, self.arm_length, self.yaw_ratio, out=self.wr)[:, 1:]


class Allocation:
    """Eq. (4) allocation of the torque demand at hover thrust with each run's rotor-speed limits.

    Demands strictly inside the limits are realised exactly (M·M⁻¹·u = u); the others go through
    `Mixer.allocate`'s sequential desaturation. With `rotors`, the rotor speeds go to the lag
    stage and the plant gets its torques."""

    def __init__(self, cfg: MonteCarloConfig, af: Airframe, d: Draws, varying_limits: bool) -> None:
        B = d.n
        self.thrust = af.hover_thrust
        # the drawn limits, when they are the same for every run (else `run_mixer`)
        self.mixer = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, cfg.draws.rotor_speed_min.support()[0],
                           cfg.draws.rotor_speed_max.support()[0])
        self.run_mixer = (Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, d.rotor_speed_min,
                                d.rotor_speed_max) if varying_limits else None)
        c = self.mixer.c
        self.minv = self.mixer.M_inv
        self.t_base = self.minv[:, 0] * self.thrust  # (4,) thrust share of each rotor
        t_lo = c * d.rotor_speed_min**2
        t_hi = c * d.rotor_speed_max**2
        margin = 1e-9 * (t_hi - t_lo)  # strictly inside: no doubt that Mixer.allocate would not saturate
        self.t_lo_in, self.t_hi_in = t_lo + margin, t_hi - margin
        self.T = np.empty((B, 4))
        self.t_a, self.t_b = np.empty(B), np.empty(B)
        self.tmp = np.empty((B, 4))
        self.no_sat = np.zeros(B, dtype=bool)

    def apply(self, u_cmd: np.ndarray, rotors: RotorLagStage | None) -> tuple[np.ndarray, np.ndarray]:
        """Torque demand (B, 3), N·m → (torque applied to the plant (B, 3), N·m; saturated (B,))."""
        T, tmp, t_a, t_b, minv = self.T, self.tmp, self.t_a, self.t_b, self.minv
        np.add(self.t_base, np.multiply(u_cmd[:, 0:1], minv[:, 1], out=tmp), out=T)
        T += np.multiply(u_cmd[:, 1:2], minv[:, 2], out=tmp)
        T += np.multiply(u_cmd[:, 2:3], minv[:, 3], out=tmp)
        np.minimum(np.minimum(T[:, 0], T[:, 1], out=t_a), np.minimum(T[:, 2], T[:, 3], out=t_b), out=t_a)
        inside = t_a >= self.t_lo_in
        np.maximum(np.maximum(T[:, 0], T[:, 1], out=t_a), np.maximum(T[:, 2], T[:, 3], out=t_b), out=t_a)
        inside &= t_a <= self.t_hi_in
        if rotors is not None:
            np.sqrt(np.divide(T, self.mixer.c, out=rotors.w_cmd), out=rotors.w_cmd)
        tq, sat = u_cmd, self.no_sat
        if not inside.all():
            idx = np.flatnonzero(~inside)
            m = len(idx)
            # numpy's matmul takes another (BLAS gemv) route for a single row, rounding the
            # last bit differently; two rows keep a run's arithmetic independent of its batch.
            rows = np.repeat(idx, 2) if m == 1 else idx
            mx = self.run_mixer.subset(rows) if self.run_mixer is not None else self.mixer
            al = mx.allocate(self.thrust, u_cmd[rows])
            sat = self.no_sat.copy()
            sat[idx] = al.saturated[:m]
            if rotors is not None:
                rotors.w_cmd[idx] = al.rotor_speed[:m]
            else:
                tq = u_cmd.copy()
                tq[idx] = al.torque[:m]
        if rotors is not None:
            tq = rotors.torque()
        return tq, sat


class DivergenceGuard:
    """Non-finite state or |rate| beyond max_rate (rad/s): the run is frozen at its last sane state
    (and its metrics see NaN from then on)."""

    def __init__(self, n: int, max_rate: float) -> None:
        self.max_rate = max_rate
        self.frozen = np.zeros(n, dtype=bool)
        self.any_frozen = False

    def mask(self, z1: np.ndarray) -> np.ndarray:
        """z1 with NaN rows for the frozen runs."""
        return np.where(self.frozen[:, None], np.nan, z1) if self.any_frozen else z1

    def check(self, x: np.ndarray, x_new: np.ndarray) -> np.ndarray:
        """The state after the step: x_new, with the runs that diverged now or before kept at x."""
        rate_ok = np.abs(x_new[:, 3:]) <= self.max_rate
        if not rate_ok.all():
            self.frozen |= ~rate_ok.all(axis=1)
            self.any_frozen = True
            x_new[self.frozen] = x[self.frozen]
        return x_new


# ---------------------------------------------------------------------------
# One group (one control period), all runs of a batch, the success judgement
# ---------------------------------------------------------------------------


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
    control = LawStage(law, cfg, af, np.arange(n) * dt, SensorNoise(d) if p.noise else None)
    delay = DelayLine(p.delay, d.delay_periods) if p.delay else None
    alloc = Allocation(cfg, af, d, p.varying_limits) if p.eq4 else None
    rotors = RotorLagStage(d.rotor_lag_tau, dt, alloc.mixer, af.hover_thrust) if alloc is not None and p.lag else None
    plant = true_plant(af, d)
    x = initial_state(d)
    guard = DivergenceGuard(B, cfg.max_rate)
    acc = MetricsAccumulator(dt, cfg.duration, (B, 3), tol=cfg.spec.settle_tol)
    with np.errstate(all="ignore"):
        for k in range(n):
            u, z1_true = control.step(k, x)
            u_cmd = delay.push(k, u) if delay is not None else u
            tq, sat = alloc.apply(u_cmd, rotors) if alloc is not None else (u_cmd, None)
            acc.update(guard.mask(z1_true), u, saturated=sat)
            x = guard.check(x, paper_step(x, tq, plant, dt, cfg.plant_substeps))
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
