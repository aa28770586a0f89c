"""`attctl montecarlo --scheduler` on a real Dask cluster: `dask scheduler` + two `dask worker` processes
on 127.0.0.1 (port 0, the address read from the scheduler file), results identical to the local pool,
a worker killed mid-study, a dead scheduler address.

Every wait is on an event (the scheduler file, the workers registering, a task running on the worker
to kill, the study finishing) with a deadline; nothing sleeps for a fixed time.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from attctl.config.schema import build  # noqa: E402
from sitl import montecarlo as mc  # noqa: E402
from sitl.montecarlo import dask_engine  # noqa: E402
from sitl.montecarlo.config import MonteCarloConfig  # noqa: E402

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
DASK = str(Path(sys.executable).with_name("dask"))
DEADLINE_S = 90.0


def _wait_for(pred, what: str, timeout: float = DEADLINE_S, poll: float = 0.05):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(poll)  # polling an event with a deadline, not a fixed wait
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


class Cluster:
    """A `dask scheduler` and named `dask worker` subprocesses (no nanny: a killed worker stays dead)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen] = {}
        sched_file = tmp / "scheduler.json"
        self._start("scheduler", [DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                  "--scheduler-file", str(sched_file)])
        self.address = _wait_for(lambda: _address(sched_file), "the scheduler file")
        for name in ("w1", "w2"):
            self._start(name, [DASK, "worker", self.address, "--name", name, "--nthreads", "1", "--no-nanny",
                               "--no-dashboard", "--host", "127.0.0.1"])
        self.client = distributed.Client(self.address, timeout=30)
        self.client.wait_for_workers(2, timeout=DEADLINE_S)

    def _start(self, name: str, cmd: list[str]) -> None:
        log = open(self.tmp / f"{name}.log", "wb")  # noqa: SIM115 (closed with the process)
        self.procs[name] = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                            start_new_session=True)
        self.procs[name].log = log  # type: ignore[attr-defined]

    def worker_address(self, name: str) -> str:
        for addr, info in self.client.scheduler_info()["workers"].items():
            if info.get("name") == name:
                return addr
        raise KeyError(name)

    def close(self) -> None:
        self.client.close()
        for name in ("w1", "w2", "scheduler"):
            p = self.procs.get(name)
            if p is None:
                continue
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(timeout=10)
            p.log.close()  # type: ignore[attr-defined]


def _address(path: Path) -> str | None:
    try:
        return json.loads(path.read_text())["address"]
    except (OSError, ValueError, KeyError):
        return None


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[Cluster]:
    c = Cluster(tmp_path)
    try:
        yield c
    finally:
        c.close()


def study_config(runs: int, batch: int, duration: float, laws: list[str]) -> MonteCarloConfig:
    return build(MonteCarloConfig, {"runs": runs, "batch_size": batch, "duration": duration, "laws": laws,
                                    "spec": {"settle_within": duration / 2}})


def assert_same_results(a: mc.Study, b: mc.Study) -> None:
    assert a.results.keys() == b.results.keys()
    for law in a.results:
        assert a.results[law].keys() == b.results[law].keys()
        for name, v in a.results[law].items():
            assert np.array_equal(v, b.results[law][name], equal_nan=True), (law, name)


def test_dask_cluster_gives_the_local_pool_results(cluster: Cluster, tmp_path: Path) -> None:
    cfg = study_config(runs=36, batch=10, duration=0.6, laws=["nftbsc", "snftbsc"])
    local = mc.run_study(cfg, workers=2)
    on_dask = dask_engine.run_study_dask(cfg, cluster.address)
    assert on_dask.workers == 2
    assert_same_results(local, on_dask)
    # and through the command line, exit 0 and the same results.npz
    out = tmp_path / "out"
    rc = mc.main(["--scheduler", cluster.address, "--runs", "36", "--batch-size", "10", "--duration", "0.6",
                  "--laws", "nftbsc,snftbsc", "--set", "spec.settle_within=0.3", "--no-plots", "--progress", "off",
                  "--out", str(out)])
    assert rc == 0
    with np.load(out / "results.npz") as npz:
        for law in cfg.laws:
            assert np.array_equal(npz[f"{law}_iae"], local.results[law]["iae"])
            assert np.array_equal(npz[f"{law}_success"], local.results[law]["success"])


def test_a_worker_killed_mid_study_still_gives_the_identical_result(cluster: Cluster) -> None:
    cfg = study_config(runs=96, batch=12, duration=1.0, laws=["nftbsc"])  # 8 tasks of ~1 s each
    victim = cluster.worker_address("w1")
    box: dict = {}

    def run() -> None:
        try:
            box["study"] = dask_engine.run_study_dask(cfg, cluster.address)
        except BaseException as exc:  # reported by the assertions below
            box["error"] = exc

    th = threading.Thread(target=run, daemon=True)
    th.start()
    # the event: a task of this study is running on w1 → kill w1 (SIGKILL: no goodbye to the scheduler)
    _wait_for(lambda: any(str(k).startswith("attctl-montecarlo-")
                          for k in cluster.client.processing().get(victim, ())), "a task running on w1")
    os.killpg(cluster.procs["w1"].pid, signal.SIGKILL)
    cluster.procs["w1"].wait(timeout=10)
    assert th.is_alive(), "the study finished before the worker was killed"
    th.join(timeout=DEADLINE_S)
    assert not th.is_alive(), "the study did not finish after a worker was lost"
    assert "error" not in box, box.get("error")
    assert_same_results(mc.run_study(cfg, workers=1), box["study"])
    _wait_for(lambda: victim not in cluster.client.scheduler_info()["workers"], "the scheduler to drop w1")


def test_dead_scheduler_address_exits_1_with_a_clear_message(monkeypatch, capsys, tmp_path: Path) -> None:
    with socket.socket() as s:  # a port nothing listens on once closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setattr(dask_engine, "CONNECT_TIMEOUT_S", 2.0)
    rc = mc.main(["--scheduler", f"tcp://127.0.0.1:{port}", "--runs", "4", "--duration", "0.5",
                  "--set", "spec.settle_within=0.25", "--no-plots", "--out", str(tmp_path / "out")])
    assert rc == 1
    err = capsys.readouterr().err
    assert f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port}" in err


def test_malformed_scheduler_address_is_a_usage_error(capsys, tmp_path: Path) -> None:
    rc = mc.main(["--scheduler", "127.0.0.1:8786", "--runs", "4", "--out", str(tmp_path / "out")])
    assert rc == 2
    assert "--scheduler" in capsys.readouterr().err
