"""`attctl bench [--json FILE] [--quick]`: performance figures, measured the same way every time.

Figures (µs unless said; each `{median, p99, max}` over repeated runs unless said):
- law_step_us      one control-law step per law, the scalar form (attctl.core.laws.ScalarBacksteppingLaw);
- allocation_us    one eq. (4) allocation with desaturation (ScalarMixer);
- tick_us          the tick's compute: reference filter + law + allocation + HIL_ACTUATOR_CONTROLS encoding
                   (attctl.mavlink.codec.MavCodec.encode), on the fast path;
- baseline         the same three on the vectorised numpy core called once per tick (BacksteppingLaw.step,
                   Mixer.allocate, SetpointFilter.update: the straightforward numpy-per-call implementation,
                   what the daemon's tick calls unless it is wired to the fast path), their ratios
                   (vectorised / scalar), and Daemon.tick itself as it stands;
- telemetry_us_per_tick   Telemetry.publish_state per call (state_hz = 0: every call enqueues), a number;
- offline_runs_per_s      paper runs (one law, 10 s at 1 ms, sitl.experiments.simulate_paper) per second,
                          timed on shorter runs (cost is linear in the number of steps), a number;
- montecarlo_runs_per_s   sitl.montecarlo.run_study on one worker (NFTBSC, default draws), as runs of the
                          study's 10 s horizon per second; null when sitl.montecarlo is not there;
- montecarlo_paired_runs_per_law_per_min   the paired study of `attctl montecarlo --runs N` (three laws,
                          default draws and batch size, local engine on the CPU count of workers), as 10-s runs
                          per law per minute; null when sitl.montecarlo is not there;
- lockstep         daemon + SITL over UDP on loopback, lockstep at sim.speed=max, 1 kHz control:
                   ticks per wall second and × real time (state-record rows per wall second / 1000);
                   `pinned_realtime_factor_1khz`: the same with the daemon on the last CPU
                   (controller.cpu_affinity) and the SITL and the bench on the others; `*_numba`: both with
                   the compiled tick (controller.kernel: numba), null when numba is not installed;
- realtime         the daemon's own fixed-rate loop at 250 / 500 / 1000 Hz against the SITL in real-time
                   mode: lateness p50/p99/max (the daemon's final stats line; its window is its last 4096
                   ticks), overruns per minute, CPU percent of the daemon (/proc/<pid>/stat utime+stime);
- realtime_timing_1khz   the same at 1 kHz for each controller.timing mode (sleep / hybrid / spin; spin
                   pinned to the last CPU), with `steal_ms`: per CPU, the time the hypervisor took from it
                   during the run (/proc/stat; a stolen virtual CPU makes ticks late whatever the loop does);
- tick_as_wired_us the daemon's tick as wired (attctl.daemon.tick.Tick.step: commander, controller, sim-link
                   send; the sample recorded, the queue drained), the same figure as baseline.daemon_tick_us;
- tick_as_wired_numba_us   the same with controller.kernel: numba (the compiled tick, the same bits), null
                   when numba is not installed (meta.numba says so);
- demo             `attctl demo --duration D --no-plots`: its flight's sim/wall factor and the command's
                   wall time, start-up included;
- floor            the machine's floor (attctl.bench.floor), measured in the same run so that figures travel
                   between hosts: `udp_rtt_us.{blocking,busy}` the round trip of a state-sized datagram to a
                   peer process on 127.0.0.1 and a HIL_ACTUATOR_CONTROLS-sized one back (`message_bytes`),
                   both sides blocking in recv or busy-polling a non-blocking recv, the two processes on two
                   CPUs (`cpus`); `udp_rtt_us_same_cpu` the same on one CPU; `max_steps_per_s` = 1e6 / median
                   of udp_rtt_us; `in_floor_rtts`: the tick figures' medians divided by the busy median round
                   trip; and `lockstep.fraction_of_floor`: each lockstep factor's steps per second (factor ×
                   1000) divided by floor.max_steps_per_s.busy (= the busy round trip / the wall time of one
                   lockstep step; 1.0 would be a step costing no more than the bare round trip).
                   meta.cpu_model and meta.cpus name the host.

`attctl bench --airframes [--quick]` measures only tick_as_wired_us (python and numba) and the lockstep factor for
the airframe presets paper_plus, quad_x and hexa_x, one after the other in one run.

The closed-loop parts start `python -m attctl sitl` and `python -m attctl run` as child processes
(attctl.procs: the SITL binds an OS-chosen loopback port and reports it, the daemon's links send to
sockets held by the bench) and always stop them (SIGTERM, then SIGKILL) before returning. `--quick` keeps the whole
run under about a minute. Exit code 0 when every figure was measured, 1 when one could not be (it is then
null in the JSON and the reason is printed and listed under meta.errors).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from attctl.bench.closed_loop import (
    demo_figure,
    lockstep_figures,
    realtime_figures,
    server_available,
    timing_figures,
)
from attctl.bench.floor import floor_figures, fraction_of_floor, host, in_floor_rtts
from attctl.bench.measure import LAWS, RATES, timer_overhead_us
from attctl.bench.micro import (
    daemon_tick_figure,
    micro_figures,
    montecarlo_paired_per_law_per_min,
    montecarlo_runs_per_s,
    offline_runs_per_s,
    telemetry_us_per_tick,
)
from attctl.bench.report import render_table

# Repetitions: (samples per micro figure, offline repeats, offline run length s, lockstep runs, lockstep s,
# real-time s per rate, telemetry samples, ...; floor: peer processes per wait mode, round trips with each)
PROFILES: dict[str, dict[str, Any]] = {
    "quick": {"micro": 3000, "offline_reps": 3, "offline_s": 0.5, "lockstep_runs": 1, "lockstep_s": 5.0,
              "realtime_s": 5.0, "telemetry": 2000, "daemon_ticks": 1500, "mc_runs": 500, "mc_s": 3.0,
              "timing_s": 5.0, "demo_s": 10.0, "mc_paired_runs": 200, "mc_paired_s": 2.0, "floor_runs": 1,
              "floor_round_trips": 3000},
    "full": {"micro": 30000, "offline_reps": 5, "offline_s": 2.0, "lockstep_runs": 3, "lockstep_s": 10.0,
             "realtime_s": 20.0, "telemetry": 20000, "daemon_ticks": 10000, "mc_runs": 2500,
             "mc_s": 10.0, "timing_s": 60.0, "demo_s": 60.0, "mc_paired_runs": 3000, "mc_paired_s": 10.0,
             "floor_runs": 5, "floor_round_trips": 20000},
}


#: the lockstep factors (keys of the `lockstep` figures), each also given as a fraction of the floor
LOCKSTEP_FACTORS = ("realtime_factor_1khz", "pinned_realtime_factor_1khz", "realtime_factor_1khz_numba",
                    "pinned_realtime_factor_1khz_numba")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attctl bench", description="attctl performance figures.")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON to FILE")
    p.add_argument("--quick", action="store_true", help="fewer repetitions and shorter runs (under ~60 s)")
    p.add_argument("--airframes", action="store_true",
                   help="only the per-airframe figures (paper_plus, quad_x, hexa_x): the tick as wired (python, "
                        "numba) and the lockstep factor, in one run so that they compare")
    p.add_argument("--estimator-plant", choices=("attctl", "rotorpy"), default="attctl",
                   help="with --estimator: the plant, our SITL (default) or RotorPy's (the rotorpy extra)")
    p.add_argument("--estimator", action="store_true",
                   help="only the estimator figures: each law on the px4-protocol SITL with IMU noise, flown on the "
                        "truth vs on the AHRS (estimator.kind ahrs; the ahrs extra): settle times, RMS errors")
    p.add_argument("--ros2", action="store_true",
                   help="only the ROS 2 bridge's figures (attctl.bench.ros2; the ros2 extra): state → ROS message "
                        "latency, topic rates, the extra's install size")
    return p


#: The airframes `--airframes` measures.
AIRFRAMES = ("paper_plus", "quad_x", "hexa_x")


def airframe_bench(quick: bool, log: Callable[[str], None]) -> dict:
    """Per airframe preset: tick_as_wired_us and tick_as_wired_numba_us (medians, p99), lockstep
    realtime_factor_1khz (median over runs), measured one preset after the other in one run."""
    prof = PROFILES["quick" if quick else "full"]
    numba = importlib.util.find_spec("numba") is not None
    out: dict[str, Any] = {}
    for name in AIRFRAMES:
        sets = [f"airframe.preset={name}"]
        log(f"bench: airframe {name} ...")
        fig: dict[str, Any] = {"tick_as_wired_us": daemon_tick_figure(prof["daemon_ticks"], "python", sets)}
        fig["tick_as_wired_numba_us"] = daemon_tick_figure(prof["daemon_ticks"], "numba", sets) if numba else None
        fig["lockstep_realtime_factor_1khz"] = lockstep_figures(
            prof["lockstep_runs"], prof["lockstep_s"], both_set=sets)["realtime_factor_1khz"] \
            if server_available() else None
        out[name] = fig
    return {"airframes": out, "meta": {"quick": quick, "cpus": os.cpu_count(), "cpu_model": host()["cpu_model"],
                                       "numba": numba, "loadavg": " ".join(f"{x:.2f}" for x in os.getloadavg())}}


def run_bench(quick: bool, log: Callable[[str], None]) -> dict:
    """Measure everything; figures that cannot be measured are null and listed in meta.errors."""
    prof = PROFILES["quick" if quick else "full"]
    errors: list[str] = []
    meta: dict[str, Any] = {"quick": quick, "cpus": os.cpu_count(), "cpu_model": host()["cpu_model"],
                            "python": platform.python_version(),
                            "numpy": np.__version__, "platform": platform.platform(),
                            "loadavg": " ".join(f"{x:.2f}" for x in os.getloadavg()),
                            "timer_overhead_us": timer_overhead_us()}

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
    numba = importlib.util.find_spec("numba") is not None
    meta["numba"] = "installed" if numba else "not installed: the *_numba figures are null (pip install 'attctl[fast]')"
    tick_numba = attempt("Daemon.tick, compiled", lambda: daemon_tick_figure(prof["daemon_ticks"], "numba")) \
        if numba else None
    tel = attempt("telemetry", lambda: telemetry_us_per_tick(prof["telemetry"]))
    tel_us, tel_meta = tel if tel is not None else (None, {})
    if tel_us is None and tel_meta.get("error"):
        errors.append(f"telemetry: {tel_meta['error']}")
    meta["telemetry"] = tel_meta
    offline = attempt("offline paper runs", lambda: offline_runs_per_s(prof["offline_reps"], prof["offline_s"]))
    mc, mc_note = attempt("Monte Carlo", lambda: montecarlo_runs_per_s(prof["mc_runs"], prof["mc_s"])) or (
        None, "failed (see errors)")
    meta["montecarlo"] = mc_note
    mcp, mcp_note = attempt("Monte Carlo paired study", lambda: montecarlo_paired_per_law_per_min(
        prof["mc_paired_runs"], prof["mc_paired_s"], os.cpu_count() or 1)) or (None, "failed (see errors)")
    meta["montecarlo_paired"] = mcp_note

    floor = attempt("floor: UDP round trip between two processes",
                    lambda: floor_figures(prof["floor_runs"], prof["floor_round_trips"]))
    lockstep = timing = demo = None
    realtime: dict[str, Any] = {str(r): None for r in RATES}
    meta["realtime_compute_us"] = {}
    if server_available():
        lockstep = attempt("lockstep closed loop",
                           lambda: lockstep_figures(prof["lockstep_runs"], prof["lockstep_s"]))
        pinned = attempt("lockstep closed loop, daemon on its own CPU", lambda: lockstep_figures(
            prof["lockstep_runs"], prof["lockstep_s"], pinned=True))
        if lockstep is not None and pinned is not None:
            lockstep["pinned_realtime_factor_1khz"] = pinned["realtime_factor_1khz"]
        if lockstep is not None:
            for key, pin in (("realtime_factor_1khz_numba", False), ("pinned_realtime_factor_1khz_numba", True)):
                fig = attempt(f"lockstep closed loop, compiled tick{', pinned' if pin else ''}", lambda pin=pin:
                              lockstep_figures(prof["lockstep_runs"], prof["lockstep_s"], pin, "numba")) \
                    if numba else None
                lockstep[key] = None if fig is None else fig["realtime_factor_1khz"]
            lockstep["fraction_of_floor"] = {
                k: fraction_of_floor(None if lockstep.get(k) is None else lockstep[k] * 1000.0, floor)
                for k in LOCKSTEP_FACTORS}
        for hz in RATES:
            rt = attempt(f"real-time loop {hz} Hz", lambda hz=hz: realtime_figures(hz, prof["realtime_s"]))
            if rt is not None:
                meta["realtime_compute_us"][str(hz)] = rt.pop("compute_us")
                meta.setdefault("realtime_counters", {})[str(hz)] = rt.pop("counters")
                meta.setdefault("realtime_ticks", {})[str(hz)] = rt.pop("ticks")
                meta.setdefault("realtime_steal_ms", {})[str(hz)] = rt.pop("steal_ms")
            realtime[str(hz)] = rt
        timing = attempt("real-time timing modes at 1 kHz", lambda: timing_figures(prof["timing_s"]))
        demo = attempt("attctl demo", lambda: demo_figure(prof["demo_s"]))
    else:
        errors.append("closed loop: sitl/server.py is not there (sitl.server not importable)")
    if floor is not None:
        tick_medians = {"tick_us": micro.get("tick_us"), "tick_as_wired_us": baseline.get("daemon_tick_us"),
                        "tick_as_wired_numba_us": tick_numba}
        floor["in_floor_rtts"] = {k: in_floor_rtts(None if v is None else v["median"], floor)
                                  for k, v in tick_medians.items()}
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
        "realtime_timing_1khz": timing,
        "tick_as_wired_us": baseline.get("daemon_tick_us"),
        "tick_as_wired_numba_us": tick_numba,
        "demo": demo,
        "montecarlo_paired_runs_per_law_per_min": mcp,
        "floor": floor,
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
    if args.estimator:
        from attctl.bench.estimator import estimator_bench, render  # the ahrs extra: only when asked

        est = estimator_bench(log=lambda s: print(s, file=sys.stderr, flush=True), plant=args.estimator_plant)
        print(render(est))
        if args.json:
            Path(args.json).write_text(json.dumps(est, indent=2, allow_nan=False) + "\n")
        return 0
    if args.ros2:
        from attctl.bench.ros2 import ros2_figures  # the ros2 extra: only when asked

        ros = ros2_figures(10.0 if args.quick else 30.0)
        print(json.dumps(ros, indent=2))
        if args.json:
            Path(args.json).write_text(json.dumps(ros, indent=2) + "\n")
        return 0
    if args.airframes:
        doc = airframe_bench(args.quick, lambda s: print(s, file=sys.stderr, flush=True))
        for name, fig in doc["airframes"].items():
            py, nb = fig["tick_as_wired_us"], fig["tick_as_wired_numba_us"]
            print(f"{name:<11} tick as wired {py['median']:6.1f} µs (numba {nb['median'] if nb else float('nan'):6.1f})"
                  f"  lockstep {fig['lockstep_realtime_factor_1khz'] or float('nan'):5.2f}× real time")
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
        return 0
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
