"""`attctl bench [--json FILE] [--quick]`: performance figures, measured the same way every time.

Figures (µs unless said; each `{median, p99, max}` over repeated runs unless said):
- law_step_us      one control-law step per law, the scalar form (attctl.core.laws.ScalarBacksteppingLaw);
- allocation_us    one eq. (4) allocation with desaturation (ScalarMixer);
- tick_us          the tick's compute: reference filter + law + allocation + HIL_ACTUATOR_CONTROLS encoding
                   (attctl.mavlink_io.MavCodec.encode), on the fast path;
- baseline         the same three on the vectorised numpy core called once per tick (BacksteppingLaw.step,
                   Mixer.allocate, SetpointFilter.update: the straightforward numpy-per-call implementation,
                   what the daemon's tick calls unless it is wired to the fast path), their ratios
                   (vectorised / scalar), and Daemon.tick itself as it stands;
- telemetry_us_per_tick   Telemetry.publish_state per call (state_hz = 0: every call enqueues), a number;
- offline_runs_per_s      paper runs (one law, 10 s at 1 ms, sitl.experiments.simulate_paper) per second,
                          timed on shorter runs (cost is linear in the number of steps), a number;
- montecarlo_runs_per_s   sitl.montecarlo.run_study on one worker (NFTBSC, default draws), as runs of the
                          study's 10 s horizon per second; null when sitl.montecarlo is not there;
- lockstep         daemon + SITL over UDP on loopback, lockstep at sim.speed=max, 1 kHz control:
                   ticks per wall second and × real time (state-record rows per wall second / 1000);
- realtime         the daemon's own fixed-rate loop at 250 / 500 / 1000 Hz against the SITL in real-time
                   mode: lateness p50/p99/max (the daemon's final stats line; its window is its last 4096
                   ticks), overruns per minute, CPU percent of the daemon (/proc/<pid>/stat utime+stime).

The closed-loop parts start `python -m attctl sitl` and `python -m attctl run` as subprocesses on free
loopback ports and always stop them (SIGTERM, then SIGKILL) before returning. `--quick` keeps the whole
run under about a minute. Exit code 0 when every figure was measured, 1 when one could not be (it is then
null in the JSON and the reason is printed and listed under meta.errors).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import json
import math
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

LAWS = ("cbsc", "sftbsc", "nftbsc")
RATES = (250, 500, 1000)
STOP_MARK = "stopped: rotors commanded to zero; "

# Repetitions: (samples per micro figure, offline repeats, offline run length s, lockstep runs, lockstep s,
# real-time s per rate, telemetry samples)
PROFILES = {
    "quick": {"micro": 3000, "offline_reps": 3, "offline_s": 0.5, "lockstep_runs": 1, "lockstep_s": 5.0,
              "realtime_s": 5.0, "telemetry": 2000, "daemon_ticks": 1500, "mc_runs": 500, "mc_s": 3.0},
    "full": {"micro": 30000, "offline_reps": 5, "offline_s": 2.0, "lockstep_runs": 3, "lockstep_s": 10.0,
             "realtime_s": 20.0, "telemetry": 20000, "daemon_ticks": 10000, "mc_runs": 2500,
             "mc_s": 10.0},
}


# ------------------------------------------------------------------------------------------ stats


def spread(samples: Sequence[float] | np.ndarray) -> dict[str, float] | None:
    """{"median", "p99", "max"} of the samples (None when there are none or any is not finite)."""
    x = np.asarray(samples, dtype=float)
    if x.size == 0 or not np.isfinite(x).all():
        return None
    return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def _time_calls(fn: Callable[[int], Any], n: int, warmup: int = 200) -> np.ndarray:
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


def _timer_overhead_us(n: int = 2000) -> float:
    return float(np.median(_time_calls(lambda i: None, n)))


# -------------------------------------------------------------------------------- micro figures


def _states(n: int, seed: int = 1) -> list[tuple]:
    """n tracking situations (angles, rates, ref, ref rate, ref accel) as tuples of floats, typical of flight."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        ref = rng.uniform(-1.0, 1.0, 3)
        ang = ref + rng.normal(0.0, 0.2, 3)
        out.append((tuple(ang.tolist()), tuple(rng.normal(0.0, 1.0, 3).tolist()), tuple(ref.tolist()),
                    tuple(rng.normal(0.0, 0.5, 3).tolist()), tuple(rng.normal(0.0, 2.0, 3).tolist())))
    return out


