"""ULog figures (docs/logs.md): bytes per tick, the writer's CPU per tick, lockstep ticks/s with and without the log.

    .venv/bin/python bench/ulog_bench.py [--ticks 20000] [--runs 3] [--duration 5]

The writer: `ULogFile.sample` (encode + buffer + the flushes) on samples of a real closed loop's shape (4 rotors,
a Lyapunov certificate), best of 5 passes, process CPU time. The closed loop: `attctl sitl` + `attctl run` in
lockstep at sim.speed=max, 1 kHz, state record on (as attctl bench), per-flight logs off; with the log =
record.ulog set; state-record rows per wall second, median of --runs runs, the two alternating.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from attctl import procs
from attctl.bench.closed_loop import ClosedLoop, LineCounter, daemon_stats
from attctl.config.sections import AttctlConfig
from attctl.control.commander import Status
from attctl.control.controller import TickOutput
from attctl.control.sample import TickSample
from attctl.core.lyapunov import LyapunovSample
from attctl.daemon.ulog_writer import ULogFile
from attctl.params.table import LiveSettings


def _samples(n: int) -> list[TickSample]:
    ly = LyapunovSample((1e-3, 2e-3, 3e-3), 0.01, (True, False, True), (0.5, None, 0.7), (3.3, 2.4, 2.1), ())
    out = TickOutput(z1=(0.01, -0.02, 0.003), z2=(0.1, 0.2, -0.3), torque_cmd=(0.01, 0.02, -0.01),
                     torque=(0.01, 0.02, -0.01), thrust=9.81, rotor_speed=(400.0, 401.0, 399.0, 400.5),
                     controls=(0.5, 0.51, 0.49, 0.5), lyapunov=ly)
    st = Status("TRAJECTORY", "TRAJECTORY", True, None, 4)
    return [TickSample(i * 1e-3, i, "nftbsc", st, (0.1, -0.2, 0.3), (0.01, 0.02, 0.03), out, time.monotonic())
            for i in range(n)]


def writer_figures(ticks: int) -> dict[str, float]:
    live = LiveSettings.from_config(AttctlConfig())
    samples = _samples(ticks)
    best, per_tick = float("inf"), 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(5):
            f = ULogFile(Path(tmp) / "b.ulg", 4, 20.0, "paper")
            f.open(0, live)
            start = f.bytes_written
            t0 = time.process_time()
            for s in samples:
                f.sample(s, live)
            f.flush()
            best = min(best, time.process_time() - t0)
            per_tick = (f.bytes_written - start) / ticks
            f.close()
    return {"bytes_per_tick": per_tick, "writer_cpu_us_per_tick": best / ticks * 1e6}


def lockstep_rate(duration: float, with_log: bool) -> float:
    with tempfile.TemporaryDirectory(prefix="attctl-ulog-bench-") as tmp:
        sets = ["controller.rate_hz=1000", "record.flight_logs=false"]
        if with_log:
            sets.append(f"record.ulog={Path(tmp) / 'run.ulg'}")
        loop = ClosedLoop(Path(tmp), ["sim.speed=max"], sets, duration)
        rows, marks = LineCounter(loop.csv), []

        def sample(_proc: procs.Child, _t: float) -> None:
            marks.append((time.monotonic(), rows()))

        err, serr = loop.run(sample)
        if daemon_stats(err) is None:
            raise RuntimeError("no final statistics: " + (err + serr)[-600:])
        live = [(t, n) for t, n in marks if n > 1]
        (t_a, n_a), (t_b, n_b) = live[0], live[-1]
        return (n_b - n_a) / (t_b - t_a)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=5.0, help="wall seconds per closed-loop run")
    args = ap.parse_args()
    doc: dict[str, float] = writer_figures(args.ticks)
    rates: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(args.runs):
        for with_log in (False, True):
            rates[with_log].append(lockstep_rate(args.duration, with_log))
    doc["lockstep_ticks_per_s_without_log"] = statistics.median(rates[False])
    doc["lockstep_ticks_per_s_with_log"] = statistics.median(rates[True])
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
