"""Vectorised Monte Carlo robustness study of CBSC / SFTBSC / NFTBSC (`attctl montecarlo`).

N closed-loop runs per law on the paper model (sitl/plant.py, eqs. 1–3, 8) along
the section IV references, each with its own draw of the paper's "future work"
uncertainties (configs/montecarlo.yaml, sitl/mc_config.py): true inertia and drag
(the law keeps the nominal model), Jr, Ω_r, the initial state, sensor noise, an
output delay of whole control periods, the control period (a discrete set), a
first-order rotor lag and the rotor-speed limits of the eq. (4) allocation.
One numpy array holds a batch of runs; there is no Python loop over runs. A
control step is: measured state (true + noise) → `attctl.core.laws.law_torque`
(nominal model) → delay line → eq. (4) allocation (`attctl.core.allocation.Mixer`) →
rotor lag → `sitl.plant.paper_step` (RK4, torque held) → divergence check →
`attctl.core.metrics.MetricsAccumulator` (the one metrics implementation, fed the
true z1 and the commanded torque, as `attctl paper` does).

Reproducibility. Runs are cut into batches of `batch_size` (part of the study's
identity); batch b draws every parameter from its own stream
`SeedSequence(seed, spawn_key=(b, j))` (j = the parameter's index in
DRAW_SPECS, so changing one distribution leaves the others' draws alone), and
the law is not part of the seed: every law sees the same draws (common random
numbers, a paired comparison). Sensor noise is counter-based (splitmix64 of a
per-run key and the step index), so a run's noise does not depend on which
other runs share its array. Every decision that changes the arithmetic is taken
from the configuration, never from a batch's contents; hence a batch equals its
runs done one at a time (bit for bit), and results do not depend on --workers.

Distributed engines. A study is the map `(law, b) ↦ run_task(config, law, b)`
over laws × range(n_batches), followed by a concatenation in b order; each task
is a pure function of the (picklable, frozen) config and two small integers,
needs no shared state, and returns small arrays (≈ 30 floats per run). It can
therefore be submitted as is to a distributed engine later (Ray `remote`,
Dask `client.map`, a Spark RDD of (law, b) pairs, or a batch-job array with
`b` as the array index writing one .npz per task), and gathered with
`assemble`: the numbers are identical to a local run because neither the seed
of a batch nor its arithmetic depends on where or in which order it runs. Only
the local process pool (`--workers`) is built here.

Outputs (in --out): results.npz (every draw and per-run metric array, keys
`draw_<name>` and `<law>_<metric>`), results.csv (one row per run and law: run
index, law, the draws, the per-axis metrics of attctl.core.metrics, longest
saturation, divergence, success), summary.json / summary.md (per law: success
rate with a 95 % Wilson interval against the stated spec, divergence count,
settle-time, peak-torque and saturation percentiles, success by control period,
delay and binned parameter, the paired law-vs-law table) and, with matplotlib
(`pip install 'attctl[plot]'`), settle_time.png, peak_torque.png and
success_vs_parameter.png.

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

import argparse
import csv
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from attctl.config import ConfigError, build, merge, parse_set, read_yaml, to_dict
from attctl.core.allocation import Mixer, wrench
from attctl.core.angles import wrap_angle
from attctl.core.laws import LAW_LABELS, LAW_NAMES, law_torque
from attctl.core.metrics import CHANNELS, METRIC_NAMES, MetricsAccumulator
from attctl.core.reference import paper_trajectory
from attctl.core.rotors import RotorLag
from sitl.mc_config import DRAW_SPECS, VECTOR_DRAWS, MonteCarloConfig
from sitl.plant import PAPER_X0, PaperPlantParams, paper_step

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "montecarlo.yaml"
RUN_METRICS = ("diverged", "sat_max_s", "sat_frac", "success")
PROGRESS_EVERY = 250  # control steps between progress reports

# ---------------------------------------------------------------------------
# Draws
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Draws:
    """The drawn parameters of a set of runs; row i is run `run[i]`.

    Vector draws (inertia_scale, drag_scale, x0_angle_offset, x0_rate_offset) are
    (n, 3) per axis roll/pitch/yaw; the others (n,). Units: DRAW_SPECS.
    noise_key: (n, 3) uint64, the per-run keys of the counter-based sensor noise.
    """

    run: np.ndarray
    inertia_scale: np.ndarray
    drag_scale: np.ndarray
    rotor_inertia: np.ndarray
    residual_rotor_speed: np.ndarray
    x0_angle_offset: np.ndarray
    x0_rate_offset: np.ndarray
    angle_noise_std: np.ndarray
    rate_noise_std: np.ndarray
    delay_periods: np.ndarray
    control_period: np.ndarray
    rotor_lag_tau: np.ndarray
    rotor_speed_min: np.ndarray
    rotor_speed_max: np.ndarray
    noise_key: np.ndarray

    @property
    def n(self) -> int:
        return len(self.run)

    def take(self, idx: np.ndarray | Sequence[int]) -> Draws:
        """The rows `idx` as a new Draws."""
        idx = np.asarray(idx)
        return Draws(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    @staticmethod
    def concat(parts: Sequence[Draws]) -> Draws:
        return Draws(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(Draws)})


def n_batches(cfg: MonteCarloConfig) -> int:
    return -(-cfg.runs // cfg.batch_size)


def batch_rng(seed: int, batch: int, stream: int) -> np.random.Generator:
    """The generator of parameter `stream` in batch `batch`: SeedSequence(seed, spawn_key=(batch, stream))."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(batch, stream))))


