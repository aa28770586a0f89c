"""SITL benchmarks: lockstep steps/s through the UDP path, and the physics step cost per model.

    .venv/bin/python bench/sitl_bench.py [--steps 20000] [--runs 5] [--json FILE]

Lockstep: the SITL runs as a real subprocess (`python -m sitl --set sim.speed=max` on an
OS-chosen loopback port it reports); a minimal client (sitl.client.SimClient: attctl.mavlink.codec only)
answers each state with a HIL_ACTUATOR_CONTROLS. Figures are medians over --runs runs of
--steps steps each, for the `fast` client (pre-built decoders) and the `codec` client
(MavCodec.decode, i.e. pymavlink parsing), and for both plant models.

Physics: µs per step of the scalar steppers (the server's hot path), of the numpy
`paper_step` / `rigid_body_step` (batch-friendly versions, one vehicle), and of a whole
`Vehicle.step` (rotors, eq. 4 forward, faults, observation) — medians of repeated timings.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from attctl import procs  # noqa: E402
from sitl.client import SimClient  # noqa: E402
from sitl.config import load_sitl_config  # noqa: E402
from sitl.plant import (  # noqa: E402
    PAPER_X0,
    PaperPlantParams,
    RigidBodyParams,
    ScalarPaperStepper,
    ScalarRigidBodyStepper,
    paper_step,
    rigid_body_state,
    rigid_body_step,
)
from sitl.vehicle import Vehicle  # noqa: E402

PY = str(ROOT / ".venv" / "bin" / "python") if (ROOT / ".venv" / "bin" / "python").exists() else sys.executable


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (Linux /proc), NaN elsewhere."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def lockstep_rate(steps: int, model: str, fast: bool) -> tuple[float, float]:
    """(steps/s, SITL CPU µs per step) of one lockstep run through UDP against a fresh SITL subprocess."""
    tmp = tempfile.TemporaryDirectory(prefix="attctl-sitl-bench-")
    proc = procs.Child("sitl", [PY, "-m", "sitl", "--set", "sim.port=0", "--set", "sim.speed=max",
                                "--set", f"plant.model={model}", "--set", "sim.status_period=0"],
                       Path(tmp.name) / "sitl.log", cwd=ROOT).start()
    client = None
    try:
        try:
            port = proc.wait_ready(20.0)["port"]  # the port the SITL bound (OS-chosen) and reported
        except procs.ChildError as exc:
            raise RuntimeError(f"SITL did not start: {exc}") from None
        client = SimClient(port, fast=fast)
        client.heartbeat()
        st = client.recv_state(5.0)
        if st is None:
            raise RuntimeError("no state from the SITL")
        cmd = [0.5, 0.5, 0.5, 0.5]
        cpu0 = _cpu_s(proc.pid)
        t0 = time.perf_counter()
        for _ in range(steps):
            client.send_controls(st.t_us, cmd)
            nxt = client.recv_state(5.0)
            if nxt is None:
                raise RuntimeError("lockstep stalled")
            st = nxt
        elapsed = time.perf_counter() - t0
        cpu = _cpu_s(proc.pid) - cpu0
        if st.t_us != steps * 1000:
            raise RuntimeError(f"sim time {st.t_us} µs after {steps} steps")
        return steps / elapsed, cpu / steps * 1e6
    finally:
        if client is not None:
            client.close()
        proc.stop(10.0)
        tmp.cleanup()


def _time_us(fn, n: int, repeats: int = 5) -> float:
    """Median over `repeats` of the mean µs per call of fn() over n calls."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        out.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(out)


def physics_costs(n: int = 5000) -> dict[str, float]:
    cfg = load_sitl_config()
    af = cfg.airframe
    J, K = np.array(af.inertia), np.array(af.drag)
    pp = PaperPlantParams(J, K, af.rotor_inertia, af.residual_rotor_speed)
    rp = RigidBodyParams(J, K, af.rotor_inertia, af.residual_rotor_speed)
    u = np.array([1e-3, -2e-3, 5e-4])
    ut = tuple(u.tolist())
    res: dict[str, float] = {}

    xs = {"x": [float(v) for v in PAPER_X0]}
    sp = ScalarPaperStepper(pp)
    res["paper scalar RK4 step"] = _time_us(lambda: xs.__setitem__("x", sp.step(xs["x"], ut, 1e-3)), n)
    xr = {"x": [float(v) for v in rigid_body_state(PAPER_X0[:3], PAPER_X0[3:])]}
    sr = ScalarRigidBodyStepper(rp)
    res["rigid_body scalar RK4 step"] = _time_us(lambda: xr.__setitem__("x", sr.step(xr["x"], ut, 1e-3)), n)
    xn = {"x": PAPER_X0.copy()}
    res["paper numpy paper_step (1 vehicle)"] = _time_us(
        lambda: xn.__setitem__("x", paper_step(xn["x"], u, pp, 1e-3)), n // 5)
    xq = {"x": rigid_body_state(PAPER_X0[:3], PAPER_X0[3:])}
    res["rigid_body numpy rigid_body_step (1 vehicle)"] = _time_us(
        lambda: xq.__setitem__("x", rigid_body_step(xq["x"], u, rp, 1e-3)), n // 5)
    for model, lag in (("paper", 0.0), ("rigid_body", 0.0), ("rigid_body", 0.02)):
        sets = [f"plant.model={model}", f"rotor.time_constant={lag}"]
        veh = Vehicle(load_sitl_config(None, sets))
        veh.set_command((0.5, 0.5, 0.5, 0.5), True)
        res[f"{model} Vehicle.step (rotors tau={lag:g} s, observation)"] = _time_us(veh.step, n)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="lockstep steps per run")
    ap.add_argument("--runs", type=int, default=5, help="runs per configuration (median)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    out: dict[str, dict[str, float]] = {"lockstep_steps_per_s": {}, "physics_us_per_step": {}}
    print(f"lockstep through UDP, {args.steps} steps x {args.runs} runs (median):")
    for model in ("paper", "rigid_body"):
        for fast in (True, False):
            res = [lockstep_rate(args.steps, model, fast) for _ in range(args.runs)]
            rates = [r for r, _ in res]
            key = f"{model}, {'fast' if fast else 'codec'} client"
            med = statistics.median(rates)
            cpu = statistics.median(c for _, c in res)
            out["lockstep_steps_per_s"][key] = med
            out.setdefault("sitl_cpu_us_per_lockstep_step", {})[key] = cpu
            print(f"  {key:<28s} {med:9.0f} steps/s   SITL CPU {cpu:5.1f} µs/step   "
                  f"(runs: {', '.join(f'{r:.0f}' for r in rates)})")
    print("physics step cost (median, µs per step, one vehicle, dt 1 ms):")
    for k, v in physics_costs().items():
        out["physics_us_per_step"][k] = v
        print(f"  {k:<55s} {v:8.2f} µs")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
