"""The closed-loop figures: `attctl sitl` + `attctl run` as child processes (attctl.procs) on
loopback, lockstep as fast as possible and the daemon's own real-time loop."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import math
import os
import signal
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from attctl import procs

STOP_MARK = "stopped: rotors commanded to zero; "


def server_available() -> bool:
    """True when the SITL server (sitl/server.py) is importable."""
    return importlib.util.find_spec("sitl.server") is not None


def _num(v: Any) -> float | None:
    """A finite float, else None (the JSON never carries NaN)."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _cpu_s(pid: int) -> float | None:
    """utime + stime of a process (s) from /proc/<pid>/stat, None if unreadable."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def steal_s() -> dict[str, float]:
    """Time the hypervisor took from each CPU (s, since boot; "cpu" = all CPUs, "cpu0", "cpu1"...: the 8th
    column of /proc/stat), {} where unreadable (not Linux). A virtual CPU stolen for longer than a control period
    makes that tick late whatever the loop does: the real-time figures report it beside the overruns."""
    out: dict[str, float] = {}
    try:
        with open("/proc/stat") as f:
            for line in f:
                if not line.startswith("cpu"):
                    break
                parts = line.split()
                if len(parts) > 8:
                    out[parts[0]] = int(parts[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError):
        return {}
    return out


def daemon_stats(err_text: str) -> dict | None:
    """The JSON of the daemon's final stats line (`stopped: rotors commanded to zero; {...}`), or None."""
    for line in reversed(err_text.splitlines()):
        if STOP_MARK in line:
            with contextlib.suppress(ValueError):
                return json.loads(line.split(STOP_MARK, 1)[1])
    return None


