"""The Monte Carlo study: tasks, the local process pool, assembly, progress.

A study is the map `(law, b) ↦ run_task(config, law, b)` over laws × range(n_batches),
followed by a concatenation in b order (`assemble`); each task is a pure function of
the (picklable, frozen) config and two small integers, needs no shared state, and
returns small arrays (≈ 30 floats per run). That is how a distributed engine runs it
(`sitl/montecarlo/dask_engine.py`: one Dask task per (law, batch); Ray `remote`, a Spark
RDD of (law, b) pairs or a batch-job array with `b` as the index would do the same), and
the numbers are identical to a local run: neither the seed of a batch nor the arithmetic
of a run depends on where, in which order, or beside which other runs it is computed
(a batch equals its runs done one at a time, bit for bit).

The local engine (`run_study`: in-process, or a process pool with --workers) uses that
freedom for speed: it regroups the same runs into work units of one law and one control
period across batches (`plan_units`, `run_runs`) — fewer, larger arrays, so numpy's
per-call cost is paid once per step for all the runs of a period rather than once per
batch — splits the largest units so that the pool stays balanced, and hands them out
largest first. Its results equal `assemble` of the `run_task`s, bit for bit.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sitl.montecarlo.config import MonteCarloConfig
from sitl.montecarlo.draws import Draws, draw_all, draw_batch, n_batches
from sitl.montecarlo.simulation import simulate, work_units

_W: dict = {}  # a pool worker's config and shared progress counter (set by _init_worker)


def _init_worker(cfg: MonteCarloConfig, counter: Any) -> None:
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


def run_runs(cfg: MonteCarloConfig, law: str, runs: np.ndarray,
             progress: Callable[[int], None] | None = None) -> tuple[str, np.ndarray, dict[str, np.ndarray], float]:
    """One local work unit: the runs `runs` (study-wide indices, any batches) of law `law`. Pure:
    (config, law, runs) → (law, runs, metrics of those runs, cpu s)."""
    t0 = time.process_time()
    runs = np.asarray(runs, dtype=np.int64)
    batches = np.unique(runs // cfg.batch_size)
    d = Draws.concat([draw_batch(cfg, int(b)) for b in batches])
    d = d.take(np.searchsorted(d.run, runs))
    res = simulate(law, cfg, d, progress)
    return law, runs, res, time.process_time() - t0


#: Cost model of a unit: steps × (UNIT_OVERHEAD_RUNS + runs) — numpy's fixed per-step cost is about that
#: of this many runs' arithmetic (measured: ~0.2 ms per step against ~0.5 µs per run-step).
UNIT_OVERHEAD_RUNS = 400


def plan_units(cfg: MonteCarloConfig, draws: Draws, workers: int) -> list[tuple[str, np.ndarray]]:
    """The local engine's work units, largest first: (law, study-wide run indices of one control period).

    Each (law, period) is one unit unless it would cost more than 1/(2·workers) of the study, in which
    case it is cut into equal parts (so that list scheduling of the sorted units stays balanced)."""
    periods = [(float(dt), np.flatnonzero(draws.control_period == dt)) for dt in np.unique(draws.control_period)]
    cost = {dt: round(cfg.duration / dt) * (UNIT_OVERHEAD_RUNS + len(idx)) for dt, idx in periods}
    total = sum(cost.values()) * len(cfg.laws)
    units: list[tuple[float, str, np.ndarray]] = []
    for dt, idx in periods:
        parts = 1
        if workers > 1:
            target = total / (2 * workers)
            parts = max(1, min(len(idx), math.ceil(cost[dt] / target)))
        steps = round(cfg.duration / dt)
        for chunk in np.array_split(idx, parts):
            for law in cfg.laws:
                units.append((steps * (UNIT_OVERHEAD_RUNS + len(chunk)), law, chunk))
    units.sort(key=lambda u: -u[0])  # stable: ties keep (period, chunk, law) order
    return [(law, chunk) for _, law, chunk in units]


def _pool_unit(args: tuple[str, np.ndarray]) -> tuple[str, np.ndarray, dict[str, np.ndarray], float]:
    return run_runs(_W["cfg"], args[0], args[1], _count)


@dataclass
class Study:
    """A finished study: its config, every run's draws, per-law results, CPU s per law, wall s."""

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


def assemble_runs(cfg: MonteCarloConfig, parts: Sequence[tuple[str, np.ndarray, dict[str, np.ndarray], float]]
                  ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, float]]:
    """Place `run_runs` results by run index (any units, any order); every run of every law once."""
    results: dict[str, dict[str, np.ndarray]] = {law: {} for law in cfg.laws}
    cpu: dict[str, float] = {law: 0.0 for law in cfg.laws}
    seen = {law: 0 for law in cfg.laws}
    for law, runs, res, c in parts:
        cpu[law] += c
        seen[law] += len(runs)
        out = results[law]
        for name, v in res.items():
            if name not in out:
                out[name] = np.empty((cfg.runs,) + v.shape[1:], dtype=v.dtype)
            out[name][runs] = v
    missing = [law for law in cfg.laws if seen[law] != cfg.runs]
    if missing:
        raise RuntimeError(f"Monte Carlo units do not cover every run of {', '.join(missing)}")
    return results, cpu


class StudyProgress:
    """A progress bar on stderr (\\r-redrawn on a terminal, a line every ~10 s otherwise), counting
    run-steps out of `total`."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled = max(total, 1), enabled
        self.done = 0
        self.t0 = time.perf_counter()
        self._last = 0.0
        self.tty = sys.stderr.isatty()

    def add(self, n: int) -> None:
        """n more run-steps done."""
        self.set(self.done + n)

    def set(self, done: int, force: bool = False) -> None:
        """`done` run-steps done so far; redrawn at most every 0.2 s (tty) or 10 s unless `force`."""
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
        """Draw the full bar and end its line."""
        if self.enabled:
            self.set(self.total, force=True)
            if self.tty:
                sys.stderr.write("\n")
            sys.stderr.flush()


def run_study(cfg: MonteCarloConfig, workers: int = 1, progress: bool = False) -> Study:
    """All laws × runs on the local engine: in-process (workers = 1) or on a bounded spawn pool
    (the work units of `plan_units`)."""
    t0 = time.perf_counter()
    draws = draw_all(cfg)
    workers = max(1, workers)
    units = plan_units(cfg, draws, workers)
    workers = min(workers, len(units))
    total = work_units(cfg, draws) * len(cfg.laws)
    bar = StudyProgress(total, progress)
    parts = []
    if workers == 1:
        for law, runs in units:
            parts.append(run_runs(cfg, law, runs, bar.add))
    else:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        ctx = mp.get_context("spawn")
        counter = ctx.Value("q", 0)
        # A worker that dies (or cannot start) breaks the pool: the futures raise
        # BrokenProcessPool instead of the study waiting for ever.
        pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(cfg, counter))
        try:
            pending = {pool.submit(_pool_unit, u) for u in units}  # submitted largest first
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
    results, cpu = assemble_runs(cfg, parts)
    return Study(cfg, draws, results, cpu, time.perf_counter() - t0, workers)