def draw_batch(cfg: MonteCarloConfig, batch: int) -> Draws:
    """Draws of batch `batch`: runs [batch·batch_size, min((batch+1)·batch_size, runs))."""
    if not 0 <= batch < n_batches(cfg):
        raise IndexError(f"batch {batch} out of range (0..{n_batches(cfg) - 1})")
    start = batch * cfg.batch_size
    n = min(cfg.batch_size, cfg.runs - start)
    out: dict[str, np.ndarray] = {"run": np.arange(start, start + n)}
    for j, name in enumerate(DRAW_SPECS):
        size = (n, 3) if name in VECTOR_DRAWS else (n,)
        out[name] = getattr(cfg.draws, name).sample(batch_rng(cfg.seed, batch, j), size)
    out["delay_periods"] = out["delay_periods"].astype(np.int64)
    key_rng = batch_rng(cfg.seed, batch, len(DRAW_SPECS))
    out["noise_key"] = key_rng.integers(0, 2**64, size=(n, 3), dtype=np.uint64, endpoint=False)
    return Draws(**out)


def draw_all(cfg: MonteCarloConfig) -> Draws:
    return Draws.concat([draw_batch(cfg, b) for b in range(n_batches(cfg))])


# ---------------------------------------------------------------------------
# Counter-based Gaussian noise (splitmix64 + Box–Muller)
# ---------------------------------------------------------------------------

_GAMMA = 0x9E3779B97F4A7C15
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_MASK64 = (1 << 64) - 1
_LO32 = np.uint64(0xFFFFFFFF)
_S30, _S27, _S31, _S32 = (np.uint64(s) for s in (30, 27, 31, 32))
# Taylor coefficients of sin and cos on [−π/4, π/4] (truncation error < 1e-11).
_SIN = (-1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800)
_COS = (-1 / 2, 1 / 24, -1 / 720, 1 / 40320, -1 / 3628800, 1 / 479001600)


class CounterNoise:
    """Standard normal samples n(key, k) for per-run keys (B, 3) and step k: (B, 6) per step.

    z = splitmix64(key + (k+1)·γ) gives two 32-bit uniforms (u, v) per key; Box–Muller
    turns them into r·cos θ and r·sin θ, r = √(−2 ln u), θ = 2π(v − ½): two independent
    normals. sin/cos are evaluated as polynomials on θ/4 and doubled twice (numpy's
    float64 sin/cos are ~10× slower than the rest of the step). A pure function of
    (key, k): a run gets the same noise whatever batch it is in. Buffers are reused.
    """

    def __init__(self, keys: np.ndarray) -> None:
        self.keys = np.ascontiguousarray(keys, dtype=np.uint64)
        shape = self.keys.shape
        self._z = np.empty(shape, dtype=np.uint64)
        self._t = np.empty(shape, dtype=np.uint64)
        self._u = np.empty(shape)
        self._b = np.empty(shape)
        self._b2 = np.empty(shape)
        self._s = np.empty(shape)
        self._c = np.empty(shape)
        self.out = np.empty(shape[:-1] + (2 * shape[-1],))

    def normals(self, k: int) -> np.ndarray:
        """(B, 6) standard normals for step k (a view of an internal buffer)."""
        z, t, u, b, b2, s, c = self._z, self._t, self._u, self._b, self._b2, self._s, self._c
        np.add(self.keys, np.uint64(((k + 1) * _GAMMA) & _MASK64), out=z)
        np.right_shift(z, _S30, out=t)
        np.bitwise_xor(z, t, out=z)
        np.multiply(z, _M1, out=z)
        np.right_shift(z, _S27, out=t)
        np.bitwise_xor(z, t, out=z)
        np.multiply(z, _M2, out=z)
        np.right_shift(z, _S31, out=t)
        np.bitwise_xor(z, t, out=z)
        # radius from the high 32 bits: u ∈ (0, 1)
        np.right_shift(z, _S32, out=t)
        np.add(t, 0.5, out=u)
        u *= 2.0**-32
        np.log(u, out=u)
        u *= -2.0
        np.sqrt(u, out=u)
        # quarter angle from the low 32 bits: b = θ/4 ∈ [−π/4, π/4)
        np.bitwise_and(z, _LO32, out=t)
        np.multiply(t, 2.0**-32, out=b)
        b -= 0.5
        b *= 0.5 * np.pi
        np.multiply(b, b, out=b2)
        s.fill(_SIN[-1])
        for coef in _SIN[-2::-1]:
            s *= b2
            s += coef
        s *= b2
        s += 1.0
        s *= b
        c.fill(_COS[-1])
        for coef in _COS[-2::-1]:
            c *= b2
            c += coef
        c *= b2
        c += 1.0
        for _ in range(2):  # sin 2x = 2 sin x cos x, cos 2x = cos² x − sin² x
            np.multiply(s, c, out=b)
            np.multiply(c, c, out=b2)
            np.multiply(s, s, out=s)
            np.subtract(b2, s, out=c)
            np.multiply(b, 2.0, out=s)
        m = s.shape[-1]
        np.multiply(u, c, out=self.out[:, :m])
        np.multiply(u, s, out=self.out[:, m:])
        return self.out