class LineCounter:
    """Lines of a growing file, reading only what was appended since the last call (re-reading a 30 MB
    state record every 50 ms would take a core from the very processes being measured)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0
        self.lines = 0

    def __call__(self) -> int:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                chunk = f.read()
        except OSError:
            return self.lines
        self.offset += len(chunk)
        self.lines += chunk.count(b"\n")
        return self.lines


class ClosedLoop:
    """One SITL + daemon pair in a temporary directory; always stopped (SIGTERM, then SIGKILL).

    The SITL binds an OS-chosen port and reports it; the daemon sends to it, and its GCS and offboard
    links send to sockets held here for the run."""

    def __init__(self, workdir: Path, sitl_set: list[str], daemon_set: list[str], duration: float,
                 others_cpus: set[int] | None = None) -> None:
        self.dir = workdir
        self.csv = workdir / "state.csv"
        self.sitl_set, self.daemon_set = sitl_set, daemon_set
        self.duration = duration
        #: CPUs for the SITL and this process (the daemon's dedicated core kept free of them); None: anywhere
        self.others_cpus = others_cpus

    def _daemon_argv(self, sim_port: int, gcs_port: int, off_port: int) -> list[str]:
        return procs.python_argv("attctl", "run", *procs.set_args([
            f"links.sim=udpout:127.0.0.1:{sim_port}", "links.gcs_local_port=0", "links.offboard_local_port=0",
            f"links.gcs=udpout:127.0.0.1:{gcs_port}", f"links.offboard=udpout:127.0.0.1:{off_port}",
            "telemetry.enabled=false", "safety.auto_arm=true", "mode=TRAJECTORY",
            f"record.state_file={self.csv}", *self.daemon_set]), "--duration", f"{self.duration:g}")

    def run(self, sample: Callable[[procs.Child, float], None] | None = None) -> tuple[str, str]:
        """Start both, call sample(daemon, wall since start) every 50 ms, return (daemon log, sitl log)."""
        with procs.ChildGroup(self.dir, grace=5.0, sig=signal.SIGTERM) as group:
            sitl = group.start("sitl", procs.python_argv("attctl", "sitl", *procs.set_args(
                ["sim.port=0", "sim.status_period=0", *self.sitl_set])))
            try:
                port = sitl.wait_ready()["port"]
            except procs.ChildError as exc:
                raise RuntimeError(f"SITL did not start: {exc}") from None
            mine = os.sched_getaffinity(0)
            if self.others_cpus and sitl.pid is not None:
                os.sched_setaffinity(sitl.pid, self.others_cpus)
                os.sched_setaffinity(0, self.others_cpus)
            gcs, off = group.udp_socket(), group.udp_socket()
            daemon = group.start("daemon", self._daemon_argv(port, procs.port_of(gcs), procs.port_of(off)))
            t0 = time.monotonic()
            limit = self.duration + 30.0
            try:
                while daemon.alive() and time.monotonic() - t0 < limit:
                    if sample is not None:
                        sample(daemon, time.monotonic() - t0)
                    time.sleep(0.05)
            finally:
                os.sched_setaffinity(0, mine)
            if daemon.alive():
                raise RuntimeError(f"daemon did not stop by itself within {limit:g} s")
        return daemon.text(), sitl.text()


def dedicated_cpu() -> tuple[list[str], set[int] | None]:
    """The daemon on a core of its own, as a companion computer would reserve one: (its --set for the last CPU,
    the CPUs for the SITL and the bench); ([], None) on a single-CPU machine."""
    last_cpu = (os.cpu_count() or 1) - 1
    if last_cpu <= 0:
        return [], None
    return [f"controller.cpu_affinity=[{last_cpu}]"], set(range(last_cpu)) & os.sched_getaffinity(0) or None


def lockstep_figures(runs: int, duration: float, pinned: bool = False, kernel: str = "python",
                     both_set: Sequence[str] = ()) -> dict[str, float]:
    """Lockstep at sim.speed=max, 1 kHz: state-record rows per wall second (median over runs). `pinned`: the
    daemon on a CPU of its own (`dedicated_cpu`); `kernel`: its controller.kernel; `both_set`: overrides for
    the daemon and the SITL alike (e.g. airframe.preset)."""
    rates = []
    pin, others = dedicated_cpu() if pinned else ([], None)
    daemon_set = ["controller.rate_hz=1000", f"controller.kernel={kernel}", *pin, *both_set]
    for _ in range(runs):
        with tempfile.TemporaryDirectory(prefix="attctl-bench-") as tmp:
            loop = ClosedLoop(Path(tmp), ["sim.speed=max", *both_set], daemon_set, duration, others)
            marks: list[tuple[float, int]] = []
            rows = LineCounter(loop.csv)

            def sample(_proc: procs.Child, _t: float, rows: LineCounter = rows, marks: list = marks) -> None:
                marks.append((time.monotonic(), rows()))

            err, serr = loop.run(sample)
            stats = daemon_stats(err)
            if stats is None or stats.get("ticks", 0) <= 0:
                raise RuntimeError("lockstep run produced no ticks: " + (err + serr)[-600:])
            # Rate over the part of the run where rows were being written (skips start-up and the end).
            live = [(t, n) for t, n in marks if n > 1]
            if len(live) < 2 or live[-1][1] <= live[0][1]:
                raise RuntimeError("lockstep run: the state record did not grow")
            (t_a, n_a), (t_b, n_b) = live[0], live[-1]
            rates.append((n_b - n_a) / (t_b - t_a))
    tps = float(np.median(rates))
    return {"ticks_per_s": tps, "realtime_factor_1khz": tps / 1000.0}


def realtime_figures(rate_hz: int, duration: float, daemon_set: tuple[str, ...] = (),
                     others_cpus: set[int] | None = None) -> dict[str, Any]:
    """The daemon's fixed-rate loop at rate_hz against the real-time SITL (extra daemon --set in `daemon_set`;
    the SITL and the bench on `others_cpus` when given)."""
    with tempfile.TemporaryDirectory(prefix="attctl-bench-") as tmp:
        loop = ClosedLoop(Path(tmp), ["sim.mode=realtime"],
                          ["controller.lockstep=false", f"controller.rate_hz={rate_hz}", *daemon_set], duration,
                          others_cpus)
        cpu: list[tuple[float, float]] = []
        rows = LineCounter(loop.csv)

        def sample(proc: procs.Child, t: float) -> None:
            c = _cpu_s(proc.pid)
            if c is not None and rows() > 1:
                cpu.append((time.monotonic(), c))

        steal0 = steal_s()
        err, serr = loop.run(sample)
        steal1 = steal_s()
        stats = daemon_stats(err)
        if stats is None:
            raise RuntimeError(f"real-time {rate_hz} Hz: no final stats line from the daemon: " + err[-600:])
        cpu_pct = None
        if len(cpu) >= 2 and cpu[-1][0] > cpu[0][0]:
            cpu_pct = 100.0 * (cpu[-1][1] - cpu[0][1]) / (cpu[-1][0] - cpu[0][0])
        lat = stats.get("lateness_us") or {}
        ticks = int(stats.get("ticks", 0))
        if ticks <= 0:
            raise RuntimeError(f"real-time {rate_hz} Hz: the daemon did not tick: " + (err + serr)[-600:])
        comp = stats.get("compute_us") or {}
        return {
            "lateness_us": {"median": _num(lat.get("p50")), "p99": _num(lat.get("p99")), "max": _num(lat.get("max"))},
            "overruns_per_min": 60.0 * float(stats.get("overruns", 0)) / duration,
            "cpu_percent": cpu_pct,
            "ticks": ticks,
            "compute_us": {"median": comp.get("p50"), "p99": comp.get("p99"), "max": comp.get("max")},
            "counters": stats.get("counters", {}),
            # hypervisor steal during the run per CPU, ms (jiffy resolution: 10 ms here)
            "steal_ms": {c: round(1000.0 * (v - steal0[c]), 1) for c, v in steal1.items() if c in steal0},
        }


def timing_figures(duration: float) -> dict[str, Any]:
    """1 kHz real time in each `controller.timing` mode; `spin` on a dedicated core: the daemon pinned to the
    last CPU, the SITL and the bench process kept on the others (as a companion computer would reserve one)."""
    from attctl.config.sections import TIMING_MODES

    out: dict[str, Any] = {}
    for mode in TIMING_MODES:
        pin, others = dedicated_cpu() if mode == "spin" else ([], None)
        extra = [f"controller.timing={mode}", *pin]
        fig = realtime_figures(1000, duration, tuple(extra), others)
        fig.pop("counters", None)
        fig["settings"] = extra + ([f"SITL and bench on CPUs {sorted(others)}"] if others else [])
        out[mode] = fig
    return out


def demo_figure(duration: float) -> dict[str, Any]:
    """`attctl demo --duration D --no-plots` as a user runs it: the flight's sim/wall factor (its own
    summary line) and the whole command's wall time."""
    import re
    import subprocess

    with tempfile.TemporaryDirectory(prefix="attctl-bench-demo-") as tmp:
        t0 = time.monotonic()
        proc = subprocess.run(procs.python_argv("attctl", "demo", "--duration", f"{duration:g}", "--no-plots",
                                                "--out", str(Path(tmp) / "out")),
                              capture_output=True, text=True, timeout=duration * 5 + 120, check=False)
        wall = time.monotonic() - t0
    text = proc.stdout + proc.stderr
    m = re.search(r"sim/wall ([0-9.]+)", text)
    if proc.returncode != 0 or m is None:
        raise RuntimeError(f"attctl demo exited {proc.returncode}: " + text[-600:])
    return {"duration_s": duration, "flight_realtime_factor": float(m.group(1)), "command_wall_s": wall}
