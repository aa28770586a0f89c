"""The batched closed loop of the Monte Carlo study: one numpy array over a batch of runs.

A control step (`simulate_group`) is: measured state (true + noise, `SensorNoise`) →
the law (`attctl.core.registry.make_law`, array form, nominal model; `LawStage`) → output delay (`DelayLine`)
→ eq. (4) allocation (`Allocation`, `attctl.core.allocation.Mixer`) → rotor lag
(`RotorLagStage`, `attctl.core.rotors.RotorLag`) → `sitl.plant.PaperBatchStepper` (`paper_step`'s RK4,
torque held) → divergence check (`DivergenceGuard`) →
`attctl.core.metrics.MetricsAccumulator` (the one metrics implementation, fed the true
z1 and the commanded torque, as `attctl paper` does). There is no Python loop over runs.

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
from attctl.core.laws import PAPER_LAWS, AttitudeState, BacksteppingLaw, LawOutput, Reference
from attctl.core.metrics import MetricsAccumulator
from attctl.core.model import Airframe
from attctl.core.reference import paper_trajectory
from attctl.core.registry import make_law
from attctl.core.rotors import RotorLag
from attctl.core.shaping import SFTBSC_Z_FLOOR
from sitl.montecarlo.compiled import KERNELS
from sitl.montecarlo.config import MonteCarloConfig
from sitl.montecarlo.draws import CounterNoise, Draws, noise_constants
from sitl.plant import PAPER_X0, PaperBatchStepper, PaperPlantParams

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
        self.sig_a = np.repeat(d.angle_noise_std[:, None], 3, axis=1)
        self.sig_r = np.repeat(d.rate_noise_std[:, None], 3, axis=1)
        self.meas_a, self.meas_r = np.empty((d.n, 3)), np.empty((d.n, 3))
        self.z1_true = np.empty((d.n, 3))
        if KERNELS is not None:
            self.u, self.cos, self.sin = np.empty((d.n, 3)), np.empty((d.n, 3)), np.empty((d.n, 3))
            self.consts = noise_constants()

    def measure(self, ang: np.ndarray, rates: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The measured angles and rates (B, 3) at step k (internal buffers): n·σ + x."""
        ma, mr = self.meas_a, self.meas_r
        if KERNELS is not None:  # the same arithmetic, compiled (the log stays numpy's)
            inc, m1, m2, sin_c, cos_c = self.consts(k)
            KERNELS.noise_pre(self.noise.keys, inc, m1, m2, sin_c, cos_c, self.u, self.cos, self.sin)
            np.log(self.u, out=self.u)
            KERNELS.noise_measure(self.u, self.cos, self.sin, self.sig_a, self.sig_r, ang, rates, ma, mr)
            return ma, mr
        r, cos, sin = self.noise.polar(k)
        np.multiply(r, cos, out=ma)
        ma *= self.sig_a
        ma += ang
        np.multiply(r, sin, out=mr)
        mr *= self.sig_r
        mr += rates
        return ma, mr

    def true_error(self, ang: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """The true tracking error z1 = wrap(ξ − ξ_d) (B, 3), rad, for the metrics (an internal buffer)."""
        if KERNELS is not None:
            KERNELS.true_error(ang, ref, self.z1_true)
            return self.z1_true
        np.subtract(ang, ref, out=self.z1_true)
        wrap_angle(self.z1_true, out=self.z1_true)
        return self.z1_true


class CompiledPaperLaw:
    """A paper law from `make_law` (array form) stepped by the compiled kernels: its parameters and
    nominal model, `law_torque`'s operations, numpy's pow / exp / expm1. Outputs are internal buffers."""

    def __init__(self, law: BacksteppingLaw, n: int) -> None:
        p, af = law.params, law.airframe
        self.kind = PAPER_LAWS.index(law.name)  # 0 cbsc, 1 sftbsc, 2 nftbsc
        self.a, self.k1, self.k2, self.width = p.a, float(p.k1), float(p.k2), float(p.smoothing_width)
        self.J, self.drag = np.asarray(af.inertia_array, dtype=float), np.asarray(af.drag_array, dtype=float)
        self.jr_or = float(np.asarray(af.rotor_inertia) * np.asarray(af.residual_rotor_speed))
        (self.z1, self.absz, self.xm, self.negx, self.pa, self.pw, self.gm1, self.ex, self.safe, self.z2,
         self.az2, self.pz2, self.dphi, self.u) = (np.empty((n, 3)) for _ in range(14))

    def step(self, t: float, state: AttitudeState, ref: Reference) -> LawOutput:
        """`BacksteppingLaw.step` (same bits)."""
        K, kind, a = KERNELS, self.kind, self.a
        ang, rates = state
        rr, racc = ref.rate, ref.accel
        K.law_pre(ang, ref.angle, self.width, SFTBSC_Z_FLOOR, kind == 2, self.z1, self.absz, self.xm, self.negx)
        if kind == 2:
            np.expm1(self.negx, out=self.gm1)
            np.exp(self.negx, out=self.ex)
            np.power(self.absz, a, out=self.pa)
            K.law_safe(self.absz, self.safe)
            np.power(self.safe, a - 1.0, out=self.pw)
        elif kind == 1:
            np.power(self.absz, a, out=self.pa)
            np.power(self.xm, a - 1.0, out=self.pw)
        K.law_mid(kind, self.z1, self.absz, self.pa, self.pw, self.xm, self.gm1, self.ex, rates, rr, a, self.k1,
                  self.z2, self.az2, self.dphi)
        if kind != 0:
            np.power(self.az2, a, out=self.pz2)
        K.law_post(kind == 0, self.z1, self.z2, self.pz2, self.dphi, rates, rr, racc, self.k1, self.k2, self.J,
                   self.drag, self.jr_or, self.u)
        return LawOutput(self.u, self.z1, self.z2)


class LawStage:
    """The law (array form, `attctl.core.registry.make_law`; one instance per group, so a law with an
    observer keeps one state per run) on the measured state with the NOMINAL model (what the law knows)
    along the section IV references, at control-clock time t_k = k·dt."""

    def __init__(self, law: str, cfg: MonteCarloConfig, af: Airframe, ts: np.ndarray,
                 noise: SensorNoise | None, n: int) -> None:
        self.law = make_law(law, cfg.gains.law_params(), af)
        if KERNELS is not None and isinstance(self.law, BacksteppingLaw):
            self.law = CompiledPaperLaw(self.law, n)  # type: ignore[assignment]
        self.ts = ts.tolist()
        self.ref, self.ref_rate, self.ref_acc, _ = paper_trajectory(ts)
        self.noise = noise

    def step(self, k: int, ang: np.ndarray, rates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Torque command u (B, 3), N·m, at step k, and the true z1 (B, 3), rad."""
        ref, noise = self.ref[k], self.noise
        r = Reference(ref, self.ref_rate[k], self.ref_acc[k])
        if noise is not None:
            u, _, _ = self.law.step(self.ts[k], AttitudeState(*noise.measure(ang, rates, k)), r)
            return u, noise.true_error(ang, ref)
        u, z1, _ = self.law.step(self.ts[k], AttitudeState(ang, rates), r)
        return u, z1


class DelayLine:
    """Output delay: the torque applied at step k is the one commanded at k − delay_periods (per run);
    zero before the start."""

    def __init__(self, length: int, delay_periods: np.ndarray) -> None:
        self.L, self.B = length, len(delay_periods)
        self.line = np.zeros((length * self.B, 3))  # torque commands of the last L periods
        ar = np.arange(self.B)
        # rows of `line` to read at a step k ≡ s (mod L): slot (k − delay) mod L of each run
        self.rows = [((s - delay_periods) % length) * self.B + ar for s in range(length)]
        self.out = np.empty((self.B, 3))

    def push(self, k: int, u: np.ndarray) -> np.ndarray:
        """Store the command u (B, 3) of step k; the command to apply now (B, 3), N·m (an internal buffer)."""
        L, B = self.L, self.B
        slot = k % L
        if KERNELS is not None:
            KERNELS.delay_push(self.line, slot * B, np.ascontiguousarray(u), self.rows[slot], self.out)
            return self.out
        self.line[slot * B:(slot + 1) * B] = u
        return np.take(self.line, self.rows[slot], axis=0, out=self.out)


class RotorLagStage:
    """The rotors behind the allocation: exact first-order lag (per-run τ, s) from hover speed; the
    plant sees the eq. (4) torques of the step's mean rotor speeds.

    Rotor arrays are held rotor-major, (4, B), and handed to the core functions as their (B, 4)
    transposes: every per-rotor column is then contiguous (numpy's fast loops)."""

    def __init__(self, tau: np.ndarray, dt: float, mixer: Mixer, hover_thrust: float) -> None:
        B = len(tau)
        self.lag = RotorLag(tau, dt)
        self.c, self.arm_length, self.yaw_ratio = mixer.c, mixer.arm_length, mixer.yaw_ratio
        self.w = np.full((4, B), math.sqrt(hover_thrust / (4.0 * self.c)))  # rotor speeds, rad/s
        self.w_cmd = np.empty((4, B))  # commanded speeds (rad/s), written by the allocation
        self.w_mean = np.empty((4, B))
        self.wr = np.empty((4, B))
        self.tq = np.empty((B, 3))

    def torque(self) -> np.ndarray:
        """Step the lag towards `w_cmd`; the torques [u2, u3, u4] (B, 3), N·m, of the mean speeds
        (an internal buffer)."""
        if KERNELS is not None:
            KERNELS.lag_wrench(self.w, self.w_cmd, self.lag.e[:, 0], self.lag.frac[:, 0], self.c, self.arm_length,
                               self.yaw_ratio, self.tq)
            return self.tq
        w_mean = self.w_mean
        self.lag.step_into(self.w.T, self.w_cmd.T, w_mean.T)
        w_mean *= w_mean
        w_mean *= self.c  # per-rotor thrust cΩ² (N) of the mean speed
        wrench(w_mean.T, self.arm_length, self.yaw_ratio, out=self.wr.T)
        np.copyto(self.tq, self.wr.T[:, 1:])
        return self.tq


class Allocation:
    """Eq. (4) allocation of the torque demand at hover thrust with each run's rotor-speed limits.

    Demands strictly inside the limits are realised exactly (M·M⁻¹·u = u); the others go through
    `Mixer.allocate`'s sequential desaturation. With `rotors`, the rotor speeds go to the lag
    stage and the plant gets its torques. Per-rotor thrusts are held rotor-major, (4, B)."""

    def __init__(self, cfg: MonteCarloConfig, af: Airframe, d: Draws, varying_limits: bool) -> None:
        B = d.n
        self.thrust = af.hover_thrust
        # the drawn limits, when they are the same for every run (else `run_mixer`)
        self.mixer = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, cfg.draws.rotor_speed_min.support()[0],
                           cfg.draws.rotor_speed_max.support()[0])
        self.run_mixer = (Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, d.rotor_speed_min,
                                d.rotor_speed_max) if varying_limits else None)
        c = self.mixer.c
        minv = self.mixer.M_inv
        self.t_base = (minv[:, 0] * self.thrust)[:, None]  # (4, 1) thrust share of each rotor
        self.m_roll, self.m_pitch, self.m_yaw = minv[:, 1:2], minv[:, 2:3], minv[:, 3:4]  # (4, 1) each
        t_lo = c * d.rotor_speed_min**2
        t_hi = c * d.rotor_speed_max**2
        margin = 1e-9 * (t_hi - t_lo)  # strictly inside: no doubt that Mixer.allocate would not saturate
        self.t_lo_in, self.t_hi_in = t_lo + margin, t_hi - margin
        self.T = np.empty((4, B))
        self.t_a, self.t_b = np.empty(B), np.empty(B)
        self.tmp = np.empty((4, B))
        self.no_sat = np.zeros(B, dtype=bool)
        self.cols = tuple(np.ascontiguousarray(v[:, 0]) for v in (self.t_base, self.m_roll, self.m_pitch, self.m_yaw))

    def apply(self, u_cmd: np.ndarray, rotors: RotorLagStage | None) -> tuple[np.ndarray, np.ndarray]:
        """Torque demand (B, 3), N·m → (torque applied to the plant (B, 3), N·m; saturated (B,))."""
        T, tmp, t_a, t_b = self.T, self.tmp, self.t_a, self.t_b
        if KERNELS is not None:  # the same arithmetic, compiled
            inside = KERNELS.alloc_inside(u_cmd, *self.cols, self.t_lo_in, self.t_hi_in, self.mixer.c, T,
                                          rotors.w_cmd if rotors is not None else T, rotors is not None)
        else:
            # T_i = M⁻¹[i, 0] u1 + M⁻¹[i, 1] u2 + M⁻¹[i, 2] u3 + M⁻¹[i, 3] u4, in this order
            np.add(self.t_base, np.multiply(u_cmd[:, 0], self.m_roll, out=tmp), out=T)
            T += np.multiply(u_cmd[:, 1], self.m_pitch, out=tmp)
            T += np.multiply(u_cmd[:, 2], self.m_yaw, out=tmp)
            np.minimum(np.minimum(T[0], T[1], out=t_a), np.minimum(T[2], T[3], out=t_b), out=t_a)
            inside = t_a >= self.t_lo_in
            np.maximum(np.maximum(T[0], T[1], out=t_a), np.maximum(T[2], T[3], out=t_b), out=t_a)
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
                rotors.w_cmd[:, idx] = al.rotor_speed[:m].T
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
    control = LawStage(law, cfg, af, np.arange(n) * dt, SensorNoise(d) if p.noise else None, B)
    delay = DelayLine(p.delay, d.delay_periods) if p.delay else None
    alloc = Allocation(cfg, af, d, p.varying_limits) if p.eq4 else None
    rotors = RotorLagStage(d.rotor_lag_tau, dt, alloc.mixer, af.hover_thrust) if alloc is not None and p.lag else None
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