# ---------------------------------------------------------------------------
# The batch simulation
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Paths:
    """Which optional stages are on — decided from the configuration only."""

    noise: bool
    delay: int  # length of the delay line (max delay + 1), 0 = no delay stage
    eq4: bool
    lag: bool
    varying_limits: bool


def paths(cfg: MonteCarloConfig) -> Paths:
    d = cfg.draws
    max_delay = int(d.delay_periods.support()[1])
    return Paths(
        noise=d.angle_noise_std.support()[1] > 0 or d.rate_noise_std.support()[1] > 0,
        delay=max_delay + 1 if max_delay > 0 else 0,
        eq4=cfg.allocation == "eq4",
        lag=cfg.allocation == "eq4" and d.rotor_lag_tau.support()[1] > 0,
        varying_limits=d.rotor_speed_min.varies or d.rotor_speed_max.varies,
    )


def simulate_group(law: str, cfg: MonteCarloConfig, d: Draws, dt: float,
                   progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Fly `law` for every run in `d` (all with control period dt, s); per-run metrics.

    Returns METRIC_NAMES arrays (n, 3) per axis and RUN_METRICS arrays (n,)
    (`success` is added by `judge`).
    """
    B = d.n
    n = int(round(cfg.duration / dt))
    p = paths(cfg)
    lp = cfg.gains.law_params()
    af = cfg.airframe.model()
    j0, k0 = af.inertia_array, af.drag_array  # nominal: what the law knows
    jr0, om0 = af.rotor_inertia, af.residual_rotor_speed
    plant = PaperPlantParams(j0 * d.inertia_scale, k0 * d.drag_scale, d.rotor_inertia, d.residual_rotor_speed)
    x = np.empty((B, 6))
    x[:, :3] = PAPER_X0[:3] + d.x0_angle_offset
    x[:, 3:] = PAPER_X0[3:] + d.x0_rate_offset
    ts = np.arange(n) * dt
    ref, ref_rate, ref_acc, _ = paper_trajectory(ts)
    acc = MetricsAccumulator(dt, cfg.duration, (B, 3), tol=cfg.spec.settle_tol)
    frozen = np.zeros(B, dtype=bool)
    any_frozen = False
    no_sat = np.zeros(B, dtype=bool)

    if p.noise:
        noise = CounterNoise(d.noise_key)
        sig = np.empty((B, 6))
        sig[:, :3] = d.angle_noise_std[:, None]
        sig[:, 3:] = d.rate_noise_std[:, None]
        meas = np.empty((B, 6))
        z1_true = np.empty((B, 3))
    if p.delay:
        L = p.delay
        line = np.zeros((L * B, 3))  # torque commands of the last L periods; zero before the start
        ar = np.arange(B)
        lag_d = d.delay_periods
    if p.eq4:
        thrust = af.hover_thrust
        # the drawn limits, when they are the same for every run (else `run_mixer` below)
        mixer = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, cfg.draws.rotor_speed_min.support()[0],
                      cfg.draws.rotor_speed_max.support()[0])
        c = mixer.c
        el, yb = mixer.M[1, 1], mixer.M[3, 1]  # arm length l, yaw ratio b of eq. (4)
        minv = mixer.M_inv
        t_base = minv[:, 0] * thrust  # (4,) thrust share of each rotor
        t_lo = c * d.rotor_speed_min**2
        t_hi = c * d.rotor_speed_max**2
        margin = 1e-9 * (t_hi - t_lo)  # strictly inside: no doubt that Mixer.allocate would not saturate
        t_lo_in, t_hi_in = t_lo + margin, t_hi - margin
        T = np.empty((B, 4))
        t_a, t_b = np.empty(B), np.empty(B)
        if p.varying_limits:
            run_mixer = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, d.rotor_speed_min, d.rotor_speed_max)
        tmp = np.empty((B, 4))
    if p.lag:
        lag = RotorLag(d.rotor_lag_tau, dt)
        w = np.full((B, 4), math.sqrt(af.hover_thrust / (4.0 * c)))  # rotor speeds, start at hover
        w_cmd = np.empty((B, 4))
        w_mean = np.empty((B, 4))
        wr = np.empty((B, 4))

    with np.errstate(all="ignore"):
        for k in range(n):
            if p.noise:
                np.multiply(noise.normals(k), sig, out=meas)
                meas += x
                u, z1, _ = law_torque(law, meas[:, :3], meas[:, 3:], ref[k], ref_rate[k], ref_acc[k], lp,
                                      j0, k0, jr0, om0)
                # true tracking error for the metrics
                np.subtract(x[:, :3], ref[k], out=z1_true)
                wrap_angle(z1_true, out=z1_true)
            else:
                u, z1, _ = law_torque(law, x[:, :3], x[:, 3:], ref[k], ref_rate[k], ref_acc[k], lp,
                                      j0, k0, jr0, om0)
                z1_true = z1
            # Output delay: the torque applied now was commanded delay_periods ago.
            if p.delay:
                slot = k % L
                line[slot * B:(slot + 1) * B] = u
                u_cmd = line[((k - lag_d) % L) * B + ar]
            else:
                u_cmd = u
            # Eq. (4) allocation. Demands strictly inside the rotor limits are realised exactly
            # (M·M⁻¹·u = u); the others go through Mixer.allocate's sequential desaturation.
            sat = no_sat
            if p.eq4:
                np.add(t_base, np.multiply(u_cmd[:, 0:1], minv[:, 1], out=tmp), out=T)
                T += np.multiply(u_cmd[:, 1:2], minv[:, 2], out=tmp)
                T += np.multiply(u_cmd[:, 2:3], minv[:, 3], out=tmp)
                np.minimum(np.minimum(T[:, 0], T[:, 1], out=t_a), np.minimum(T[:, 2], T[:, 3], out=t_b), out=t_a)
                inside = t_a >= t_lo_in
                np.maximum(np.maximum(T[:, 0], T[:, 1], out=t_a), np.maximum(T[:, 2], T[:, 3], out=t_b), out=t_a)
                inside &= t_a <= t_hi_in
                if p.lag:
                    np.sqrt(np.divide(T, c, out=w_cmd), out=w_cmd)
                tq = u_cmd
                if not inside.all():
                    idx = np.flatnonzero(~inside)
                    m = len(idx)
                    # numpy's matmul takes another (BLAS gemv) route for a single row, rounding the
                    # last bit differently; two rows keep a run's arithmetic independent of its batch.
                    rows = np.repeat(idx, 2) if m == 1 else idx
                    mx = run_mixer.subset(rows) if p.varying_limits else mixer
                    al = mx.allocate(thrust, u_cmd[rows])
                    sat = no_sat.copy()
                    sat[idx] = al.saturated[:m]
                    if p.lag:
                        w_cmd[idx] = al.rotor_speed[:m]
                    else:
                        tq = u_cmd.copy()
                        tq[idx] = al.torque[:m]
                if p.lag:
                    # Exact first-order lag step; the plant sees the eq. (4) torques of the mean speed.
                    lag.step_into(w, w_cmd, w_mean)
                    w_mean *= w_mean
                    w_mean *= c  # per-rotor thrust cΩ² (N) of the mean speed
                    tq = wrench(w_mean, el, yb, out=wr)[:, 1:]
            else:
                tq = u_cmd
            if any_frozen:
                z1_true = np.where(frozen[:, None], np.nan, z1_true)
            acc.update(z1_true, u, saturated=sat if p.eq4 else None)
            x_new = paper_step(x, tq, plant, dt, cfg.plant_substeps)
            # Divergence: non-finite or |rate| beyond max_rate → the run is frozen at its last sane state.
            rate_ok = np.abs(x_new[:, 3:]) <= cfg.max_rate
            if not rate_ok.all():
                frozen |= ~rate_ok.all(axis=1)
                any_frozen = True
                x_new[frozen] = x[frozen]
            x = x_new
            if progress is not None and (k + 1) % PROGRESS_EVERY == 0:
                progress(B * PROGRESS_EVERY)
    if progress is not None and n % PROGRESS_EVERY:
        progress(B * (n % PROGRESS_EVERY))
    res = {name: np.array(v, dtype=float) for name, v in acc.result().items()}
    sat_res = acc.saturation()
    res["diverged"] = acc.diverged | frozen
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


# ---------------------------------------------------------------------------
# Tasks, pool, study
# ---------------------------------------------------------------------------

_W: dict = {}


def _init_worker(cfg: MonteCarloConfig, counter) -> None:
    _W["cfg"], _W["counter"] = cfg, counter


def _count(n: int) -> None:
    c = _W.get("counter")
    if c is not None:
        with c.get_lock():
            c.value += n


def run_task(cfg: MonteCarloConfig, law: str, batch: int,
             progress: Callable[[int], None] | None = None) -> tuple[str, int, dict[str, np.ndarray], float]:
    """One unit of work: batch `batch` of law `law`. Pure: (config, law, batch) → (law, batch, metrics, cpu s)."""
    t0 = time.process_time()
    res = simulate(law, cfg, draw_batch(cfg, batch), progress)
    return law, batch, res, time.process_time() - t0


def _pool_task(args: tuple[str, int]) -> tuple[str, int, dict[str, np.ndarray], float]:
    return run_task(_W["cfg"], args[0], args[1], _count)


@dataclass
class Study:
    cfg: MonteCarloConfig
    draws: Draws
    results: dict[str, dict[str, np.ndarray]]  # law → metric → (runs, ...) array
    cpu_s: dict[str, float]
    wall_s: float
    workers: int


def assemble(cfg: MonteCarloConfig, parts: Sequence[tuple[str, int, dict[str, np.ndarray], float]]
             ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, float]]:
    """Concatenate task results by batch index (the order they arrived in does not matter)."""
    results: dict[str, dict[str, np.ndarray]] = {}
    cpu: dict[str, float] = {law: 0.0 for law in cfg.laws}
    by_key = {(law, b): res for law, b, res, _ in parts}
    for law, _, _, c in parts:
        cpu[law] += c
    nb = n_batches(cfg)
    for law in cfg.laws:
        chunks = [by_key[(law, b)] for b in range(nb)]
        results[law] = {name: np.concatenate([ch[name] for ch in chunks]) for name in chunks[0]}
    return results, cpu


class Progress:
    """A progress bar on stderr (\\r-redrawn on a terminal, a line every ~10 s otherwise)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled = max(total, 1), enabled
        self.done = 0
        self.t0 = time.perf_counter()
        self._last = 0.0
        self.tty = sys.stderr.isatty()

    def add(self, n: int) -> None:
        self.set(self.done + n)

    def set(self, done: int, force: bool = False) -> None:
        self.done = done
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < (0.2 if self.tty else 10.0):
            return
        self._last = now
        f = min(1.0, self.done / self.total)
        el = now - self.t0
        eta = f"{el * (1 - f) / f:6.1f} s" if f > 0 else "     -"
        bar = "#" * int(30 * f) + "-" * (30 - int(30 * f))
        msg = f"montecarlo [{bar}] {100 * f:5.1f}%  {el:6.1f} s elapsed, ETA {eta}"
        sys.stderr.write(("\r" + msg) if self.tty else (msg + "\n"))
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            self.set(self.total, force=True)
            if self.tty:
                sys.stderr.write("\n")
            sys.stderr.flush()


def run_study(cfg: MonteCarloConfig, workers: int = 1, progress: bool = False) -> Study:
    """All laws × batches, in-process (workers = 1) or on a bounded spawn pool."""
    t0 = time.perf_counter()
    draws = draw_all(cfg)
    tasks = [(law, b) for b in range(n_batches(cfg)) for law in cfg.laws]
    total = work_units(cfg, draws) * len(cfg.laws)
    bar = Progress(total, progress)
    workers = max(1, min(workers, len(tasks)))
    parts = []
    if workers == 1:
        for law, b in tasks:
            parts.append(run_task(cfg, law, b, bar.add))
    else:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        ctx = mp.get_context("spawn")
        counter = ctx.Value("q", 0)
        # A worker that dies (or cannot start) breaks the pool: the futures raise
        # BrokenProcessPool instead of the study waiting for ever.
        pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(cfg, counter))
        try:
            pending = {pool.submit(_pool_task, t) for t in tasks}
            deadline = time.monotonic() + 24 * 3600.0  # bounded wait (a day)
            while pending:
                if time.monotonic() > deadline:
                    raise RuntimeError("Monte Carlo study did not finish within a day")
                done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                parts.extend(f.result() for f in done)
                bar.set(counter.value)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    bar.close()
    results, cpu = assemble(cfg, parts)
    return Study(cfg, draws, results, cpu, time.perf_counter() - t0, workers)


