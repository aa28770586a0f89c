"""The Monte Carlo study on a Dask cluster (`attctl montecarlo --scheduler tcp://HOST:PORT`, `--engine dask`).

One Dask task per (law, batch): the pure `run_task(cfg, law, batch)` of study.py, submitted with
`Client.submit` and gathered with `assemble` — the same numbers as the local engine for the same
seed (a batch's seed and its runs' arithmetic do not depend on where it runs). Dask and
distributed are an optional extra: `pip install 'attctl[dask]'`; the workers need attctl
importable (the same version) to run the tasks.

    dask scheduler --host 127.0.0.1 --port 8786 --no-dashboard
    dask worker tcp://127.0.0.1:8786 --nthreads 1 --nworkers 2
    attctl montecarlo --scheduler tcp://127.0.0.1:8786

Failures are never silent: a worker that dies mid-task has its task re-run elsewhere by the
scheduler (up to `distributed.scheduler.allowed-failures` workers lost on one task, then the
task errs with KilledWorker); a task that raises is retried `TASK_RETRIES` times; any task
still failed, or a scheduler that cannot be reached or goes away, ends the study with
`DaskEngineError` (`attctl montecarlo` exits 1 with its message).
"""

from __future__ import annotations

import logging
import time
import uuid
from typing import Any

from sitl.montecarlo.config import MonteCarloConfig
from sitl.montecarlo.draws import draw_all, draw_batch, n_batches
from sitl.montecarlo.simulation import work_units
from sitl.montecarlo.study import Study, StudyProgress, assemble, run_task

#: Times a task that raised is re-submitted (a lost worker is handled by the scheduler itself).
TASK_RETRIES = 2
#: Seconds to wait for the scheduler (connection) and for workers to appear.
CONNECT_TIMEOUT_S = 10.0
#: Upper bound on a whole study (a bounded wait; a day, as the local pool).
STUDY_TIMEOUT_S = 24 * 3600.0


class DaskEngineError(RuntimeError):
    """The study could not run on the Dask cluster (no dask, no scheduler, no workers, a failed task)."""


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise DaskEngineError("the Dask engine needs dask and distributed: pip install 'attctl[dask]'") from exc
    return distributed


def dask_available() -> bool:
    """True when dask.distributed can be imported."""
    try:
        _import_distributed()
    except DaskEngineError:
        return False
    return True


def connect(scheduler: str | None, workers: int) -> tuple[Any, Any]:
    """(client, local cluster or None): the scheduler at `scheduler` (tcp://HOST:PORT), or a local
    cluster of `workers` single-threaded worker processes on 127.0.0.1 when it is None."""
    distributed = _import_distributed()
    if scheduler is None:
        # silence_logs: the throw-away cluster's own logging stays quiet below CRITICAL — at close, a worker
        # whose heartbeat races the scheduler's shutdown logs a traceback (seen under load) though the study
        # is complete; a failing task still reaches us through its future and is reported.
        cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", scheduler_port=0, dashboard_address=None,
                                           silence_logs=logging.CRITICAL)
        return distributed.Client(cluster, timeout=CONNECT_TIMEOUT_S), cluster
    try:
        client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as exc:  # refused, unreachable, not a Dask scheduler
        raise DaskEngineError(f"cannot reach the Dask scheduler at {scheduler} within "
                              f"{CONNECT_TIMEOUT_S:g} s: {exc}") from exc
    return client, None


def run_study_dask(cfg: MonteCarloConfig, scheduler: str | None = None, workers: int = 2,
                   progress: bool = False) -> Study:
    """The study with one Dask task per (law, batch), on the scheduler `scheduler` (tcp://HOST:PORT)
    or on a local cluster of `workers` processes; the progress bar counts the finished tasks' run-steps."""
    distributed = _import_distributed()
    t0 = time.perf_counter()
    draws = draw_all(cfg)
    client, cluster = connect(scheduler, workers)
    try:
        try:
            client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise DaskEngineError(f"the Dask scheduler at {client.scheduler.address} has no workers "
                                  f"(waited {CONNECT_TIMEOUT_S:g} s)") from exc
        n_workers = len(client.nthreads())
        address = client.scheduler.address
        nb = n_batches(cfg)
        steps = {b: work_units(cfg, draw_batch(cfg, b)) for b in range(nb)}
        bar = StudyProgress(sum(steps.values()) * len(cfg.laws), progress)
        # The config goes with each task (a few kB), not scattered: a scattered value lost with its
        # workers could not be recomputed, a task's own arguments can.
        token = uuid.uuid4().hex[:12]
        futures = {client.submit(run_task, cfg, law, b, key=f"attctl-montecarlo-{law}-{b}-{token}",
                                 retries=TASK_RETRIES): (law, b)
                   for b in range(nb) for law in cfg.laws}
        parts = []
        try:
            for fut in distributed.as_completed(futures, timeout=STUDY_TIMEOUT_S):
                law, b = futures[fut]
                try:
                    parts.append(fut.result())
                except Exception as exc:  # KilledWorker, CancelledError (scheduler gone), the task's own
                    if "connection-lost" in str(exc) or client.status in ("closing", "closed"):
                        raise DaskEngineError(f"lost the connection to the Dask scheduler at {address} "
                                              f"(task ({law}, batch {b}) not finished): {exc}") from exc
                    raise DaskEngineError(f"Dask task ({law}, batch {b}) failed: {type(exc).__name__}: "
                                          f"{exc}") from exc
                bar.add(steps[b])
        except TimeoutError as exc:
            raise DaskEngineError(f"the Dask study did not finish within {STUDY_TIMEOUT_S:g} s") from exc
        bar.close()
        n_workers = max(n_workers, len(client.nthreads()))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    results, cpu = assemble(cfg, parts)
    return Study(cfg, draws, results, cpu, time.perf_counter() - t0, n_workers)