def micro_figures(samples: int) -> dict[str, Any]:
    """Law step, allocation and tick compute, scalar fast path and vectorised core."""
    from attctl.core.allocation import Mixer, ScalarMixer
    from attctl.core.laws import AttitudeState, BacksteppingLaw, LawParams, Reference, ScalarBacksteppingLaw
    from attctl.core.model import Airframe
    from attctl.core.reference import FilterParams, ScalarFilter, SetpointFilter
    from attctl.mavlink_io import MavCodec

    af, lp, fp = Airframe(), LawParams(), FilterParams()
    states = _states(256)
    m = len(states)
    arr = [tuple(np.array(v) for v in s) for s in states]
    refs = [Reference(a[2], a[3], a[4]) for a in arr]
    sstates = [(AttitudeState(s[0], s[1]), Reference(s[2], s[3], s[4])) for s in states]
    astates = [AttitudeState(a[0], a[1]) for a in arr]
    fast_law, vec_law, vec_step = {}, {}, {}
    law_fast, law_vec = {}, {}
    for name in LAWS:
        sl = ScalarBacksteppingLaw(name, lp, af)
        vl = BacksteppingLaw(name, lp, af)
        fast_law[name], vec_law[name] = sl, vl

        def f_fast(i: int, sl=sl) -> None:
            st, ref = sstates[i % m]
            sl.step(0.0, st, ref)

        def f_vec(i: int, vl=vl) -> None:
            vl.step(0.0, astates[i % m], refs[i % m])

        law_fast[name] = _time_calls(f_fast, samples)
        law_vec[name] = _time_calls(f_vec, samples)
        vec_step[name] = vl

    hover = af.hover_thrust
    mixer = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, af.rotor_speed_min, af.rotor_speed_max)
    smixer = ScalarMixer.from_airframe(af)
    # Demands: the torques the NFTBSC law asks for in these situations (some saturate).
    torques = [fast_law["nftbsc"].step(0.0, *s)[0] for s in sstates]
    torques_arr = [np.array(t) for t in torques]
    alloc_fast = _time_calls(lambda i: smixer.allocate(hover, torques[i % m]), samples)
    alloc_vec = _time_calls(lambda i: mixer.allocate(hover, torques_arr[i % m]), samples)

    # The tick's compute (HOLD-like: filter → law → allocation → normalised controls → encode).
    codec_f, codec_v = MavCodec(1, 1), MavCodec(1, 1)
    w_max = af.rotor_speed_max
    sfilt, vfilt = ScalarFilter(fp), SetpointFilter(fp)
    target_f, target_v = (0.1, -0.1, 0.3), np.array([0.1, -0.1, 0.3])
    zeros12 = [0.0] * 12
    sl, vl = fast_law["nftbsc"], vec_law["nftbsc"]

    def tick_fast(i: int) -> bytes:
        ref = sfilt.update(1e-3, target_f)
        u, _, _ = sl.step(0.0, sstates[i % m][0], ref)
        w, _, _, _ = smixer.allocate(hover, u)
        ctl = [w[0] / w_max, w[1] / w_max, w[2] / w_max, w[3] / w_max] + zeros12
        return codec_f.encode("hil_actuator_controls", i * 1000, ctl, 128, 1)

    def tick_vec(i: int) -> bytes:
        ref = vfilt.update(1e-3, target_v)
        out = vl.step(0.0, astates[i % m], ref)
        al = mixer.allocate(hover, out.torque)
        ctl = (al.rotor_speed / w_max).tolist() + zeros12
        return codec_v.encode("hil_actuator_controls", i * 1000, ctl, 128, 1)

    tick_f = _time_calls(tick_fast, samples)
    tick_v = _time_calls(tick_vec, samples)
    encode = _time_calls(lambda i: codec_f.encode("hil_actuator_controls", i, [0.5] * 4 + zeros12, 128, 1), samples)

    law_step = {n: spread(law_fast[n]) for n in LAWS}
    base_law = {n: spread(law_vec[n]) for n in LAWS}
    allocation, base_alloc = spread(alloc_fast), spread(alloc_vec)
    tick, base_tick = spread(tick_f), spread(tick_v)

    def ratio(v: dict | None, f: dict | None) -> float | None:
        return None if not v or not f or f["median"] <= 0 else v["median"] / f["median"]

    return {
        "law_step_us": law_step,
        "allocation_us": allocation,
        "tick_us": tick,
        "encode_us": spread(encode),
        "baseline": {
            "what": "vectorised numpy core called once per tick (BacksteppingLaw.step, Mixer.allocate, "
                    "SetpointFilter.update); ratio = baseline median / fast-path median",
            "law_step_us": base_law,
            "allocation_us": base_alloc,
            "tick_us": base_tick,
            "ratio": {**{f"law_{n}": ratio(base_law[n], law_step[n]) for n in LAWS},
                      "allocation": ratio(base_alloc, allocation), "tick": ratio(base_tick, tick)},
        },
    }