# ---------------------------------------------------------------------------
# Outputs
# ---------------------------------------------------------------------------

_AX = ("x", "y", "z")
_X0_NAMES = {"x0_angle_offset": ("roll", "pitch", "yaw"), "x0_rate_offset": ("p", "q", "r")}


def draw_columns(d: Draws) -> dict[str, np.ndarray]:
    """Flat (runs,) columns of the draws, e.g. inertia_scale_x, x0_angle_offset_roll."""
    cols: dict[str, np.ndarray] = {}
    for name in DRAW_SPECS:
        v = getattr(d, name)
        if v.ndim == 2:
            sfx = _X0_NAMES.get(name, _AX)
            for i in range(3):
                cols[f"{name}_{sfx[i]}"] = v[:, i]
        else:
            cols[name] = v
    return cols


def metric_columns(res: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {}
    for name in METRIC_NAMES:
        for i, ch in enumerate(CHANNELS):
            cols[f"{name}_{ch}"] = res[name][:, i]
    for name in RUN_METRICS:
        cols[name] = res[name]
    return cols


def write_results(study: Study, out: Path) -> list[Path]:
    """results.npz (arrays) and results.csv (one row per run and law: draws and metrics)."""
    d = study.draws
    arrays: dict[str, np.ndarray] = {"run": d.run, "laws": np.array(study.cfg.laws)}
    for f in fields(Draws):
        if f.name != "run":
            arrays[f"draw_{f.name}"] = getattr(d, f.name)
    for law, res in study.results.items():
        for name, v in res.items():
            arrays[f"{law}_{name}"] = v
    np.savez_compressed(out / "results.npz", **arrays)

    dcols = draw_columns(d)
    header = ["run", "law", *dcols]
    first = next(iter(study.results.values()))
    mnames = list(metric_columns(first))
    header += mnames
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        dvals = [[_fmt(v) for v in col] for col in dcols.values()]
        for law, res in study.results.items():
            mcols = metric_columns(res)
            mvals = [[_fmt(v) for v in mcols[m]] for m in mnames]
            for i in range(d.n):
                w.writerow([int(d.run[i]), law, *(c[i] for c in dvals), *(c[i] for c in mvals)])
    return [out / "results.npz", out / "results.csv"]


def _fmt(v) -> str:
    if isinstance(v, np.bool_ | bool):
        return "1" if v else "0"
    if isinstance(v, np.integer | int):
        return str(int(v))
    v = float(v)
    return "nan" if math.isnan(v) else ("inf" if math.isinf(v) else f"{v:.9g}")


def _q(x: np.ndarray, qs: Sequence[float]) -> list[float | None]:
    """Order-statistic quantiles (no interpolation, so ±inf entries are fine); None for no data."""
    if x.size == 0:
        return [None for _ in qs]
    v = np.quantile(x, qs, method="inverted_cdf")
    return [float(a) if np.isfinite(a) else None for a in v]


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion k/n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


QS = (0.5, 0.9, 0.99)


def _binned(x: np.ndarray, ok: np.ndarray, bins: int = 5) -> list[dict]:
    """Success rate in quantile bins of x (or per value for a few discrete values)."""
    vals = np.unique(x)
    out = []
    if len(vals) <= 6:
        for v in vals:
            m = x == v
            out.append({"lo": float(v), "hi": float(v), "n": int(m.sum()), "success": float(ok[m].mean())})
        return out
    edges = np.quantile(x, np.linspace(0, 1, bins + 1))
    for i in range(bins):
        m = (x >= edges[i]) & ((x < edges[i + 1]) if i < bins - 1 else (x <= edges[i + 1]))
        if m.any():
            out.append({"lo": float(edges[i]), "hi": float(edges[i + 1]), "n": int(m.sum()),
                        "success": float(ok[m].mean())})
    return out


def scale_parameters(d: Draws) -> dict[str, np.ndarray]:
    """One scalar per run per varying parameter, for "success vs parameter" (vectors: geometric/RMS mean)."""
    cand = {
        "inertia_scale (geo. mean)": np.exp(np.log(d.inertia_scale).mean(axis=1)),
        "drag_scale (geo. mean)": np.exp(np.log(np.maximum(d.drag_scale, 1e-300)).mean(axis=1)),
        "rotor_inertia (kg·m²)": d.rotor_inertia,
        "residual_rotor_speed (rad/s)": d.residual_rotor_speed,
        "x0 angle offset RMS (rad)": np.sqrt((d.x0_angle_offset**2).mean(axis=1)),
        "x0 rate offset RMS (rad/s)": np.sqrt((d.x0_rate_offset**2).mean(axis=1)),
        "angle_noise_std (rad)": d.angle_noise_std,
        "rate_noise_std (rad/s)": d.rate_noise_std,
        "delay_periods": d.delay_periods.astype(float),
        "control_period (s)": d.control_period,
        "rotor_lag_tau (s)": d.rotor_lag_tau,
        "rotor_speed_min (rad/s)": d.rotor_speed_min,
        "rotor_speed_max (rad/s)": d.rotor_speed_max,
    }
    return {k: v for k, v in cand.items() if v.size and np.ptp(v) > 0}


def summarise(study: Study) -> dict:
    """summary.json: the spec, and per law success, divergence, settle/peak/saturation percentiles."""
    cfg, d = study.cfg, study.draws
    scales = scale_parameters(d)
    laws: dict[str, dict] = {}
    for law, res in study.results.items():
        ok = res["success"]
        n, k = int(ok.size), int(ok.sum())
        lo, hi = wilson(k, n)
        div = res["diverged"]
        st = res["settle_time_s"]
        st_all = np.where(np.isfinite(st), st, np.inf).max(axis=1)
        st_all = np.where(div, np.inf, st_all)
        fin = ~div
        peaks = {ch: _q(res["u_peak"][fin, i], QS) for i, ch in enumerate(CHANNELS)}
        laws[law] = {
            "label": LAW_LABELS[law],
            "runs": n,
            "success": k,
            "success_rate": k / n,
            "success_ci95": [lo, hi],
            "diverged": int(div.sum()),
            "never_settled": int((~np.isfinite(st_all)).sum()),
            "settle_time_s": dict(zip(("p50", "p90", "p99"), _q(st_all, QS), strict=True)),
            "settle_time_s_per_axis_p50": {ch: _q(np.where(np.isfinite(st[:, i]), st[:, i], np.inf), (0.5,))[0]
                                           for i, ch in enumerate(CHANNELS)},
            "u_peak_Nm": {ch: dict(zip(("p50", "p90", "p99"), v, strict=True)) for ch, v in peaks.items()},
            "sat_max_s": dict(zip(("p50", "p90", "p99"), _q(res["sat_max_s"], QS), strict=True)),
            "saturated_runs": int((res["sat_frac"] > 0).sum()),
            "success_vs_parameter": {name: _binned(x, ok) for name, x in scales.items()},
        }
    paired = {}
    names = list(study.results)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            sa, sb = study.results[a]["success"], study.results[b]["success"]
            paired[f"{a}_vs_{b}"] = {"both": int((sa & sb).sum()), f"only_{a}": int((sa & ~sb).sum()),
                                     f"only_{b}": int((~sa & sb).sum()), "neither": int((~sa & ~sb).sum())}
    total_runs = d.n * len(study.results)
    return {
        "spec": {
            "text": spec_text(cfg),
            "settle_tol_rad": cfg.spec.settle_tol,
            "settle_within_s": cfg.spec.settle_within,
            "max_saturation_s": cfg.spec.max_saturation,
            "max_rate_rad_s": cfg.max_rate,
        },
        "runs_per_law": d.n,
        "seed": cfg.seed,
        "batch_size": cfg.batch_size,
        "duration_s": cfg.duration,
        "allocation": cfg.allocation,
        "workers": study.workers,
        "wall_s": study.wall_s,
        "runs_per_s_wall": total_runs / study.wall_s if study.wall_s > 0 else None,
        "cpu_s_per_law": study.cpu_s,
        "laws": laws,
        "paired": paired,
        "config": to_dict(cfg),
    }


def spec_text(cfg: MonteCarloConfig) -> str:
    s = cfg.spec
    alloc = (f"no eq. (4) allocation saturation lasting longer than {s.max_saturation:g} s"
             if cfg.allocation == "eq4" else "ideal torques (no allocation)")
    return (f"success = every axis |z1| ≤ {s.settle_tol:g} rad from t ≤ {s.settle_within:g} s to the end of the "
            f"{cfg.duration:g} s horizon, {alloc}, and not diverged (non-finite state or |rate| > "
            f"{cfg.max_rate:g} rad/s)")


def _s(v: float | None, fmt: str = ".2f") -> str:
    return "never" if v is None else format(v, fmt)


def summary_markdown(doc: dict) -> str:
    lines = [
        f"# attctl montecarlo — {doc['runs_per_law']} runs per law, seed {doc['seed']}, "
        f"horizon {doc['duration_s']:g} s",
        "",
        f"Spec: {doc['spec']['text']}.",
        "",
        "| law | success | 95 % CI | diverged | settle p50 / p90 / p99 (s) | never settled | "
        "peak u p50 / p99 roll, pitch, yaw (N·m) | longest saturation p50 / p99 (s) |",
        "| --- | ---: | :---: | ---: | :---: | ---: | :---: | :---: |",
    ]
    for law, s in doc["laws"].items():
        st = s["settle_time_s"]
        pk = s["u_peak_Nm"]
        peaks = ", ".join(f"{_s(pk[ch]['p50'], '.3g')} / {_s(pk[ch]['p99'], '.3g')}" for ch in CHANNELS)
        sm = s["sat_max_s"]
        lines.append(
            f"| {law.upper()} | {100 * s['success_rate']:.1f} % ({s['success']}/{s['runs']}) | "
            f"{100 * s['success_ci95'][0]:.1f}–{100 * s['success_ci95'][1]:.1f} % | {s['diverged']} | "
            f"{_s(st['p50'])} / {_s(st['p90'])} / {_s(st['p99'])} | {s['never_settled']} | {peaks} | "
            f"{_s(sm['p50'], '.3f')} / {_s(sm['p99'], '.3f')} |")
    first = next(iter(doc["laws"].values()))
    for pname in ("control_period (s)", "delay_periods"):
        if pname not in first["success_vs_parameter"]:
            continue
        bins = first["success_vs_parameter"][pname]
        lines += ["", f"Success rate by {pname}:", "",
                  "| " + pname + " | runs | " + " | ".join(law.upper() for law in doc["laws"]) + " |",
                  "| ---: | ---: |" + " ---: |" * len(doc["laws"])]
        for i, b in enumerate(bins):
            row = [f"{b['lo']:g}", str(b["n"])]
            row += [f"{100 * s['success_vs_parameter'][pname][i]['success']:.1f} %" for s in doc["laws"].values()]
            lines.append("| " + " | ".join(row) + " |")
    if doc["paired"]:
        lines += ["", "Paired (same draws): runs where both / only one / neither law met the spec:", ""]
        for key, v in doc["paired"].items():
            lines.append(f"- {key.replace('_vs_', ' vs ').upper()}: " + ", ".join(f"{k} {n}" for k, n in v.items()))
    lines += ["", f"{doc['workers']} worker(s), {doc['wall_s']:.1f} s wall; CPU s per law: "
              + ", ".join(f"{k} {v:.1f}" for k, v in doc["cpu_s_per_law"].items())]
    return "\n".join(lines) + "\n"


def plot_study(study: Study, doc: dict, out: Path) -> list[Path]:
    """settle_time.png, peak_torque.png, success_vs_parameter.png (needs matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    cfg = study.cfg
    fig, ax = plt.subplots(figsize=(8, 4.5))
    bins = np.linspace(0, cfg.duration, 61)
    for law, res in study.results.items():
        st = np.where(np.isfinite(res["settle_time_s"]), res["settle_time_s"], np.inf).max(axis=1)
        st = st[np.isfinite(st) & ~res["diverged"]]
        never = res["settle_time_s"].shape[0] - st.size
        ax.hist(st, bins=bins, histtype="step", lw=1.5, label=f"{LAW_LABELS[law]} ({never} never settled)")
    ax.axvline(cfg.spec.settle_within, color="k", ls="--", lw=1, label="spec")
    ax.set_xlabel(f"settle time, slowest axis (s) — |z1| ≤ {cfg.spec.settle_tol:g} rad to the end")
    ax.set_ylabel("runs")
    ax.set_title("Settle-time distribution")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "settle_time.png", dpi=110)
    plt.close(fig)
    files.append(out / "settle_time.png")

    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    allp = np.concatenate([r["u_peak"][~r["diverged"]].ravel() for r in study.results.values()])
    allp = allp[np.isfinite(allp) & (allp > 0)]
    if allp.size:
        edges = np.logspace(np.log10(allp.min()), np.log10(allp.max()) + 1e-9, 50)
        for i, ch in enumerate(CHANNELS):
            for law, res in study.results.items():
                v = res["u_peak"][~res["diverged"], i]
                axes[i].hist(v[np.isfinite(v) & (v > 0)], bins=edges, histtype="step", lw=1.5,
                             label=LAW_LABELS[law])
            axes[i].set_xscale("log")
            axes[i].set_xlabel(f"peak |u{i + 2}| (N·m), {ch}")
        axes[0].set_ylabel("runs")
        axes[0].legend()
    fig.suptitle("Peak commanded torque")
    fig.tight_layout()
    fig.savefig(out / "peak_torque.png", dpi=110)
    plt.close(fig)
    files.append(out / "peak_torque.png")

    first = next(iter(doc["laws"].values()))["success_vs_parameter"]
    names = list(first)
    if names:
        ncol = 4
        nrow = -(-len(names) // ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3.2 * nrow), squeeze=False)
        for a, name in zip(axes.flat, names, strict=False):
            for law, s in doc["laws"].items():
                bins_ = s["success_vs_parameter"][name]
                xc = [0.5 * (b["lo"] + b["hi"]) for b in bins_]
                a.plot(xc, [100 * b["success"] for b in bins_], "o-", label=law.upper())
            a.set_xlabel(name)
            a.set_ylim(-5, 105)
            a.grid(alpha=0.3)
        for a in axes.flat[len(names):]:
            a.axis("off")
        axes[0, 0].set_ylabel("success (%)")
        axes[0, 0].legend()
        fig.suptitle("Success rate vs drawn parameter (quantile bins)")
        fig.tight_layout()
        fig.savefig(out / "success_vs_parameter.png", dpi=100)
        plt.close(fig)
        files.append(out / "success_vs_parameter.png")
    return files


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attctl montecarlo",
                                description="Vectorised Monte Carlo robustness study of the three laws "
                                            "(paired: the same draws for every law).")
    p.add_argument("--runs", type=int, help="runs per law (default: config, 1000)")
    p.add_argument("--laws", help="comma-separated laws (default: cbsc,sftbsc,nftbsc)")
    p.add_argument("--seed", type=int, help="root seed (default: config)")
    p.add_argument("--out", default="montecarlo-out", help="output directory (default: montecarlo-out/)")
    p.add_argument("--workers", type=int, default=min(os.cpu_count() or 1, 8),
                   help="worker processes (default: the CPU count, at most 8)")
    p.add_argument("--duration", type=float, help="horizon, s (default: config, 10)")
    p.add_argument("--batch-size", type=int, help="runs per batch (default: config, 2500)")
    p.add_argument("-c", "--config", help=f"study config YAML (default: embedded = {DEFAULT_CONFIG.name})")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--progress", choices=("auto", "on", "off"), default="auto",
                   help="progress bar on stderr (auto: for studies of more than ~20 s)")
    return p


def load_study_config(args: argparse.Namespace) -> MonteCarloConfig:
    """Config file (or the embedded defaults) + --set + the explicit flags, strictly validated."""
    data = read_yaml(args.config) if args.config else {}
    data = merge(data, parse_set(args.set))
    if args.runs is not None:
        if args.runs < 1:
            raise ConfigError(f"--runs: must be >= 1, got {args.runs}")
        data["runs"] = args.runs
    if args.laws is not None:
        laws = [s.strip().lower() for s in args.laws.split(",") if s.strip()]
        bad = [s for s in laws if s not in LAW_NAMES]
        if bad or not laws:
            raise ConfigError(f"--laws: unknown law {', '.join(map(repr, bad)) or '(none)'}; "
                              f"choose from {', '.join(LAW_NAMES)}")
        data["laws"] = laws
    if args.seed is not None:
        if args.seed < 0:
            raise ConfigError(f"--seed: must be >= 0, got {args.seed}")
        data["seed"] = args.seed
    if args.duration is not None:
        data["duration"] = args.duration
    if args.batch_size is not None:
        data["batch_size"] = args.batch_size
    cfg = build(MonteCarloConfig, data)
    if cfg.allocation == "ideal" and cfg.draws.rotor_lag_tau.support()[1] > 0:
        raise ConfigError("draws.rotor_lag_tau: rotor lag needs allocation: eq4 (rotor speeds)")
    return cfg


def main(argv: Sequence[str] | None = None) -> int:
    """`attctl montecarlo`: 0 on success, 2 on bad arguments or config, 1 on a runtime failure."""
    try:
        args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        if not 1 <= args.workers <= 64:
            raise ConfigError(f"--workers: {args.workers} out of range [1, 64]")
        cfg = load_study_config(args)
    except ConfigError as exc:
        print(f"attctl montecarlo: config error: {exc}", file=sys.stderr)
        return 2
    plots = not args.no_plots
    if plots:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            plots = False
            print("attctl montecarlo: matplotlib not installed, skipping the figures "
                  "(pip install 'attctl[plot]' or pip install matplotlib)", file=sys.stderr)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"attctl montecarlo: --out {out}: {exc}", file=sys.stderr)
        return 2
    work = cfg.runs * len(cfg.laws) * cfg.duration / min(cfg.draws.control_period.support_values())
    show = args.progress == "on" or (args.progress == "auto" and work > 2e7)
    try:
        study = run_study(cfg, args.workers, progress=show)
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # a runtime failure: say what, exit 1
        print(f"attctl montecarlo: failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    files = write_results(study, out)
    doc = summarise(study)
    (out / "summary.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    md = summary_markdown(doc)
    (out / "summary.md").write_text(md)
    files += [out / "summary.json", out / "summary.md"]
    if plots:
        files += plot_study(study, doc, out)
    print(md)
    print(f"{cfg.runs} runs × {len(cfg.laws)} laws in {study.wall_s:.1f} s wall "
          f"({cfg.runs * len(cfg.laws) / study.wall_s:.0f} runs/s, {study.workers} worker(s))")
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


if __name__ == "__main__":
    sys.exit(main())
