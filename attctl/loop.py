"""Fixed-rate scheduling and loop statistics (no MAVLink, no zenoh).

`FixedRateClock` keeps absolute deadlines on the monotonic clock (deadline_k
= start + k·period, so no drift accumulates) and measures lateness; when a
tick runs so late that whole periods were missed they are counted as
overruns and skipped (the loop re-phases instead of bursting). `RollingStats`
keeps the last N samples in a preallocated ring for p50/p99/max.

The lockstep driver needs no clock: the daemon ticks once per state message,
on sim time; see attctl/service.py.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import numpy as np


class RollingStats:
    """p50 / p99 / max of the last `size` samples (µs or any unit), no per-sample allocation."""

    def __init__(self, size: int = 4096) -> None:
        self._buf = np.zeros(size)
        self._n = 0
        self._i = 0
        self.max_all = 0.0

    def add(self, value: float) -> None:
        self._buf[self._i] = value
        self._i = (self._i + 1) % len(self._buf)
        if self._n < len(self._buf):
            self._n += 1
        if value > self.max_all:
            self.max_all = value

    def summary(self) -> dict[str, float]:
        """{"p50", "p99", "max"} of the window (0 when empty)."""
        if self._n == 0:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0}
        w = self._buf[: self._n]
        p50, p99 = np.percentile(w, [50, 99])
        return {"p50": float(p50), "p99": float(p99), "max": float(w.max())}

    def __len__(self) -> int:
        return self._n


class LoopStats:
    """What the control loop measures: ticks, overruns, lateness and compute time (µs) of recent ticks."""

    def __init__(self, window: int = 4096) -> None:
        self.ticks = 0
        self.overruns = 0
        self.lateness = RollingStats(window)
        self.compute = RollingStats(window)

    def doc(self) -> dict:
        """The `loop` telemetry fields measured here."""
        return {"ticks": self.ticks, "overruns": self.overruns, "lateness_us": self.lateness.summary(),
                "compute_us": self.compute.summary()}


class FixedRateClock:
    """Absolute-deadline scheduler for a loop at `rate_hz` on `clock` (monotonic s)."""

    def __init__(self, rate_hz: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.period = 1.0 / rate_hz
        self.clock = clock
        self.start = clock()
        self.k = 0
        self.overruns = 0

    @property
    def next_deadline(self) -> float:
        return self.start + (self.k + 1) * self.period

    def time_to_deadline(self) -> float:
        return self.next_deadline - self.clock()

    def advance(self, now: float) -> float:
        """Mark the tick due at `next_deadline` as started at `now`; returns lateness (s).

        Periods missed entirely are counted as overruns and skipped.
        """
        deadline = self.next_deadline
        late = now - deadline
        self.k += 1
        if late > self.period:
            missed = int(late / self.period)
            self.overruns += missed
            self.k += missed
        return late


def apply_realtime(priority: int, cpus: list[int], log: Callable[[str], None]) -> None:
    """Optional real-time knobs: SCHED_FIFO priority, CPU affinity, timer slack.

    Each knob that the OS refuses (no privilege, not Linux) logs a warning and is skipped.
    """
    if cpus:
        try:
            os.sched_setaffinity(0, set(cpus))
            log(f"loop pinned to CPUs {sorted(cpus)}")
        except (OSError, AttributeError, ValueError) as exc:
            log(f"warning: cannot set CPU affinity {cpus}: {exc}")
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            log(f"SCHED_FIFO priority {priority}")
        except (OSError, AttributeError, PermissionError) as exc:
            log(f"warning: cannot set SCHED_FIFO priority {priority}: {exc}")
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            PR_SET_TIMERSLACK = 29
            if libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) != 0:
                log("warning: cannot set timer slack")
        except OSError as exc:
            log(f"warning: cannot set timer slack: {exc}")
