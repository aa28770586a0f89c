"""Soak test (not in CI): N minutes of real-time flight with setpoint changes and injected faults.

    .venv/bin/python bench/soak.py [--minutes 10] [--rate 250] [--out DIR] [--json FILE] [--check-tlog]

Real subprocesses on loopback: the SITL in real-time mode (`python -m sitl --set sim.mode=realtime`) and
the daemon's fixed-rate loop (`attctl run --set controller.lockstep=false --set controller.rate_hz=R`),
driven by a pymavlink ground station in this process, with the daemon's zenoh telemetry going to a zenoh
peer in this process (explicit tcp endpoint on 127.0.0.1, scouting off) for the 1 Hz loop figures.

A 40 s cycle, repeated until the time is up:
   0 s  TRAJECTORY (MAV_CMD_DO_SET_MODE)
   8 s  SET_ATTITUDE_TARGET stream at 50 Hz starts; 8.5 s OFFBOARD; a new random attitude every 2 s
  16 s  GCS silence for 2 s (no setpoints, no heartbeats): expect OFFBOARD → HOLD (setpoint loss, as PX4);
        18 s setpoints again, 18.5 s OFFBOARD requested again (the daemon does not resume it by itself)
  22 s  PARAM_SET ATC_K1=3, ATC_K2=3; 26 s back to 2; 28 s ATC_LAW=0 (CBSC); 29 s ATC_LAW=2 (NFTBSC)
  30 s  HOLD (command)
  33 s  SITL SIGKILLed; 34 s SITL restarted: expect the CRITICAL state-loss failsafe, then recovery
  36 s  with --flood-rate N: 3 s of valid-but-useless GCS traffic (PARAM_REQUEST_READ of unknown names,
        HEARTBEAT, REQUEST_DATA_STREAM) at N datagrams/s; ticks recorded in those windows are reported
At the end: ticks, overruns, lateness p50/p99/max (daemon loop statistics over 4096-tick windows, sampled
at 1 Hz over zenoh, and the final window), counters, failsafes and recovery times, setpoint-loss
fallback latencies, the SITL's actuator checks, state-record checks, and the RSS and open file descriptors
of the daemon (one process for the whole run: first / last / max and the slope over the second half) and of
the SITL (sampled every 5 s; each restarted instance against the first). Exit 0 when every check held.

Reuses the test harness (tests/testkit.py, on attctl.procs) for the processes and the GCS: the SITL binds an
OS-chosen port (restarts come back on the same one), the zenoh peer here listens on an OS-chosen port.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # a script, not a test: tests/testkit.py by path
from testkit import Harness, final_stats, main_mode, open_zenoh_listener, read_state, sitl_counters  # noqa: E402

MAV_CMD_DO_SET_MODE = 176
CRITICAL, ACTIVE = 5, 4
MODES = {"OFFBOARD": (6, 0), "HOLD": (4, 3), "TRAJECTORY": (4, 4)}
NAMES = {v: k for k, v in MODES.items()}
CYCLE = 40.0


def _q(roll: float, pitch: float, yaw: float) -> list[float]:
    """Quaternion [w, x, y, z] of Euler ZYX angles (rad), body FRD w.r.t. NED."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy]


def proc_resources(pid: int) -> tuple[int, int]:
    """(resident set size in kB, open file descriptors) of process `pid`, from /proc."""
    rss = 0
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1])
    return rss, len(os.listdir(f"/proc/{pid}/fd"))