def daemon_tick_figure(ticks: int) -> dict[str, float] | None:
    """Daemon.tick as it stands (HOLD, armed, no telemetry, sim link to a free loopback port), µs per tick."""
    from attctl.config import AttctlConfig, load_config
    from attctl.service import Daemon
    from attctl.sim_link import VehicleState

    port = free_udp_port()
    cfg = load_config(AttctlConfig, None, [
        "telemetry.enabled=false", "links.gcs_local_port=0", "links.offboard_local_port=0",
        f"links.sim=udpout:127.0.0.1:{port}", f"links.gcs=udpout:127.0.0.1:{free_udp_port()}",
        f"links.offboard=udpout:127.0.0.1:{free_udp_port()}", "mode=HOLD"])
    with open(os.devnull, "w") as null, contextlib.redirect_stderr(null), contextlib.redirect_stdout(null):
        d = Daemon(cfg)
        try:
            d.open()
            # as the daemon builds it from a state message: tuples of floats, the µs time stamp
            d.flight.state = VehicleState(0.0, (0.1, 0.2, 0.3), (0.1, 0.1, 0.1), time.monotonic(), 0)
            d.flight.commander.armed = True

            def one(k: int) -> None:
                now = time.monotonic()
                st = d.flight.state
                st.t, st.t_us, st.received = k * 1e-3, k * 1000, now
                d.flight.tick(now, k * 1e-3, k * 1000)

            us = _time_calls(one, ticks)
        finally:
            with contextlib.suppress(Exception):
                d.shutdown()
    return spread(us)


# ------------------------------------------------------------------------------------ throughput


def offline_runs_per_s(reps: int, run_s: float) -> float:
    """Paper runs per second: (run_s / 10 s) per wall second of simulate_paper (NFTBSC, 1 ms), median of reps."""
    from attctl.core.laws import LawParams
    from attctl.core.model import Airframe
    from sitl.experiments import simulate_paper

    af, lp = Airframe(), LawParams()
    simulate_paper("nftbsc", lp, af, 1e-3, 0.05)  # warm up
    rates = []
    for _ in range(reps):
        t0 = time.perf_counter()
        simulate_paper("nftbsc", lp, af, 1e-3, run_s)
        rates.append((run_s / 10.0) / (time.perf_counter() - t0))
    return float(np.median(rates))


def montecarlo_runs_per_s(runs: int, duration: float) -> tuple[float | None, str]:
    """sitl.montecarlo.run_study on one worker: NFTBSC, `runs` runs of `duration` s with the default draws.

    Returned as runs per second of the study's default 10 s horizon (cost is linear in the horizon), or
    None with the reason when sitl.montecarlo is not there or has no `run_study`."""
    try:
        mc = importlib.import_module("sitl.montecarlo")
        from attctl.config import build
        from sitl.mc_config import MonteCarloConfig
    except ImportError as exc:
        return None, f"sitl.montecarlo not available ({exc})"
    run_study = getattr(mc, "run_study", None)
    if not callable(run_study):
        return None, "sitl.montecarlo has no run_study(cfg, workers)"
    cfg = build(MonteCarloConfig, {"runs": runs, "duration": duration, "batch_size": runs, "laws": ["nftbsc"],
                                   "spec": {"settle_within": min(3.0, duration)}})
    t0 = time.perf_counter()
    run_study(cfg, 1)
    wall = time.perf_counter() - t0
    return runs * (duration / 10.0) / wall, (f"run_study: {runs} NFTBSC runs x {duration:g} s, default draws, "
                                             f"1 worker, {wall:.1f} s wall; as 10-s runs per second")


