"""The drawn parameters of the Monte Carlo runs, and their sensor noise.

Runs are cut into batches of `batch_size` (part of the study's identity); batch b
draws every parameter from its own stream `SeedSequence(seed, spawn_key=(b, j))`
(j = the parameter's index in DRAW_SPECS, so changing one distribution leaves the
others' draws alone), and the law is not part of the seed: every law sees the same
draws (common random numbers, a paired comparison). Sensor noise is counter-based
(splitmix64 of a per-run key and the step index, `CounterNoise`), so a run's noise
does not depend on which other runs share its array.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from sitl.montecarlo.config import DRAW_SPECS, VECTOR_DRAWS, MonteCarloConfig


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
        """Number of runs."""
        return len(self.run)

    def take(self, idx: np.ndarray | Sequence[int]) -> Draws:
        """The rows `idx` as a new Draws."""
        idx = np.asarray(idx)
        return Draws(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    @staticmethod
    def concat(parts: Sequence[Draws]) -> Draws:
        """The rows of `parts`, in order, as one Draws."""
        return Draws(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(Draws)})


def n_batches(cfg: MonteCarloConfig) -> int:
    """Number of batches of the study: ⌈runs / batch_size⌉."""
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
    """The draws of every run of the study, batch after batch."""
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


def noise_constants():
    """For the compiled noise kernel (sitl/montecarlo/compiled.py): k ↦ (key increment of step k, the two
    splitmix64 multipliers, the sin and cos Taylor coefficients as arrays)."""
    sin_c, cos_c = np.array(_SIN), np.array(_COS)
    assert len(sin_c) == 5 and len(cos_c) == 6  # the kernel's unrolled Horner

    def at(k: int) -> tuple[np.uint64, np.uint64, np.uint64, np.ndarray, np.ndarray]:
        return np.uint64(((k + 1) * _GAMMA) & _MASK64), _M1, _M2, sin_c, cos_c

    return at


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
        u, c, s = self.polar(k)
        m = s.shape[-1]
        np.multiply(u, c, out=self.out[:, :m])
        np.multiply(u, s, out=self.out[:, m:])
        return self.out

    def polar(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r, cos θ, sin θ) of step k, each (B, 3) (internal buffers): the normals are r·cos θ
        (the first three of `normals`) and r·sin θ (the last three)."""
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
        return u, c, s
