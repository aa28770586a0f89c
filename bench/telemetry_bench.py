"""Telemetry benchmarks: caller cost of `Telemetry.publish_state`, and the highest loss-free state rate.

    .venv/bin/python bench/telemetry_bench.py [--ticks 4000] [--phase-s 2] [--json FILE]

1. Caller cost. A paced 1 kHz loop (sleep to each deadline) runs one NFTBSC law step (attctl.core.laws), builds
   the DESIGN.md state sample (numpy arrays) and hands it to one of:
   `noop` (a Python function with the same signature — the baseline), `disabled` (Telemetry with
   enabled=False), `100Hz` (state_hz=100: one call in ten enqueues), `every` (state_hz=0: every call).
   A subscriber subprocess is connected, so the telemetry thread really encodes and puts every sample.
   Reported: µs per publish_state call (p50/p99) and µs of the whole tick compute (law + sample +
   publish, p50/p99) — the latter includes the GIL time the telemetry thread takes from the tick.
2. Max rate. state_hz=0; the state is offered at increasing rates (paced, --phase-s seconds each); the
   subscriber subprocess (this script with --subscriber) counts what arrives per phase. Reported per
   rate: offered, published, dropped at the queue, received; the highest rate received without loss.

Loopback only (the publisher binds port 0; the subscriber connects to the port it reports in
`Telemetry.endpoints`), multicast scouting off.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from attctl.core.laws import AttitudeState, LawParams, Reference  # noqa: E402
from attctl.core.model import Airframe  # noqa: E402
from attctl.core.registry import make_law  # noqa: E402
from attctl.telemetry import EPHEMERAL_LOOPBACK, Telemetry, TelemetrySettings, zenoh_config_json  # noqa: E402

RATES_HZ = (500, 1000, 2000, 5000, 10000, 20000, 40000)


def make_sample(t: float, seq: int, torque: np.ndarray, z1: np.ndarray, z2: np.ndarray,
                angles: np.ndarray, rates: np.ndarray) -> dict:
    return {"t": t, "seq": seq, "law": "nftbsc", "armed": True, "mode": "TRAJECTORY", "attitude": angles,
            "rates": rates, "ref": np.zeros(3), "ref_rate": np.zeros(3), "z1": z1, "z2": z2, "torque": torque,
            "torque_applied": torque, "thrust": 7.36, "rotor_speed": np.array([400.0, 401.0, 402.0, 403.0]),
            "saturated": False}


# ------------------------------------------------------------------------------------------ subscriber


def subscriber(ep: str) -> int:
    """Count state samples per "phase" until an event "done"; print the counts as one JSON line."""
    import zenoh

    counts: dict[str, int] = {}
    done = threading.Event()

    def on_state(s: zenoh.Sample) -> None:
        ph = str(json.loads(s.payload.to_bytes()).get("phase"))
        counts[ph] = counts.get(ph, 0) + 1

    def on_event(s: zenoh.Sample) -> None:
        if json.loads(s.payload.to_bytes()).get("text") == "done":
            done.set()

    session = zenoh.open(zenoh.Config.from_json5(zenoh_config_json("peer", [], [ep], False, True)))
    try:
        session.declare_subscriber("bench/*/state", on_state)
        session.declare_subscriber("bench/1/events", on_event)
        print("ready", flush=True)
        done.wait(300.0)
        time.sleep(0.2)
        print(json.dumps(counts), flush=True)
    finally:
        session.close()
    return 0


# ---------------------------------------------------------------------------------------- caller cost


def pct(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99))}


def caller_cost(tel_every: Telemetry, tel_100: Telemetry, ticks: int) -> dict[str, dict]:
    af = Airframe()
    law = make_law("nftbsc", LawParams(), af)
    ref = Reference(np.zeros(3), np.zeros(3), np.zeros(3))
    disabled = Telemetry(TelemetrySettings(enabled=False)).open()

    def noop(t: float, sample: dict) -> None:
        return None

    targets = {"noop": noop, "disabled": disabled.publish_state, "100Hz": tel_100.publish_state,
               "every": tel_every.publish_state}
    results: dict[str, dict] = {}
    dt = 1e-3
    order = ["noop", "disabled", "100Hz", "every"]
    per_call: dict[str, list[float]] = {k: [] for k in order}
    per_tick: dict[str, list[float]] = {k: [] for k in order}
    # interleave the variants in blocks so that machine load affects them alike
    block = 500
    k = 0
    for _rep in range(max(1, ticks // block)):
        for name in order:
            fn = targets[name]
            next_t = time.perf_counter()
            for _ in range(block):
                next_t += dt
                rem = next_t - time.perf_counter()
                if rem > 0:
                    time.sleep(rem)
                t = k * dt
                t0 = time.perf_counter_ns()
                angles = np.array([0.1 * np.sin(t), 0.05, -0.02])
                rates = np.array([0.1 * np.cos(t), 0.0, 0.01])
                out = law.step(t, AttitudeState(angles, rates), ref)
                sample = make_sample(t, k, out.torque, out.z1, out.z2, angles, rates)
                t1 = time.perf_counter_ns()
                fn(t, sample)
                t2 = time.perf_counter_ns()
                per_call[name].append((t2 - t1) / 1e3)
                per_tick[name].append((t2 - t0) / 1e3)
                k += 1
    for name in order:
        results[name] = {"publish_us": pct(per_call[name]), "tick_compute_us": pct(per_tick[name]),
                         "n": len(per_call[name])}
    return results


# ---------------------------------------------------------------------------------------- max rate


def max_rate(tel: Telemetry, proc: subprocess.Popen, phase_s: float) -> list[dict]:
    rows = []
    base = make_sample(0.0, 0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    before = tel.stats()
    for rate in RATES_HZ:
        p0, d0 = tel.stats()["published"], tel.stats()["dropped"]
        n = int(rate * phase_s)
        start = time.perf_counter()
        sent = 0
        while sent < n:
            due = min(n, int((time.perf_counter() - start) * rate) + 1)
            while sent < due:
                s = dict(base)
                s["seq"], s["t"], s["phase"] = sent, sent / rate, rate
                s["attitude"] = np.array([0.1, 0.2, sent * 1e-6])  # fresh arrays, as the daemon builds them
                tel.publish_state(sent / rate, s)
                sent += 1
            time.sleep(0.0005 if rate <= 2000 else 0.0)
        elapsed = time.perf_counter() - start
        end = time.monotonic() + 10.0
        while tel.stats()["queued"] and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(0.3)
        st = tel.stats()
        rows.append({"rate_hz": rate, "offered": n, "achieved_hz": n / elapsed,
                     "published": st["published"] - p0, "dropped_queue": st["dropped"] - d0})
    del before
    tel.publish_event("done")
    out = proc.stdout.readline() if proc.stdout else ""
    counts = json.loads(out) if out.strip() else {}
    for r in rows:
        r["received"] = counts.get(str(r["rate_hz"]), 0)
        r["lost"] = r["offered"] - r["received"]
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=4000, help="1 kHz ticks per variant (default 4000)")
    ap.add_argument("--phase-s", type=float, default=2.0, help="seconds per rate in the max-rate test")
    ap.add_argument("--json", help="also write the figures to this file")
    ap.add_argument("--subscriber", metavar="EP", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.subscriber:
        return subscriber(args.subscriber)

    tel_every = Telemetry(TelemetrySettings(listen=(EPHEMERAL_LOOPBACK,), key_prefix="bench/1", state_hz=0.0)).open()
    if not tel_every.active:
        print("telemetry failed to open", file=sys.stderr)
        tel_every.close()
        return 1
    ep = tel_every.endpoints["listen"][0]  # the port zenoh bound
    proc = subprocess.Popen([sys.executable, __file__, "--subscriber", ep], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    tel_100 = None
    try:
        assert proc.stdout is not None
        if proc.stdout.readline().strip() != "ready":
            print("subscriber failed to start", file=sys.stderr)
            return 1
        tel_100 = Telemetry(TelemetrySettings(listen=("tcp/127.0.0.1:0",), connect=(ep,),
                                              key_prefix="bench/2", state_hz=100.0)).open()
        time.sleep(1.5)  # let the subscriber's session match the publishers
        cost = caller_cost(tel_every, tel_100, args.ticks)
        print("caller cost at a paced 1 kHz tick (µs; tick = NFTBSC law step + sample dict + publish_state)")
        print(f"{'variant':<10} {'publish p50':>12} {'publish p99':>12} {'tick p50':>10} {'tick p99':>10}")
        for name, r in cost.items():
            print(f"{name:<10} {r['publish_us']['p50']:12.2f} {r['publish_us']['p99']:12.2f} "
                  f"{r['tick_compute_us']['p50']:10.1f} {r['tick_compute_us']['p99']:10.1f}")
        print(f"telemetry stats: every={tel_every.stats()} 100Hz={tel_100.stats()}")
        print()
        rows = max_rate(tel_every, proc, args.phase_s)
        print(f"state rate without loss (state_hz=0, {args.phase_s:g} s per rate, subscriber in a subprocess)")
        print(f"{'rate_hz':>8} {'achieved':>9} {'offered':>8} {'published':>10} {'q_dropped':>10} {'received':>9}"
              f" {'lost':>6}")
        for r in rows:
            print(f"{r['rate_hz']:8d} {r['achieved_hz']:9.0f} {r['offered']:8d} {r['published']:10d} "
                  f"{r['dropped_queue']:10d} {r['received']:9d} {r['lost']:6d}")
        ok = [r["rate_hz"] for r in rows if r["lost"] == 0 and r["achieved_hz"] >= 0.95 * r["rate_hz"]]
        best = max(ok) if ok else 0
        print(f"highest state rate received without loss: {best} Hz")
        if args.json:
            Path(args.json).write_text(json.dumps({"caller_cost": cost, "max_rate": rows,
                                                   "max_lossless_hz": best}, indent=2))
        return 0
    finally:
        for tel in (tel_every, tel_100):
            if tel is not None:
                tel.close()
        if proc.poll() is None:
            proc.kill()
        proc.wait(5)


if __name__ == "__main__":
    sys.exit(main())
