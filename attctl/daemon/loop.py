"""Fixed-rate scheduling and loop statistics (no MAVLink, no zenoh).

`FixedRateClock` keeps absolute deadlines on the monotonic clock (deadline_k
= start + k·period, so no drift accumulates) and measures lateness; when a
tick runs so late that whole periods were missed they are counted as
overruns and skipped (the loop re-phases instead of bursting). `RollingStats`
keeps the last N samples in a preallocated ring for p50/p99/max.

`Waiter` is how the loop waits for its sockets: a bounded busy-poll (`spin_first`:
catch a lockstep answer without paying the cross-process wake-up of a blocking
call, ~80 µs here against ~7 µs spinning; it yields the CPU between polls, which costs
nothing on an idle core and lets the peer run on a busy one), a blocking `select` for the rest, and a
busy-wait before a real-time deadline (`spin_last`: the sleep's wake-up jitter
never reaches the tick). The real-time policies built on it are attctl.config.sections.TIMING_MODES.

The lockstep driver needs no clock: the daemon ticks once per state message,
on sim time; see attctl/service.py.
"""

from __future__ import annotations

import array
import os
import select
import socket
import time
from collections.abc import Callable, Sequence

import numpy as np


class RollingStats:
    """p50 / p99 / max of the last `size` samples (µs or any unit), no per-sample allocation."""

    def __init__(self, size: int = 4096) -> None:
        # a C double array: a per-tick store costs a third of a numpy element store; numpy reads it in place
        self._buf = array.array("d", bytes(8 * size))
        self._size = size
        self._n = 0
        self._i = 0
        self.max_all = 0.0

    def add(self, value: float) -> None:
        i = self._i
        self._buf[i] = value
        i += 1
        self._i = 0 if i == self._size else i
        if self._n < self._size:
            self._n += 1
        if value > self.max_all:
            self.max_all = value

    def summary(self) -> dict[str, float]:
        """{"p50", "p99", "max"} of the window (0 when empty)."""
        if self._n == 0:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0}
        n = self._n
        w = np.frombuffer(self._buf, dtype=float, count=n)
        # numpy's default ("linear") percentile by partition: np.percentile's own path sorts through
        # np.unique and imports numpy.ma on first use (~20 ms, a stall of the loop that first asks)
        pos = [q * (n - 1) for q in (0.50, 0.99)]
        kth = sorted({int(p) for p in pos} | {min(int(p) + 1, n - 1) for p in pos})
        part = np.partition(w, kth)
        p50, p99 = (float(part[int(p)] + (part[min(int(p) + 1, n - 1)] - part[int(p)]) * (p - int(p))) for p in pos)
        return {"p50": p50, "p99": p99, "max": float(w.max())}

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


class Waiter:
    """Wait for any of `socks` to be readable, or a timeout: spin, block, spin (see the module docstring)."""

    def __init__(self, socks: Sequence[socket.socket], clock: Callable[[], float] = time.monotonic) -> None:
        self.socks = list(socks)
        self.clock = clock
        self._poll = select.poll()
        for s in self.socks:
            self._poll.register(s, select.POLLIN)
        self.spin_hits = 0  # waits answered while spinning first
        self.blocks = 0  # waits that had to block

    def _spin(self, until: float, polite: bool) -> list[int]:
        """Busy-poll until `until`; `polite`: yield the CPU between polls, so that whatever else is runnable
        on it (the peer we wait for, on a busy machine) runs — it returns at once when nothing is. Not for
        deadlines: a yield to another task can cost its whole time slice."""
        poll, clock, yield_cpu = self._poll.poll, self.clock, os.sched_yield
        while True:
            ev = poll(0)
            if ev:
                return [fd for fd, _ in ev]
            if clock() >= until:
                return []
            if polite:
                yield_cpu()

    def wait(self, timeout: float, spin_first: float = 0.0, spin_last: float = 0.0) -> list[int]:
        """File descriptors readable within `timeout` s ([] when it passed): busy-poll for `spin_first` s,
        block until `spin_last` s before the timeout, busy-poll the rest."""
        start = self.clock()
        end = start + max(0.0, timeout)
        if spin_first > 0.0:
            ready = self._spin(min(end, start + spin_first), True)
            if ready:
                self.spin_hits += 1
                return ready
        block = end - spin_last - self.clock()
        if block > 0.0:
            try:
                r, _, _ = select.select(self.socks, [], [], block)
            except InterruptedError:
                r = []
            if r:
                self.blocks += 1
                return [s.fileno() for s in r]
        if spin_last > 0.0:
            return self._spin(end, False)
        return []


def rt_throttle_warning(spin: bool, runtime_us: str | None, period_us: str | None) -> str | None:
    """The warning for SCHED_FIFO with a loop that never sleeps (`timing: spin`) under RT throttling.

    `runtime_us` / `period_us` are the texts of /proc/sys/kernel/sched_rt_runtime_us and
    sched_rt_period_us (None when unreadable). The kernel lets real-time tasks run for runtime_us of
    every period_us (stock Linux: 950000 of 1000000) and then stops them for the rest: a spinning
    SCHED_FIFO loop misses every deadline of that gap (50 ms of every second on a stock kernel, ~50
    overruns per second at 1 kHz). None when the loop sleeps, throttling is off (-1) or unknown.
    """
    if not spin or runtime_us is None or period_us is None:
        return None
    try:
        runtime, period = int(runtime_us.strip()), int(period_us.strip())
    except ValueError:
        return None
    if runtime < 0 or period <= 0 or runtime >= period:
        return None
    gap_ms = (period - runtime) / 1000.0
    return (f"warning: SCHED_FIFO with controller.timing=spin under the kernel's RT throttling "
            f"(sched_rt_runtime_us {runtime} of sched_rt_period_us {period}): the loop never sleeps, "
            f"so the kernel stops it for {gap_ms:g} ms of every {period / 1000.0:g} ms and every deadline "
            f"in that gap is missed; use controller.timing=hybrid, or turn the throttling off "
            f"(sysctl kernel.sched_rt_runtime_us=-1) on a machine with a core kept free for the loop")


def _read_text(path: str) -> str | None:
    try:
        with open(path, encoding="ascii") as f:
            return f.read()
    except (OSError, ValueError):
        return None


def apply_realtime(priority: int, cpus: list[int], log: Callable[[str], None], spin: bool = False,
                   proc_kernel: str = "/proc/sys/kernel") -> None:
    """Optional real-time knobs: SCHED_FIFO priority, CPU affinity, timer slack.

    Each knob that the OS refuses (no privilege, not Linux) logs a warning and is skipped. With
    `spin` (the loop never sleeps) a SCHED_FIFO priority that took effect is checked against the
    kernel's RT throttling (`rt_throttle_warning`, read from `proc_kernel`).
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
        except (OSError, AttributeError, PermissionError) as exc:
            log(f"warning: cannot set SCHED_FIFO priority {priority}: {exc}")
        else:
            log(f"SCHED_FIFO priority {priority}")
            warning = rt_throttle_warning(spin, _read_text(os.path.join(proc_kernel, "sched_rt_runtime_us")),
                                          _read_text(os.path.join(proc_kernel, "sched_rt_period_us")))
            if warning is not None:
                log(warning)
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            PR_SET_TIMERSLACK = 29
            if libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) != 0:
                log("warning: cannot set timer slack")
        except OSError as exc:
            log(f"warning: cannot set timer slack: {exc}")