def telemetry_us_per_tick(samples: int) -> tuple[float | None, dict[str, Any]]:
    """Median µs of Telemetry.publish_state per call on a free loopback port (every call published)."""
    try:
        from attctl.telemetry import Telemetry, TelemetrySettings
    except ImportError as exc:
        return None, {"error": f"attctl.telemetry not available ({exc})"}
    port = free_tcp_port()
    msgs: list[str] = []
    tm = Telemetry(TelemetrySettings(listen=(f"tcp/127.0.0.1:{port}",), key_prefix="attctl/bench", state_hz=0.0),
                   log=msgs.append).open()
    try:
        if not tm.active:
            return None, {"error": "telemetry did not start: " + "; ".join(msgs)}
        v3 = [0.1, 0.2, 0.3]
        n_total = samples + 200
        dicts = [{"t": i * 1e-3, "seq": i, "law": "nftbsc", "armed": True, "mode": "HOLD", "attitude": v3,
                  "rates": v3, "ref": v3, "ref_rate": v3, "z1": v3, "z2": v3, "torque": v3, "torque_applied": v3,
                  "thrust": 5.1, "rotor_speed": [200.0] * 4, "saturated": False} for i in range(n_total)]
        # Bursts well inside the publisher's queue, each drained before the next, so that every call takes the
        # publishing path (a full queue would make publish_state a cheap drop and flatter the figure).
        burst = 100
        clock = time.perf_counter_ns
        us = np.empty(n_total)
        c0 = time.process_time()
        w0 = time.perf_counter()
        for start in range(0, n_total, burst):
            for i in range(start, min(start + burst, n_total)):
                t0 = clock()
                tm.publish_state(i * 1e-3, dicts[i])
                us[i] = clock() - t0
            deadline = time.monotonic() + 5.0
            while tm.stats().get("queued", 0) and time.monotonic() < deadline:
                time.sleep(0.0005)
        cpu = time.process_time() - c0
        st = tm.stats()
        published = st.get("published") or 0
        us = us[200:] / 1000.0  # the first calls warm up
        return float(np.median(us)), {
            "publish_state_us": spread(us), "wall_s": time.perf_counter() - w0,
            # process CPU (caller + publisher thread: JSON encoding, zenoh put) per published sample
            "cpu_us_per_sample": cpu / max(published, 1) * 1e6,
            "published": published, "dropped": st.get("dropped")}
    finally:
        tm.close()


# ------------------------------------------------------------------------------------ closed loop


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def server_available() -> bool:
    """True when the SITL server (sitl/server.py) is importable."""
    return importlib.util.find_spec("sitl.server") is not None


def _stop(proc: subprocess.Popen | None, timeout: float = 5.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5.0)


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


def _wait_for(path: Path, text: str, proc: subprocess.Popen, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError):
            if text in path.read_text(errors="replace"):
                return True
        if proc.poll() is not None:
            return False
        time.sleep(0.05)
    return False


def _daemon_stats(err_text: str) -> dict | None:
    for line in reversed(err_text.splitlines()):
        if STOP_MARK in line:
            with contextlib.suppress(ValueError):
                return json.loads(line.split(STOP_MARK, 1)[1])
    return None


def _count_lines(path: Path) -> int:
    try:
        with open(path, "rb") as f:
            return f.read().count(b"\n")
    except OSError:
        return 0


