"""MCAP recording and Foxglove live-bridge figures for `attctl telemetry --mcap` / `--foxglove`.

    .venv/bin/python bench/foxglove_bench.py [--samples 20000] [--repeats 5] [--phase-s 3] [--json FILE]

1. MCAP: `McapRecorder` (the recorder's own code, zstd chunks, time-based flushes as in production) writes
   `--samples` state samples encoded as the daemon's publisher encodes them (`encode_json` of numpy-built
   samples of a flight-like trajectory, full float precision). Per repeat: bytes on disk per sample, and µs
   per sample of the recorder's main-thread work (decode the JSON once + add it to the MCAP, chunk
   compression included); medians over `--repeats`.
2. Live bridge: `attctl telemetry --foxglove --foxglove-port 0` as a subprocess, connected to a zenoh
   publisher of this process (declared as the daemon declares its own: JSON, congestion control DROP); a
   Foxglove-protocol WebSocket client (subprotocol foxglove.sdk.v1) in this process subscribes to the state
   channel. State samples are offered at increasing rates (paced, `--phase-s` seconds each); per rate:
   offered, received, lost, and the latency zenoh `put` → WebSocket message received (one clock: both ends
   are in this process), p50/p99. The highest rate received without loss is reported.

Loopback only (port 0 for zenoh, the port it bound read back from the session; port 0 for the WebSocket,
reported on the bridge's ready line), multicast scouting off.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from attctl.telemetry.encoding import encode_json  # noqa: E402
from attctl.telemetry.session import (  # noqa: E402
    EPHEMERAL_LOOPBACK,
    declare_json_publisher,
    listen_locators,
    open_session,
    zenoh_config_json,
)
from attctl.telemetry.tool.recording import McapRecorder  # noqa: E402
from attctl.telemetry.tool.sinks import decode  # noqa: E402

RATES_HZ = (100, 500, 1000, 2000, 5000, 10000, 20000, 40000)


def state(k: int, dt: float = 1e-3) -> dict:
    """A state sample as the daemon builds it (numpy arrays, full-precision floats)."""
    t = k * dt
    ref = np.array([1.2 * np.sin(1.5 * t), 0.3 * np.sin(t), np.cos(t)])
    att = ref + 1e-3 * np.array([np.sin(7 * t), np.cos(5 * t), np.sin(3 * t)])
    tq = 0.02 * np.array([np.sin(2 * t), np.cos(2 * t), np.sin(t)])
    return {"t": t, "seq": k, "law": "nftbsc", "armed": True, "mode": "TRAJECTORY", "attitude": att,
            "rates": np.cos(att), "ref": ref, "ref_rate": np.sin(ref), "z1": att - ref, "z2": 0.1 * (att - ref),
            "torque": tq, "torque_applied": tq, "thrust": 7.36 + 0.1 * np.sin(t),
            "rotor_speed": 200.0 + 10.0 * np.sin(t + np.arange(4)), "saturated": False}


# ------------------------------------------------------------------------------------------------ MCAP


def mcap_figures(samples: int, repeats: int) -> dict:
    payloads = [encode_json(state(k)) for k in range(samples)]
    size, cost = [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            rec = McapRecorder(Path(tmp) / "b.mcap").open()
            log_ns = time.time_ns()
            t0 = time.perf_counter_ns()
            for k, raw in enumerate(payloads):
                payload, data = decode(raw)
                rec.write("attctl/1/state", payload, data, log_ns + k * 1_000_000)
                if k % 100 == 0:
                    rec.tick()
            rec.close()
            cost.append((time.perf_counter_ns() - t0) / 1e3 / samples)
            size.append(rec.size() / samples)
    return {"samples": samples, "json_bytes_per_sample": statistics.median(len(p) for p in payloads),
            "mcap_bytes_per_sample": statistics.median(size), "write_us_per_sample": statistics.median(cost),
            "write_us_runs": [round(c, 2) for c in cost]}


# ------------------------------------------------------------------------------------------------ bridge


class Client(threading.Thread):
    """A Foxglove WebSocket client: subscribes to `topic` when advertised, records (recv ns, payload)."""

    def __init__(self, port: int, topic: str) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.topic = topic
        self.subscribed = threading.Event()
        self.received: list[tuple[int, bytes]] = []
        self.stop = False
        self.error: BaseException | None = None

    def run(self) -> None:
        from websockets.sync.client import connect

        try:
            with connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10,
                         max_queue=None) as ws:
                while not self.stop:
                    try:
                        msg = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    if isinstance(msg, bytes):
                        self.received.append((time.perf_counter_ns(), msg))
                        continue
                    doc = json.loads(msg)
                    for ch in doc.get("channels", []) if doc.get("op") == "advertise" else []:
                        if ch["topic"] == self.topic:
                            sub = {"op": "subscribe", "subscriptions": [{"id": 1, "channelId": ch["id"]}]}
                            ws.send(json.dumps(sub))
                            self.subscribed.set()
        except BaseException as exc:  # reported by the caller
            self.error = exc


def bridge_figures(phase_s: float) -> dict:
    session = open_session(zenoh_config_json("peer", [EPHEMERAL_LOOPBACK], [], False, True))
    ep = next(loc for loc in listen_locators(session, "peer") if loc.startswith("tcp/127.0.0.1:"))  # as bound
    pub = declare_json_publisher(session, "attctl/1/state")
    proc = subprocess.Popen([sys.executable, "-m", "attctl", "telemetry", "--foxglove", "--foxglove-port", "0",
                             "--connect", ep], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = None
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        m = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
        if not m:
            raise RuntimeError(f"no ready line from the bridge: {line!r}")
        client = Client(int(m.group(1)), "attctl/1/state")
        client.start()
        base = state(0)
        k = 0
        while not client.subscribed.is_set():  # the channel is advertised on the first sample
            if client.error is not None or k > 400:
                raise RuntimeError(f"the WebSocket client did not subscribe: {client.error!r}")
            pub.put(encode_json({**base, "phase": 0, "seq": k}))
            k += 1
            time.sleep(0.05)
        time.sleep(0.5)
        rows = []
        for rate in RATES_HZ:
            rows.append(_phase(pub, client, base, rate, phase_s))
            if rows[-1]["lost"] > 0.2 * rows[-1]["offered"]:
                break  # far past the limit: higher rates say nothing more
    finally:
        if client is not None:
            client.stop = True
            client.join(5)
        proc.terminate()
        try:
            _, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        session.close()
    lossless = [r["rate_hz"] for r in rows if r["lost"] == 0]
    return {"rates": rows, "max_lossless_hz": max(lossless) if lossless else None,
            "bridge_summary": [ln for ln in err.splitlines() if ln.startswith(("attctl telemetry:", "foxglove:"))]}


def _phase(pub, client: Client, base: dict, rate: int, phase_s: float) -> dict:
    n = int(rate * phase_s)
    first = len(client.received)
    payloads = [encode_json({**base, "seq": i, "t": i / rate, "phase": rate}) for i in range(n)]
    sent_ns = [0] * n
    start = time.perf_counter()
    for i, data in enumerate(payloads):
        due = start + i / rate
        while (rem := due - time.perf_counter()) > 0:
            time.sleep(rem if rem > 0.002 else 0)
        sent_ns[i] = time.perf_counter_ns()
        pub.put(data)
    achieved = n / (time.perf_counter() - start)
    settle = time.monotonic() + 5.0
    while time.monotonic() < settle:
        got = len(client.received) - first
        time.sleep(0.2)
        if len(client.received) - first == got:
            break
    lat_us, seen = [], set()
    for recv_ns, msg in client.received[first:]:
        doc = json.loads(msg[13:])  # messageData: op (1), subscription id (4), log time (8), payload
        if doc.get("phase") == rate and doc["seq"] not in seen:
            seen.add(doc["seq"])
            lat_us.append((recv_ns - sent_ns[doc["seq"]]) / 1e3)
    lat = np.array(lat_us) if lat_us else np.array([np.nan])
    return {"rate_hz": rate, "achieved_hz": round(achieved, 1), "offered": n, "received": len(seen),
            "lost": n - len(seen), "latency_us_p50": float(np.percentile(lat, 50)),
            "latency_us_p99": float(np.percentile(lat, 99))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=20000, help="state samples per MCAP run (default 20000)")
    ap.add_argument("--repeats", type=int, default=5, help="MCAP runs; medians are reported (default 5)")
    ap.add_argument("--phase-s", type=float, default=3.0, help="seconds per rate of the bridge test (default 3)")
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    figures = {"mcap": mcap_figures(args.samples, args.repeats), "bridge": bridge_figures(args.phase_s)}
    mc = figures["mcap"]
    print(f"MCAP (zstd, {mc['samples']} state samples x {args.repeats}): {mc['mcap_bytes_per_sample']:.1f} B/sample "
          f"on disk (JSON {mc['json_bytes_per_sample']:.0f} B), {mc['write_us_per_sample']:.1f} µs/sample "
          "to decode + write (medians)")
    br = figures["bridge"]
    print("Foxglove bridge (zenoh put -> WebSocket message received):")
    print(f"  {'rate_hz':>8} {'achieved':>9} {'offered':>8} {'received':>9} {'lost':>6} {'p50_us':>8} {'p99_us':>8}")
    for r in br["rates"]:
        print(f"  {r['rate_hz']:>8} {r['achieved_hz']:>9.0f} {r['offered']:>8} {r['received']:>9} {r['lost']:>6} "
              f"{r['latency_us_p50']:>8.0f} {r['latency_us_p99']:>8.0f}")
    print(f"  highest state rate forwarded without loss: {br['max_lossless_hz']} Hz")
    for line in br["bridge_summary"]:
        print(f"  bridge: {line}")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
