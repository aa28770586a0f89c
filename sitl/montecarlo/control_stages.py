"""The controller's stages of the Monte Carlo control step: what the law sees and what it commands.

Measured state = true state + per-run sensor noise (`SensorNoise`: angles rad, rates rad/s, the
counter-based normals of `sitl.montecarlo.draws.CounterNoise`) → the law (`LawStage`: array form of
`attctl.core.registry.make_law` with the NOMINAL model, along the section IV references; a paper law
stepped by the compiled kernels is `CompiledPaperLaw`) → the output delay of whole control periods
(`DelayLine`). Torques are N·m, every array (B, 3) over the B runs of a group, its buffers allocated once
per group. With numba installed each stage runs its arithmetic in a compiled kernel instead
(sitl/montecarlo/compiled.py: the same operations in the same order; the same bits).
"""

from __future__ import annotations

import numpy as np

from attctl.core.angles import wrap_angle
from attctl.core.laws import PAPER_LAWS, AttitudeState, BacksteppingLaw, LawOutput, Reference
from attctl.core.model import Airframe
from attctl.core.reference import paper_trajectory
from attctl.core.registry import make_law
from attctl.core.shaping import SFTBSC_Z_FLOOR
from sitl.montecarlo.compiled import KERNELS
from sitl.montecarlo.config import MonteCarloConfig
from sitl.montecarlo.draws import CounterNoise, Draws, noise_constants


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