class ClosedLoop:
    """One SITL + daemon pair on free loopback ports, in a temporary directory; always cleaned up."""

    def __init__(self, workdir: Path, sitl_set: list[str], daemon_set: list[str], duration: float) -> None:
        self.dir = workdir
        self.csv = workdir / "state.csv"
        self.sitl_set, self.daemon_set = sitl_set, daemon_set
        self.duration = duration

    def _commands(self, port: int) -> tuple[list[str], list[str]]:
        sitl_cmd = [sys.executable, "-m", "attctl", "sitl", "--set", f"sim.port={port}",
                    "--set", "sim.status_period=0", *sum((["--set", s] for s in self.sitl_set), [])]
        daemon_cmd = [
            sys.executable, "-m", "attctl", "run", "--set", f"links.sim=udpout:127.0.0.1:{port}",
            "--set", "links.gcs_local_port=0", "--set", "links.offboard_local_port=0",
            "--set", f"links.gcs=udpout:127.0.0.1:{free_udp_port()}",
            "--set", f"links.offboard=udpout:127.0.0.1:{free_udp_port()}",
            "--set", "telemetry.enabled=false", "--set", "safety.auto_arm=true", "--set", "mode=TRAJECTORY",
            "--set", f"record.state_file={self.csv}", *sum((["--set", s] for s in self.daemon_set), []),
            "--duration", f"{self.duration:g}"]
        return sitl_cmd, daemon_cmd

    def run(self, sample: Callable[[subprocess.Popen, float], None] | None = None) -> tuple[str, str]:
        """Start both, call sample(daemon, wall since start) every 50 ms, return (daemon stderr, sitl stderr)."""
        s_err, d_err = self.dir / "sitl.err", self.dir / "daemon.err"
        sitl = daemon = None
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        try:
            for attempt in range(2):  # a free port can be taken between probing and binding: one retry
                sitl_cmd, daemon_cmd = self._commands(free_udp_port())
                with open(s_err, "w") as se:
                    sitl = subprocess.Popen(sitl_cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                            stderr=se, env=env, start_new_session=True)
                if _wait_for(s_err, "listening", sitl, 20.0):
                    break
                _stop(sitl)
                if attempt:
                    raise RuntimeError("SITL did not start: " + s_err.read_text(errors="replace")[-400:])
            with open(d_err, "w") as de:
                daemon = subprocess.Popen(daemon_cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                          stderr=de, env=env, start_new_session=True)
                t0 = time.monotonic()
                limit = self.duration + 30.0
                while daemon.poll() is None and time.monotonic() - t0 < limit:
                    if sample is not None:
                        sample(daemon, time.monotonic() - t0)
                    time.sleep(0.05)
                if daemon.poll() is None:
                    raise RuntimeError(f"daemon did not stop by itself within {limit:g} s")
        finally:
            _stop(daemon)
            _stop(sitl)
        return d_err.read_text(errors="replace"), s_err.read_text(errors="replace")


def lockstep_figures(runs: int, duration: float) -> dict[str, float]:
    """Lockstep at sim.speed=max, 1 kHz: state-record rows per wall second (median over runs)."""
    rates = []
    for _ in range(runs):
        with tempfile.TemporaryDirectory(prefix="attctl-bench-") as tmp:
            loop = ClosedLoop(Path(tmp), ["sim.speed=max"], ["controller.rate_hz=1000"], duration)
            marks: list[tuple[float, int]] = []

            def sample(_proc: subprocess.Popen, _t: float, loop: ClosedLoop = loop,
                       marks: list = marks) -> None:
                marks.append((time.monotonic(), _count_lines(loop.csv)))

            err, serr = loop.run(sample)
            stats = _daemon_stats(err)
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


def realtime_figures(rate_hz: int, duration: float) -> dict[str, Any]:
    """The daemon's fixed-rate loop at rate_hz against the real-time SITL."""
    with tempfile.TemporaryDirectory(prefix="attctl-bench-") as tmp:
        loop = ClosedLoop(Path(tmp), ["sim.mode=realtime"],
                          ["controller.lockstep=false", f"controller.rate_hz={rate_hz}"], duration)
        cpu: list[tuple[float, float]] = []

        def sample(proc: subprocess.Popen, t: float) -> None:
            c = _cpu_s(proc.pid)
            if c is not None and _count_lines(loop.csv) > 1:
                cpu.append((time.monotonic(), c))

        err, serr = loop.run(sample)
        stats = _daemon_stats(err)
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
        }


# ----------------------------------------------------------------------------------------- report


def _f(d: dict | None, key: str = "median", fmt: str = "{:.1f}") -> str:
    if not d or d.get(key) is None:
        return "—"
    return fmt.format(d[key])


def _row3(d: dict | None, fmt: str = "{:.2f}") -> str:
    return f"{_f(d, 'median', fmt):>9} {_f(d, 'p99', fmt):>9} {_f(d, 'max', fmt):>9}"


