"""How every figure is measured: timing of calls and the {median, p99, max} spread."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

LAWS = ("cbsc", "sftbsc", "nftbsc")
RATES = (250, 500, 1000)


def spread(samples: Sequence[float] | np.ndarray) -> dict[str, float] | None:
    """{"median", "p99", "max"} of the samples (None when there are none or any is not finite)."""
    x = np.asarray(samples, dtype=float)
    if x.size == 0 or not np.isfinite(x).all():
        return None
    return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def time_calls(fn: Callable[[int], Any], n: int, warmup: int = 200) -> np.ndarray:
    """Wall time of each call fn(i), i = 0..n−1, in µs (perf_counter_ns around every call)."""
    for i in range(warmup):
        fn(i)
    out = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn(i)
        out[i] = clock() - t0
    return out / 1000.0


def timer_overhead_us(n: int = 2000) -> float:
    return float(np.median(time_calls(lambda i: None, n)))