def resource_trend(samples: list[tuple[float, int, int]]) -> dict:
    """First / last / max RSS (kB) and fds, and the RSS slope (kB/min, least squares) over the second half
    (after start-up and the first cycles have allocated what a flight needs)."""
    if not samples:
        return {}
    t = np.array([s[0] for s in samples])
    rss = np.array([s[1] for s in samples], dtype=float)
    fds = [s[2] for s in samples]
    half = t >= t[-1] / 2
    slope = float(np.polyfit(t[half] / 60.0, rss[half], 1)[0]) if half.sum() >= 3 else None
    return {"samples": len(samples), "rss_kb_first": int(rss[0]), "rss_kb_last": int(rss[-1]),
            "rss_kb_max": int(rss.max()), "rss_kb_per_min_second_half": slope,
            "fds_first": fds[0], "fds_last": fds[-1], "fds_max": max(fds), "fds_min": min(fds)}


def sitl_resource_trend(samples: list[tuple[float, int, int, int]]) -> dict:
    """The SITL's RSS (kB) and fds over its instances: the first sample, each instance's last sample (the first
    instance's, and min / max over the others), and the fd range."""
    if not samples:
        return {}
    last: dict[int, int] = {}
    for _, n, rss, _ in samples:
        last[n] = rss
    first_n = samples[0][1]
    others = [v for n, v in last.items() if n != first_n] or [last[first_n]]
    fds = [s[3] for s in samples]
    return {"samples": len(samples), "instances": len(last), "rss_kb_first": samples[0][2],
            "rss_kb_last_first": last[first_n], "rss_kb_last_min": min(others), "rss_kb_last_max": max(others),
            "fds_first": fds[0], "fds_min": min(fds), "fds_max": max(fds)}


