"""Tracking metrics, one implementation for `attctl paper`, the demo and Monte Carlo.

Pure numpy. The accumulator is fed one control sample at a time, so it never
needs the whole history (Monte Carlo batches would not fit) and it broadcasts
over a batch axis: z1 and u are (..., 3) arrays.

Definitions (per channel roll/pitch/yaw):
    settle_time_s  the first sample time after which |z1| stays ≤ tol (0.02 rad) to the end;
                   NaN (null in JSON) if the last sample is outside the band
    iae            Σ |z1| dt over the horizon (rad·s)
    u_peak         max |u| (N·m)
    du_peak        max |u_k − u_{k−1}| / dt (N·m/s)
    final_error    max |z1| over the last `tail` seconds (rad)

Optional, per run (fed by `update(..., saturated=...)`; see `saturation()`):
    sat_max_s      longest stretch of consecutive samples with the allocation saturated (s)
    sat_frac       fraction of samples with the allocation saturated
"""

from __future__ import annotations

import numpy as np

CHANNELS = ("roll", "pitch", "yaw")
METRIC_NAMES = ("settle_time_s", "iae", "u_peak", "du_peak", "final_error")
SETTLE_TOL = 0.02  # rad
TAIL = 2.0  # s


class MetricsAccumulator:
    """Streaming metrics over samples t_k = t0 + k·dt, k = 0 … n−1."""

    def __init__(self, dt: float, duration: float, shape: tuple[int, ...] = (3,),
                 tol: float = SETTLE_TOL, tail: float = TAIL) -> None:
        self.dt = float(dt)
        self.duration = float(duration)
        self.tol = tol
        self.tail_start = duration - tail
        self.last_out = np.full(shape, -1, dtype=np.int64)  # index of last |z1| > tol
        self.iae = np.zeros(shape)
        self.u_peak = np.zeros(shape)
        self.du_peak = np.zeros(shape)
        self.final_error = np.zeros(shape)
        self.diverged = np.zeros(shape[:-1], dtype=bool)
        self._u_prev: np.ndarray | None = None
        self.k = 0
        # Saturation tracking (only when `saturated` is passed to update()).
        self.sat_run = np.zeros(shape[:-1], dtype=np.int64)  # current stretch, samples
        self.sat_max = np.zeros(shape[:-1], dtype=np.int64)  # longest stretch, samples
        self.sat_count = np.zeros(shape[:-1], dtype=np.int64)

    def update(self, z1: np.ndarray, u: np.ndarray, t: float | None = None,
               saturated: np.ndarray | None = None) -> None:
        """Add the sample at index k (time k·dt unless t, relative to the start, is given).

        saturated: optional (...,) bool, True when the allocation gave up part of the demand.
        (Updated in place, one pass per quantity: the same values as the formulas of the module
        docstring; a non-finite |z1|, |u| or |Δu|/dt counts as +inf.)
        """
        if saturated is not None:
            s = np.asarray(saturated, dtype=bool)
            self.sat_run += 1
            self.sat_run *= s  # the current stretch: +1 where saturated, else 0
            np.maximum(self.sat_max, self.sat_run, out=self.sat_max)
            self.sat_count += s
        t = self.k * self.dt if t is None else t
        az = _abs_inf(z1)
        au = _abs_inf(u)
        # a run with any non-finite z1 or u component has diverged
        if not (az.max(initial=0.0) < np.inf and au.max(initial=0.0) < np.inf):
            self.diverged |= (az == np.inf).any(axis=-1) | (au == np.inf).any(axis=-1)
        np.copyto(self.last_out, self.k, where=az > self.tol)
        self.iae += az * self.dt
        np.maximum(self.u_peak, au, out=self.u_peak)
        if self._u_prev is not None:
            du = np.subtract(u, self._u_prev)
            np.abs(du, out=du)
            du /= self.dt
            np.maximum(self.du_peak, _abs_inf(du, out=du), out=self.du_peak)
            np.copyto(self._u_prev, u)
        else:
            self._u_prev = np.array(u, dtype=float)
        if t >= self.tail_start - 1e-12:
            np.maximum(self.final_error, az, out=self.final_error)
        self.k += 1

    def settle_time(self) -> np.ndarray:
        """Settling time (s) per channel; NaN where the last sample is outside the band."""
        n = self.k
        st = (self.last_out + 1) * self.dt
        return np.where(self.last_out >= n - 1, np.nan, st)

    def saturation(self) -> dict[str, np.ndarray]:
        """sat_max_s: longest saturated stretch (s); sat_frac: saturated fraction of the samples."""
        return {"sat_max_s": self.sat_max * self.dt, "sat_frac": self.sat_count / max(self.k, 1)}

    def result(self) -> dict[str, np.ndarray]:
        """All metrics as arrays of the accumulator's shape."""
        return {
            "settle_time_s": self.settle_time(),
            "iae": self.iae.copy(),
            "u_peak": self.u_peak.copy(),
            "du_peak": self.du_peak.copy(),
            "final_error": self.final_error.copy(),
        }

    def as_json(self) -> dict[str, dict[str, float | None]]:
        """{"roll"|"pitch"|"yaw": {metric: float or None}} for one run (shape (3,))."""
        res = self.result()
        out: dict[str, dict[str, float | None]] = {}
        for i, ch in enumerate(CHANNELS):
            out[ch] = {}
            for name in METRIC_NAMES:
                v = float(res[name][..., i])
                out[ch][name] = None if not np.isfinite(v) else v
        return out


def _abs_inf(x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """|x| as a new float array (or in `out`), NaN → +inf (±inf → +inf already)."""
    a = np.abs(np.asarray(x, dtype=float), out=out) if out is not None else np.abs(np.asarray(x, dtype=float))
    a = np.asarray(a)
    if np.isnan(a.max(initial=0.0)):
        if a.ndim == 0:
            return np.asarray(np.inf)
        np.copyto(a, np.inf, where=np.isnan(a))
    return a


def metrics_from_arrays(t: np.ndarray, z1: np.ndarray, u: np.ndarray, dt: float,
                        duration: float) -> MetricsAccumulator:
    """Metrics of a recorded run: t (n,) s from the start, z1 (n,3) rad, u (n,3) N·m."""
    acc = MetricsAccumulator(dt, duration)
    for k in range(len(t)):
        acc.update(z1[k], u[k], float(t[k]))
    return acc