def render_table(doc: dict) -> str:
    """The figures as a readable text table."""
    b = doc.get("baseline") or {}
    meta = doc.get("meta", {})
    out = [f"attctl bench ({'quick' if meta.get('quick') else 'full'}) — {meta.get('cpus')} CPUs, "
           f"Python {meta.get('python')}, numpy {meta.get('numpy')}, load {meta.get('loadavg')}",
           "",
           f"{'per call (µs)':34} {'median':>9} {'p99':>9} {'max':>9} | {'numpy median':>12} {'ratio':>6}"]

    def line(label: str, fast: dict | None, base: dict | None, ratio: float | None) -> None:
        r = "—" if ratio is None else f"{ratio:.1f}×"
        out.append(f"{label:34} {_row3(fast)} | {_f(base, 'median', '{:.2f}'):>12} {r:>6}")

    ratio = b.get("ratio", {})
    for law in LAWS:
        line(f"law step {law.upper()} (scalar)", (doc.get("law_step_us") or {}).get(law),
             (b.get("law_step_us") or {}).get(law), ratio.get(f"law_{law}"))
    line("allocation eq. 4 (scalar)", doc.get("allocation_us"), b.get("allocation_us"), ratio.get("allocation"))
    line("tick: filter+law+alloc+encode", doc.get("tick_us"), b.get("tick_us"), ratio.get("tick"))
    line("  of which encode", meta.get("encode_us"), None, None)
    line("Daemon.tick as wired now", b.get("daemon_tick_us"), None, None)
    tel = doc.get("telemetry_us_per_tick")
    tmeta = meta.get("telemetry", {})
    out.append(f"{'telemetry publish_state (caller)':34} {_row3(tmeta.get('publish_state_us'))} | "
               f"CPU incl. publisher thread {tmeta.get('cpu_us_per_sample', float('nan')):.1f} µs/sample"
               if tel is not None else f"{'telemetry publish_state':34} {'—':>9}")
    out.append("")
    off = doc.get("offline_runs_per_s")
    mc = doc.get("montecarlo_runs_per_s")
    out.append(f"offline paper runs/s (1 law, 10 s @ 1 ms): {'—' if off is None else f'{off:.2f}'}")
    out.append(f"Monte Carlo runs/s: {'—' if mc is None else f'{mc:.2f}'}  ({meta.get('montecarlo', '')})")
    ls = doc.get("lockstep")
    if ls:
        out.append(f"lockstep daemon+SITL over UDP @ 1 kHz: {ls['ticks_per_s']:.0f} ticks/s = "
                   f"{ls['realtime_factor_1khz']:.2f}× real time")
    else:
        out.append("lockstep daemon+SITL over UDP @ 1 kHz: —")
    out.append("")
    out.append(f"{'real-time loop':16} {'late p50':>9} {'p99':>9} {'max µs':>9} {'overruns/min':>13} {'CPU %':>7} "
               f"{'compute p50/p99 µs':>19}")
    for hz in (str(r) for r in RATES):
        rt = (doc.get("realtime") or {}).get(hz)
        if not rt:
            out.append(f"{hz + ' Hz':16} {'—':>9}")
            continue
        cpu = rt.get("cpu_percent")
        comp = meta.get("realtime_compute_us", {}).get(hz) or {}
        cs = ("—" if comp.get("median") is None else f"{comp['median']:.0f}/{comp['p99']:.0f}")
        out.append(f"{hz + ' Hz':16} {_row3(rt['lateness_us'], '{:.0f}')} {rt['overruns_per_min']:>13.1f} "
                   f"{'—' if cpu is None else f'{cpu:.1f}':>7} {cs:>19}")
    for hz, counters in (meta.get("realtime_counters") or {}).items():
        if counters:
            out.append(f"  {hz} Hz daemon counters: " + ", ".join(f"{k}={v}" for k, v in counters.items())
                       + ("  (states refused: the vehicle left the valid range, figures are of a loop in failsafe)"
                          if counters.get("state_rejected") else ""))
    out.append(f"load average at start {meta.get('loadavg')}, at end {meta.get('loadavg_end', '—')}")
    if meta.get("errors"):
        out.append("")
        out += [f"not measured: {e}" for e in meta["errors"]]
    return "\n".join(out)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attctl bench", description="attctl performance figures.")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON to FILE")
    p.add_argument("--quick", action="store_true", help="fewer repetitions and shorter runs (under ~60 s)")
    return p