def _pct(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p99": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


class LoopSink:
    """A zenoh peer listening on an OS-chosen loopback port (`endpoint`), keeping the daemon's 1 Hz
    `attctl/1/loop` documents."""

    def __init__(self) -> None:
        self.session, self.endpoint = open_zenoh_listener()
        self.docs: list[dict] = []
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber("attctl/1/loop", self._on)

    def _on(self, sample) -> None:
        with self.lock:
            self.docs.append(json.loads(sample.payload.to_bytes()))

    def close(self) -> None:
        self.session.close()


class Soak:
    def __init__(self, args: argparse.Namespace, out: Path) -> None:
        self.args = args
        self.out = out
        self.rng = np.random.default_rng(args.seed)
        self.harness = Harness(out)
        self.sim_port = 0  # the first SITL's OS-chosen port; restarts come back on it (the daemon sends there)
        self.state = out / "state.csv"
        self.tlog = out / "soak.tlog"
        self.sitl_n = 0
        self.events: list[tuple[float, str]] = []
        self.failsafes: list[dict] = []
        self.fallbacks: list[dict] = []
        self.param_acks = 0
        self.param_sets = 0
        self.mode_acks: list[int] = []
        self.status: int | None = None
        self.mode: tuple[int, int] | None = None
        self.streaming = False
        self.silent = False
        self.setpoint = [0.0, 0.0, 0.0]
        self.requested_mode = "HOLD"
        self.checks: dict[str, bool] = {}
        self.resources: list[tuple[float, int, int]] = []  # (t s, daemon RSS kB, daemon open fds) every 5 s
        # (t s, SITL instance number, its RSS kB, its open fds) every 5 s: the SITL is killed and restarted
        # every cycle, so each instance is compared with the first one at the same point of its life
        self.sitl_resources: list[tuple[float, int, int, int]] = []
        self.floods: list[tuple[float, float, int]] = []

    @staticmethod
    def _flood_packets() -> list[bytes]:
        from pymavlink.dialects.v20 import common as mavlink2

        mav = mavlink2.MAVLink(None, srcSystem=254, srcComponent=190)
        pk = [mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav), mav.request_data_stream_encode(1, 1, 0, 50, 1).pack(mav)]
        pk += [mav.param_request_read_encode(1, 1, f"NO_SUCH_{i:05d}".encode(), -1).pack(mav) for i in range(50)]
        return [bytes(p) for p in pk]

    # -------------------------------------------------------------- processes
    def start_sitl(self):
        self.sitl_n += 1
        first = self.sim_port == 0  # a restart is not waited for: the loop below goes on meanwhile
        sitl = self.harness.sitl("sim.mode=realtime", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]",
                                 name=f"sitl{self.sitl_n}", port=self.sim_port, ready=first)
        if first:
            self.sim_port = sitl.ready["port"]
        return sitl

    def log(self, t: float, text: str) -> None:
        self.events.append((t, text))
        if self.args.verbose:
            print(f"[{t:8.2f} s] {text}", flush=True)

    # -------------------------------------------------------------- GCS side
    def read_gcs(self, m, now: float, t: float) -> None:
        while True:
            msg = m.recv_match(blocking=False)
            if msg is None:
                return
            typ = msg.get_type()
            if typ == "HEARTBEAT" and msg.get_srcSystem() == 1:
                st, md = msg.system_status, main_mode(msg)
                if st != self.status:
                    if st == CRITICAL:
                        self.failsafes.append({"t": t, "detected": now, "recovered": None})
                        self.log(t, "heartbeat CRITICAL (failsafe)")
                    elif self.status == CRITICAL and self.failsafes:
                        self.failsafes[-1]["recovered"] = now
                        self.log(t, f"heartbeat status {st} (failsafe over)")
                    self.status = st
                if md != self.mode:
                    self.log(t, f"heartbeat mode {NAMES.get(md, md)}")
                    if self.fallbacks and self.fallbacks[-1].get("hold") is None and md == MODES["HOLD"]:
                        self.fallbacks[-1]["hold"] = now
                    elif self.fallbacks and self.fallbacks[-1].get("resumed") is None and \
                            self.fallbacks[-1].get("resume_sent") and md == MODES["OFFBOARD"]:
                        self.fallbacks[-1]["resumed"] = now
                    self.mode = md
            elif typ == "PARAM_VALUE":
                self.param_acks += 1
            elif typ == "COMMAND_ACK" and msg.command == MAV_CMD_DO_SET_MODE:
                self.mode_acks.append(msg.result)
            elif typ == "STATUSTEXT" and self.args.verbose:
                self.log(t, f"STATUSTEXT {msg.text}")

    def set_mode(self, m, mode: str) -> None:
        main, sub = MODES[mode]
        self.requested_mode = mode
        m.mav.command_long_send(1, 1, MAV_CMD_DO_SET_MODE, 0, 1, main, sub, 0, 0, 0, 0)

    def param(self, m, name: str, value: float) -> None:
        self.param_sets += 1
        m.mav.param_set_send(1, 1, name.encode(), value, 9)

    # -------------------------------------------------------------- the run
    def run(self) -> dict:
        a = self.args
        sink = None
        try:
            sink = LoopSink()
        except Exception as exc:  # zenoh missing: the final window only
            print(f"soak: no zenoh loop figures ({exc})", file=sys.stderr)
        tele = ["telemetry.enabled=true", "telemetry.listen=[]", f"telemetry.connect=[{sink.endpoint}]",
                "telemetry.state_hz=5"] if sink is not None else []
        sitl = self.start_sitl()
        m = self.harness.gcs()
        d = self.harness.daemon(sitl, m, "controller.lockstep=false", f"controller.rate_hz={a.rate:g}", "mode=HOLD",
                                "safety.auto_arm=true", f"record.state_file={self.state}", *tele,
                                extra=["--tlog", str(self.tlog)])
        sitl_sessions: list[dict] = []
        t0 = time.monotonic()
        duration = a.minutes * 60.0
        kill_at: float | None = None
        restart_at: float | None = None
        done_events: set[tuple[int, float]] = set()
        next_hb = next_sp = next_change = 0.0
        flood_pkts = self._flood_packets()
        flood_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        flood_sock.bind(("127.0.0.1", 0))
        flood_sock.setblocking(False)
        flood_addr: tuple | None = None
        flood_start: float | None = None
        flood_sent = 0
        try:
            end = time.monotonic() + 30
            while self.status != ACTIVE and time.monotonic() < end:
                self.read_gcs(m, time.monotonic(), 0.0)
                time.sleep(0.02)
            if self.status != ACTIVE:
                raise RuntimeError("the daemon never became ACTIVE:\n" + d.text()[-2000:])
            t0 = time.monotonic()
            next_res = 0.0
            while True:
                now = time.monotonic()
                t = now - t0
                if t >= duration:
                    break
                if t >= next_res and d.pid is not None:
                    with contextlib.suppress(OSError):
                        self.resources.append((t, *proc_resources(d.pid)))
                    if sitl.pid is not None and sitl.alive():
                        with contextlib.suppress(OSError):
                            self.sitl_resources.append((t, self.sitl_n, *proc_resources(sitl.pid)))
                    next_res = t + 5.0
                cyc = int(t // CYCLE)
                ct = t - cyc * CYCLE

                def due(at: float, cyc: int = cyc, ct: float = ct) -> bool:
                    key = (cyc, at)
                    if ct >= at and key not in done_events:
                        done_events.add(key)
                        return True
                    return False

                if due(0.0):
                    self.set_mode(m, "TRAJECTORY")
                    self.log(t, "command TRAJECTORY")
                if due(8.0):
                    self.streaming = True
                if due(8.5):
                    self.set_mode(m, "OFFBOARD")
                    self.log(t, "command OFFBOARD")
                if self.streaming and 8.0 <= ct < 30.0 and now >= next_change:
                    next_change = now + 2.0
                    self.setpoint = [float(self.rng.uniform(-0.3, 0.3)), float(self.rng.uniform(-0.3, 0.3)),
                                     float(self.rng.uniform(-0.5, 0.5))]
                if due(16.0):
                    self.silent = True
                    self.fallbacks.append({"silent": now, "hold": None, "resumed": None})
                    self.log(t, "GCS silent")
                if due(18.0):
                    self.silent = False
                    self.log(t, "GCS back")
                if due(18.5):  # as PX4, the daemon does not resume OFFBOARD by itself: ask again
                    self.set_mode(m, "OFFBOARD")
                    if self.fallbacks:
                        self.fallbacks[-1]["resume_sent"] = now
                    self.log(t, "command OFFBOARD again")
                if due(22.0):
                    self.param(m, "ATC_K1", 3.0)
                    self.param(m, "ATC_K2", 3.0)
                if due(26.0):
                    self.param(m, "ATC_K1", 2.0)
                    self.param(m, "ATC_K2", 2.0)
                if due(28.0):
                    self.param(m, "ATC_LAW", 0.0)
                if due(29.0):
                    self.param(m, "ATC_LAW", 2.0)
                if due(30.0):
                    self.streaming = False
                    self.set_mode(m, "HOLD")
                    self.log(t, "command HOLD")
                if due(33.0) and t + 8.0 < duration:
                    sitl.kill()
                    kill_at = now
                    self.log(t, "SITL SIGKILL")
                    restart_at = now + 1.0
                if restart_at is not None and now >= restart_at:
                    sitl.close()
                    sitl = self.start_sitl()
                    self.log(t, "SITL restarted")
                    if self.failsafes:
                        self.failsafes[-1]["killed"] = kill_at
                        self.failsafes[-1]["restarted"] = now
                    restart_at = None
                if not self.silent and now >= next_hb:
                    next_hb = now + 1.0
                    m.mav.heartbeat_send(6, 8, 0, 0, 4)
                if self.streaming and not self.silent and now >= next_sp:
                    next_sp = now + 0.02
                    m.mav.set_attitude_target_send(int(t * 1000) & 0xFFFFFFFF, 1, 1, 0, _q(*self.setpoint),
                                                   0.0, 0.0, 0.0, 0.5)
                if a.flood_rate > 0 and 36.0 <= ct < 39.0:
                    if flood_start is None:
                        flood_start, flood_sent = now, 0
                        flood_addr = flood_addr or ("127.0.0.1", d.ready["gcs_local_port"])
                    while flood_sent < a.flood_rate * (now - flood_start):
                        flood_sock.sendto(flood_pkts[flood_sent % len(flood_pkts)], flood_addr)
                        flood_sent += 1
                    while True:
                        try:
                            flood_sock.recv(65535)
                        except (BlockingIOError, InterruptedError):
                            break
                elif flood_start is not None:
                    self.floods.append((flood_start, now, flood_sent))
                    self.log(t, f"flood of {flood_sent} datagrams over {now - flood_start:.2f} s")
                    flood_start = None
                self.read_gcs(m, now, t)
                if not d.alive():
                    raise RuntimeError("the daemon died:\n" + d.text()[-2000:])
                time.sleep(0.005)
            wall = time.monotonic() - t0
            rc = d.stop(20)
            src = sitl.stop()
            text = d.text()
            stats = final_stats(text)
            sitl_sessions.append(sitl_counters(sitl.text()))
        finally:
            flood_sock.close()
            self.harness.close()
            if sink is not None:
                sink.close()
        return self.report(stats, rc, src, wall, sitl_sessions[-1], sink, text)

    # -------------------------------------------------------------- figures
    def report(self, stats: dict, rc: int, src: int, wall: float, sc: dict, sink: LoopSink | None,
               text: str) -> dict:
        a = self.args
        loops = list(sink.docs) if sink is not None else []
        lat_p50 = [x["lateness_us"]["p50"] for x in loops]
        lat_p99 = [x["lateness_us"]["p99"] for x in loops]
        lat_max = [x["lateness_us"]["max"] for x in loops]
        cmp_p99 = [x["compute_us"]["p99"] for x in loops]
        fs = [f for f in self.failsafes if "killed" in f]
        detect = [f["detected"] - f["killed"] for f in fs]
        recover = [f["recovered"] - f["restarted"] for f in fs if f["recovered"] is not None]
        fb_hold = [f["hold"] - f["silent"] for f in self.fallbacks if f["hold"] is not None]
        fb_res = [f["resumed"] - f["resume_sent"] for f in self.fallbacks if f.get("resumed") is not None]
        cols = read_state(self.state)
        w = np.array([cols[k] for k in ("w1", "w2", "w3", "w4")])
        u = np.array([cols[f"torque_applied_{ax}"] for ax in ("roll", "pitch", "yaw")])
        t = np.array(cols["t"])
        n_kills = sum(1 for _, e in self.events if e == "SITL SIGKILL")
        flood_ticks = [(int(((t >= f0) & (t <= f1)).sum()), a.rate * (f1 - f0), n / (f1 - f0))
                       for f0, f1, n in self.floods]
        self.checks = {
            "daemon exit 0": rc == 0,
            "SITL exit 0": src == 0,
            "rotor speeds finite, in [0, 400] rad/s": bool(np.isfinite(w).all() and (w >= 0).all()
                                                           and (w <= 400).all()),
            "torques finite": bool(np.isfinite(u).all()),
            "record monotone in t": bool(np.all(np.diff(t) > 0)),
            "SITL: no non-finite / out-of-range command": sc.get("nonfinite_controls") == 0
            and sc.get("out_of_range_controls") == 0,
            "every SITL kill → failsafe → recovery": len(recover) == n_kills and len(detect) == n_kills,
            "every GCS silence → HOLD → OFFBOARD again": len(fb_hold) == len(self.fallbacks) == len(fb_res),
            "no handler errors": stats["counters"].get("gcs_handler_errors", 0) == 0,
        }
        res = resource_trend(self.resources)
        if res.get("rss_kb_per_min_second_half") is not None:
            # flat: no steady growth once the flight is under way (allocator noise is a few hundred kB)
            self.checks["daemon RSS flat (second half < 100 kB/min)"] = res["rss_kb_per_min_second_half"] < 100
            self.checks["daemon fds flat (never above the first sample + 2)"] = res["fds_max"] <= res["fds_first"] + 2
        sres = sitl_resource_trend(self.sitl_resources)
        if sres.get("instances", 0) >= 2:
            self.checks["SITL RSS flat (each instance's last sample within 2 MB of the first instance's)"] = \
                sres["rss_kb_last_max"] <= sres["rss_kb_last_first"] + 2048
            self.checks["SITL fds flat (never above the first sample + 2)"] = sres["fds_max"] <= sres["fds_first"] + 2
        tlog_msgs = None
        if a.check_tlog:
            from pymavlink import mavutil

            mlog = mavutil.mavlink_connection(str(self.tlog))
            tlog_msgs, bad = 0, 0
            while (msg := mlog.recv_msg()) is not None:
                tlog_msgs += 1
                bad += msg.get_type() == "BAD_DATA"
            self.checks["tlog parses to its end"] = bad == 0
        doc = {
            "minutes": a.minutes, "rate_hz": a.rate, "wall_s": wall,
            "ticks": stats["ticks"], "overruns": stats["overruns"],
            "ticks_per_s": stats["ticks"] / wall, "overruns_per_min": stats["overruns"] / (wall / 60.0),
            "lateness_us_final_window": stats["lateness_us"], "compute_us_final_window": stats["compute_us"],
            "lateness_us_1hz_windows": {"p50_median": _pct(lat_p50)["median"], "p99_max": max(lat_p99, default=None),
                                        "p99_median": _pct(lat_p99)["median"], "max": max(lat_max, default=None)},
            "compute_us_p99_median": _pct(cmp_p99)["median"], "loop_docs": len(loops),
            "counters": stats["counters"],
            "failsafes": len(self.failsafes), "sitl_kills": n_kills,
            "failsafe_detection_s": _pct(detect), "failsafe_recovery_s": _pct(recover),
            "gcs_silences": len(self.fallbacks), "setpoint_loss_to_hold_s": _pct(fb_hold),
            "setpoints_resumed_to_offboard_s": _pct(fb_res),
            "param_sets": self.param_sets, "param_values_seen": self.param_acks,
            "mode_acks": {str(k): self.mode_acks.count(k) for k in sorted(set(self.mode_acks))},
            "state_rows": len(t), "tlog_bytes": self.tlog.stat().st_size, "tlog_messages": tlog_msgs,
            "sitl_last_session": sc, "checks": self.checks,
            "setpoint_losses_logged": text.count("setpoint loss detected"),
            "daemon_resources": res, "sitl_resources": sres,
            "floods": [{"ticks": k, "nominal": round(nom), "datagrams_per_s": round(r)} for k, nom, r in flood_ticks],
        }
        return doc


def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.3f}" if abs(x) < 100 else f"{x:.0f}"
    return str(x)


