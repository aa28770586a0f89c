"""Wall time of `attctl paper --no-plots` (default dt = 1 ms, horizon 10 s): median of several runs.

Each run is a fresh subprocess (interpreter start-up and imports included, as a user sees it),
writing to a temporary directory. Prints median / min / max wall seconds.

    .venv/bin/python bench/paper_time.py [--runs 5] [--plots]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def attctl_cmd() -> list[str]:
    script = ROOT / ".venv" / "bin" / "attctl"
    return [str(script)] if script.exists() else [sys.executable, "-m", "attctl"]


def time_once(out: Path, plots: bool) -> float:
    cmd = [*attctl_cmd(), "paper", "--out", str(out)]
    if not plots:
        cmd.append("--no-plots")
    env = dict(os.environ, MPLBACKEND="Agg")
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"attctl paper failed ({r.returncode}):\n{r.stderr}")
    return dt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="number of timed runs (default 5)")
    ap.add_argument("--plots", action="store_true", help="time with the figures (default: --no-plots)")
    args = ap.parse_args(argv)
    if not 1 <= args.runs <= 50:
        ap.error("--runs must be in 1..50")
    times = []
    with tempfile.TemporaryDirectory(prefix="attctl-paper-bench-") as tmp:
        for i in range(args.runs):
            times.append(time_once(Path(tmp) / f"run{i}", args.plots))
            print(f"run {i + 1}/{args.runs}: {times[-1]:.3f} s", flush=True)
    what = "attctl paper" + ("" if args.plots else " --no-plots")
    print(f"{what} (dt 1 ms, 10 s, 3 laws), {args.runs} runs: median {statistics.median(times):.3f} s, "
          f"min {min(times):.3f} s, max {max(times):.3f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