def run_bench(quick: bool, log: Callable[[str], None]) -> dict:
    """Measure everything; figures that cannot be measured are null and listed in meta.errors."""
    prof = PROFILES["quick" if quick else "full"]
    errors: list[str] = []
    meta: dict[str, Any] = {"quick": quick, "cpus": os.cpu_count(), "python": platform.python_version(),
                            "numpy": np.__version__, "platform": platform.platform(),
                            "loadavg": " ".join(f"{x:.2f}" for x in os.getloadavg()),
                            "timer_overhead_us": _timer_overhead_us()}

    def attempt(what: str, fn: Callable[[], Any]) -> Any:
        log(f"bench: {what} ...")
        t0 = time.perf_counter()
        try:
            return fn()
        except Exception as exc:  # report, keep measuring the rest
            errors.append(f"{what}: {type(exc).__name__}: {exc}")
            log(f"bench: {what} FAILED: {exc}")
            return None
        finally:
            log(f"bench: {what} done in {time.perf_counter() - t0:.1f} s")

    micro = attempt("law / allocation / tick micro-benchmarks", lambda: micro_figures(prof["micro"])) or {}
    baseline = micro.get("baseline") or {}
    meta["encode_us"] = micro.get("encode_us")
    baseline["daemon_tick_us"] = attempt("Daemon.tick", lambda: daemon_tick_figure(prof["daemon_ticks"]))
    tel = attempt("telemetry", lambda: telemetry_us_per_tick(prof["telemetry"]))
    tel_us, tel_meta = tel if tel is not None else (None, {})
    if tel_us is None and tel_meta.get("error"):
        errors.append(f"telemetry: {tel_meta['error']}")
    meta["telemetry"] = tel_meta
    offline = attempt("offline paper runs", lambda: offline_runs_per_s(prof["offline_reps"], prof["offline_s"]))
    mc, mc_note = attempt("Monte Carlo", lambda: montecarlo_runs_per_s(prof["mc_runs"], prof["mc_s"])) or (
        None, "failed (see errors)")
    meta["montecarlo"] = mc_note

    lockstep = None
    realtime: dict[str, Any] = {str(r): None for r in RATES}
    meta["realtime_compute_us"] = {}
    if server_available():
        lockstep = attempt("lockstep closed loop",
                           lambda: lockstep_figures(prof["lockstep_runs"], prof["lockstep_s"]))
        for hz in RATES:
            rt = attempt(f"real-time loop {hz} Hz", lambda hz=hz: realtime_figures(hz, prof["realtime_s"]))
            if rt is not None:
                meta["realtime_compute_us"][str(hz)] = rt.pop("compute_us")
                meta.setdefault("realtime_counters", {})[str(hz)] = rt.pop("counters")
                meta.setdefault("realtime_ticks", {})[str(hz)] = rt.pop("ticks")
            realtime[str(hz)] = rt
    else:
        errors.append("closed loop: sitl/server.py is not there (sitl.server not importable)")
    meta["errors"] = errors
    meta["profile"] = prof
    return {
        "law_step_us": micro.get("law_step_us") or {law: None for law in LAWS},
        "allocation_us": micro.get("allocation_us"),
        "tick_us": micro.get("tick_us"),
        "lockstep": lockstep,
        "realtime": realtime,
        "telemetry_us_per_tick": tel_us,
        "offline_runs_per_s": offline,
        "montecarlo_runs_per_s": mc,
        "baseline": baseline,
        "meta": meta,
    }


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.json:
        parent = Path(args.json).resolve().parent
        if not parent.is_dir():
            print(f"attctl bench: --json: directory {parent} does not exist", file=sys.stderr)
            return 2
    t0 = time.perf_counter()
    doc = run_bench(args.quick, lambda s: print(s, file=sys.stderr, flush=True))
    doc["meta"]["wall_s"] = time.perf_counter() - t0
    doc["meta"]["loadavg_end"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(render_table(doc))
    print(f"\n(wall {doc['meta']['wall_s']:.1f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
        print(f"wrote {args.json}")
    return 1 if doc["meta"]["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