def print_report(doc: dict) -> None:
    p = print
    p(f"attctl soak: {doc['minutes']:g} min real time at {doc['rate_hz']:g} Hz ({doc['wall_s']:.1f} s wall)")
    p(f"  ticks {doc['ticks']}  ({doc['ticks_per_s']:.1f}/s)   overruns {doc['overruns']} "
      f"({doc['overruns_per_min']:.1f}/min)")
    lw = doc["lateness_us_1hz_windows"]
    p(f"  lateness µs, 1 Hz windows of 4096 ticks: median p50 {_fmt(lw['p50_median'])}, median p99 "
      f"{_fmt(lw['p99_median'])}, worst p99 {_fmt(lw['p99_max'])}, max {_fmt(lw['max'])}  ({doc['loop_docs']} docs)")
    fl, fc = doc["lateness_us_final_window"], doc["compute_us_final_window"]
    p(f"  lateness µs, final window: p50 {fl['p50']:.0f}, p99 {fl['p99']:.0f}, max {fl['max']:.0f};  "
      f"compute µs: p50 {fc['p50']:.0f}, p99 {fc['p99']:.0f}, max {fc['max']:.0f}")
    p(f"  counters: {doc['counters']}")
    fd, fr = doc["failsafe_detection_s"], doc["failsafe_recovery_s"]
    p(f"  SITL kills {doc['sitl_kills']}, failsafes {doc['failsafes']}: detection (kill → CRITICAL) median "
      f"{_fmt(fd['median'])} s, max {_fmt(fd['max'])} s; recovery (restart → ACTIVE) median {_fmt(fr['median'])} s, "
      f"max {_fmt(fr['max'])} s")
    sh, sr = doc["setpoint_loss_to_hold_s"], doc["setpoints_resumed_to_offboard_s"]
    p(f"  GCS silences {doc['gcs_silences']}: silence → HOLD median {_fmt(sh['median'])} s (max {_fmt(sh['max'])}); "
      f"resume → OFFBOARD median {_fmt(sr['median'])} s (max {_fmt(sr['max'])})")
    p(f"  parameter sets {doc['param_sets']} (PARAM_VALUE seen {doc['param_values_seen']}), mode acks "
      f"{doc['mode_acks']}, state rows {doc['state_rows']}, tlog {doc['tlog_bytes'] / 1e6:.1f} MB"
      + (f" ({doc['tlog_messages']} messages)" if doc["tlog_messages"] is not None else ""))
    sc = doc["sitl_last_session"]
    p(f"  SITL (last session): steps {sc.get('steps')}, actuator_in {sc.get('actuator_in')}, nonfinite_controls "
      f"{sc.get('nonfinite_controls')}, out_of_range_controls {sc.get('out_of_range_controls')}, "
      f"command_timeouts {sc.get('command_timeouts')}")
    r = doc["daemon_resources"]
    if r:
        slope = r["rss_kb_per_min_second_half"]
        p(f"  daemon RSS kB first/last/max {r['rss_kb_first']}/{r['rss_kb_last']}/{r['rss_kb_max']} "
          f"(second half {_fmt(slope)} kB/min), fds first/last/min/max {r['fds_first']}/{r['fds_last']}/"
          f"{r['fds_min']}/{r['fds_max']} ({r['samples']} samples, every 5 s)")
    r = doc.get("sitl_resources")
    if r:
        p(f"  SITL RSS kB first {r['rss_kb_first']}, last of the first instance {r['rss_kb_last_first']}, last of "
          f"the others min/max {r['rss_kb_last_min']}/{r['rss_kb_last_max']}; fds first/min/max {r['fds_first']}/"
          f"{r['fds_min']}/{r['fds_max']} ({r['instances']} instances, {r['samples']} samples)")
    for f in doc["floods"]:
        p(f"  flood at {f['datagrams_per_s']}/s: {f['ticks']} ticks recorded of {f['nominal']} nominal")
    for k, v in doc["checks"].items():
        p(f"  [{'ok' if v else 'FAIL'}] {k}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="flight time, minutes (default 10)")
    ap.add_argument("--rate", type=float, default=250.0, help="daemon loop rate, Hz (default 250)")
    ap.add_argument("--out", help="directory for the logs, state record and tlog (default: a temporary one)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--flood-rate", type=float, default=0.0,
                    help="useless GCS datagrams/s during 36–39 s of each cycle (default 0 = no flood)")
    ap.add_argument("--check-tlog", action="store_true", help="parse the whole tlog at the end (slow)")
    ap.add_argument("-v", "--verbose", action="store_true", help="print events as they happen")
    args = ap.parse_args(argv)
    if args.minutes <= 0 or args.rate <= 0:
        ap.error("--minutes and --rate must be > 0")
    with tempfile.TemporaryDirectory(prefix="attctl-soak-") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        doc = Soak(args, out).run()
        print_report(doc)
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=2, default=str))
    return 0 if all(doc["checks"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
