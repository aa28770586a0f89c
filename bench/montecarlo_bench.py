"""Throughput of `attctl montecarlo`: runs per second per law.

    .venv/bin/python bench/montecarlo_bench.py                      # 10,000 runs × 10 s at 1 ms per law, 2 workers
    .venv/bin/python bench/montecarlo_bench.py --runs 2000 --repeat 3 --laws nftbsc
    .venv/bin/python bench/montecarlo_bench.py --micro              # per-step cost of one batch, one core
    .venv/bin/python bench/montecarlo_bench.py --profile            # cProfile of one short batch

Every draw of configs/montecarlo.yaml is on (noise, delay, lag, per-run rotor limits,
eq. (4) allocation) except the control period, fixed at --dt so that the figure is
"N runs of D s at dt". Prints the wall time (median over --repeat) per law, runs/s and
run-steps/s (runs × steps per second), and the machine's load average: the machine is
shared, so read the figures together with the load.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from attctl.config.schema import build, to_dict
from sitl import montecarlo as mc
from sitl.montecarlo.config import MonteCarloConfig


def config(runs: int, duration: float, dt: float, law: str, batch: int) -> MonteCarloConfig:
    base = to_dict(MonteCarloConfig())
    base["draws"]["control_period"] = {"kind": "const", "value": dt}
    base.update(runs=runs, duration=duration, laws=[law], batch_size=batch)
    base["spec"]["settle_within"] = min(base["spec"]["settle_within"], duration)
    return build(MonteCarloConfig, base)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=10_000)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--dt", type=float, default=1e-3)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--batch-size", type=int, default=2500)
    p.add_argument("--laws", default="cbsc,sftbsc,nftbsc")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--micro", action="store_true", help="per-step cost of one batch on one core")
    p.add_argument("--profile", action="store_true", help="cProfile one short batch (nftbsc)")
    a = p.parse_args()
    laws = [s.strip() for s in a.laws.split(",") if s.strip()]
    steps = round(a.duration / a.dt)
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())} on {os.cpu_count()} CPUs")

    if a.profile:
        import cProfile
        import pstats

        cfg = config(a.batch_size, 1.0, a.dt, "nftbsc", a.batch_size)
        d = mc.draw_batch(cfg, 0)
        cProfile.runctx("mc.simulate('nftbsc', cfg, d)", globals(), {"mc": mc, "cfg": cfg, "d": d},
                        "/tmp/montecarlo.prof")
        pstats.Stats("/tmp/montecarlo.prof").sort_stats("tottime").print_stats(15)
        return 0

    if a.micro:
        print(f"one batch of {a.batch_size} runs, 0.5 s at dt = {a.dt:g} s, one core (min of 3):")
        for law in laws:
            cfg = config(a.batch_size, 0.5, a.dt, law, a.batch_size)
            d = mc.draw_batch(cfg, 0)
            ts = []
            for _ in range(3):
                t0 = time.perf_counter()
                mc.simulate(law, cfg, d)
                ts.append(time.perf_counter() - t0)
            n = round(0.5 / a.dt)
            per = min(ts) / n
            print(f"  {law:7s} {per * 1e6:8.0f} µs per step  {a.batch_size / per:12.3g} run-steps/s per core")
        return 0

    print(f"{a.runs} runs × {a.duration:g} s at dt = {a.dt:g} s per law ({steps} steps per run), "
          f"{a.workers} worker(s), batch {a.batch_size}, repeat {a.repeat}:")
    for law in laws:
        cfg = config(a.runs, a.duration, a.dt, law, a.batch_size)
        walls = []
        for _ in range(a.repeat):
            study = mc.run_study(cfg, a.workers)
            walls.append(study.wall_s)
        w = statistics.median(walls)
        ok = float(study.results[law]["success"].mean())
        print(f"  {law:7s} {w:7.1f} s wall (median)  {a.runs / w:8.1f} runs/s  "
              f"{a.runs * steps / w:10.3g} run-steps/s   CPU {study.cpu_s[law]:.1f} s   success {100 * ok:.1f} %")
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
