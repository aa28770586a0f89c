"""The Monte Carlo study: tasks, the local process pool, assembly, progress.

A study is the map `(law, b) ↦ run_task(config, law, b)` over laws × range(n_batches),
followed by a concatenation in b order (`assemble`); each task is a pure function of
the (picklable, frozen) config and two small integers, needs no shared state, and
returns small arrays (≈ 30 floats per run). It can therefore be submitted as is to a
distributed engine later (Ray `remote`, Dask `client.map`, a Spark RDD of (law, b)
pairs, or a batch-job array with `b` as the array index writing one .npz per task),
and gathered with `assemble`: the numbers are identical to a local run because
neither the seed of a batch nor its arithmetic depends on where or in which order it
runs. Only the local process pool (`--workers`) is built here.
"""

from __future__ import annotations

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


def _pool_task(args: tuple[str, int]) -> tuple[str, int, dict[str, np.ndarray], float]:
    return run_task(_W["cfg"], args[0], args[1], _count)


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
    """All laws × batches, in-process (workers = 1) or on a bounded spawn pool."""
    t0 = time.perf_counter()
    draws = draw_all(cfg)
    tasks = [(law, b) for b in range(n_batches(cfg)) for law in cfg.laws]
    total = work_units(cfg, draws) * len(cfg.laws)
    bar = StudyProgress(total, progress)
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
