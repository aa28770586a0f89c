"""`attctl demo`: the main job — the SITL and the daemon flying the paper's trajectories.

    attctl demo [--duration S] [--law NAME|all] [--realtime] [--out DIR] [--vehicles N]
                [--telemetry] [--gcs URL] [-c FILE] [--set KEY=VALUE]... [--sitl-set KEY=VALUE]...

What it does, per law flown (`--law all`: CBSC, SFTBSC, NFTBSC one after another):

1. picks free loopback UDP ports (bind port 0, close, use) for every vehicle i = 1..N: the SITL's
   port, and the targets of the daemon's GCS and offboard links (nobody listens there, so the demo
   never collides with a ground station or app on 14550/14540; `--gcs` points the GCS link at one);
2. starts `attctl sitl` (lockstep at speed `max`, stopping by itself at sim time = duration; or
   real time with `--realtime`) and `attctl run` (mode TRAJECTORY, auto-arm, state record in DIR,
   Zenoh telemetry only with `--telemetry`) as child processes, `sys.executable -m attctl ...`,
   each in its own session, with its stderr in DIR/logs/ (children also get SIGTERM if the demo
   dies: PR_SET_PDEATHSIG on Linux);
3. shows a live progress line on stderr by tailing the state records: sim time / duration,
   |z1| per axis (rad), ticks per wall second, saturated fraction;
4. stops both children when sim time ≥ duration (SIGINT, wait, SIGKILL), also on Ctrl-C or
   SIGTERM of the demo (exit 130, no process left behind). A child that exits early is a failure:
   its stderr tail is printed and the demo exits 1;
5. writes DIR/metrics.json in `attctl paper`'s shape — {"dt", "duration", "laws": {law: {"roll" |
   "pitch" | "yaw": {settle_time_s, iae, u_peak, du_peak, final_error}}}} from the recorded z1 (rad)
   and commanded torques u2..u4 (N·m) through `attctl.core.metrics.MetricsAccumulator` (the one metrics
   implementation), plus "runs" (wall time, ticks, sim/wall ratio, saturation) and, with several
   vehicles, "vehicles" {sysid: {law: ...}} ("laws" is then vehicle 1's) — the plots attitude.png
   (attitude vs reference), errors.png (z1), torques.png (commanded vs applied), rotors.png
   (Ω1..Ω4), and prints the summary table.

Time in the records and metrics is the trajectory time t − t_arm (s): sim time in lockstep, the
daemon's monotonic control clock in real time. This module never imports `sitl/`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from attctl.config import AttctlConfig, ConfigError, load_config
from attctl.core.laws import LAW_LABELS, LAW_NAMES
from attctl.core.metrics import CHANNELS, METRIC_NAMES, MetricsAccumulator

#: Columns read back from the daemon's state record (attctl.service.STATE_HEADER).
COLUMNS = ("t", "armed", "roll", "pitch", "yaw", "ref_roll", "ref_pitch", "ref_yaw", "z1_roll", "z1_pitch",
           "z1_yaw", "u2_cmd", "u3_cmd", "u4_cmd", "u2", "u3", "u4", "w1", "w2", "w3", "w4", "saturated")
#: Wall seconds allowed for the first state row (both processes up and talking).
CONNECT_TIMEOUT = 30.0
#: Wall seconds without a new state row before the run counts as stalled.
STALL_TIMEOUT = 15.0
#: New ports tried when a SITL finds its port taken at start-up (the free-port probe is racy).
PORT_RETRIES = 3
#: Wall seconds a child gets to stop after SIGINT before it is killed.
STOP_GRACE = 1.2


class DemoError(RuntimeError):
    """A failure of the demo; the message says what and where to look. Exit `code`: 1 at run time,
    2 when a child refused its configuration at start-up (e.g. a bad --sitl-set key)."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


# ---------------------------------------------------------------------------- processes


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (bind port 0, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pdeathsig_preexec():
    """A preexec_fn giving the child SIGTERM when the demo dies (Linux); None elsewhere."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def preexec() -> None:
        prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the demo already died between fork and prctl
            os._exit(1)

    return preexec


@dataclass
class Child:
    """One child process (`attctl sitl` or `attctl run`) with its stderr in a log file."""

    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None

    def start(self) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        _Signals.enter()  # a Ctrl-C now must not lose the Popen object (the child would be orphaned)
        try:
            with open(self.log_path, "wb") as log:
                self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=log,
                                             stderr=subprocess.STDOUT, start_new_session=True,
                                             preexec_fn=_pdeathsig_preexec())
        finally:
            _Signals.leave()

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def exited(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def tail(self, n: int = 15) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return "(no output)"
        return "\n".join("    " + ln for ln in lines[-n:]) or "    (no output)"

    def signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass
            except PermissionError:
                self.proc.send_signal(sig)


def stop_children(children: Sequence[Child], grace: float = STOP_GRACE) -> None:
    """SIGINT to every child still running, wait up to `grace` s, then SIGKILL and reap."""
    for c in children:
        c.signal(signal.SIGINT)
    deadline = time.monotonic() + grace
    for c in children:
        if c.proc is None:
            continue
        with contextlib.suppress(subprocess.TimeoutExpired):
            c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
    for c in children:
        if c.proc is not None and c.proc.poll() is None:
            c.signal(signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=2.0)


class Interrupted(Exception):
    """SIGINT/SIGTERM/SIGHUP received by the demo."""


class _Signals:
    """While `critical` (starting or stopping children) a signal is held in `pending`, not raised."""

    critical = False
    pending: str | None = None

    @classmethod
    def handler(cls, signum: int, _frame) -> None:
        name = signal.Signals(signum).name
        if cls.critical:
            cls.pending = cls.pending or name
            return
        raise Interrupted(name)

    @classmethod
    def enter(cls) -> None:
        cls.critical = True

    @classmethod
    def leave(cls) -> None:
        cls.critical = False
        if cls.pending:
            name, cls.pending = cls.pending, None
            raise Interrupted(name)


# ---------------------------------------------------------------------------- state record tail


@dataclass
class RecordTail:
    """Follows a growing state record: newest row, row count, saturated count, trajectory time."""

    path: Path
    pos: int = 0
    partial: bytes = b""
    idx: dict[str, int] = field(default_factory=dict)
    rows: int = 0
    sat: int = 0
    t0: float | None = None
    last: list[str] | None = None
    first_wall: float | None = None  # monotonic s when the first rows were seen

    def poll(self) -> int:
        """Read what was appended; returns the number of new complete rows."""
        try:
            with open(self.path, "rb") as f:
                f.seek(self.pos)
                data = f.read()
        except OSError:
            return 0
        if not data:
            return 0
        self.pos += len(data)
        data = self.partial + data
        cut = data.rfind(b"\n")
        if cut < 0:
            self.partial = data
            return 0
        body, self.partial = data[:cut + 1], data[cut + 1:]
        lines = body.decode(errors="replace").splitlines()
        if not self.idx and lines:
            self.idx = {name: i for i, name in enumerate(lines[0].split(","))}
            lines = lines[1:]
        width = len(self.idx)
        new = [r for r in (ln.split(",") for ln in lines if ln) if len(r) == width]  # whole rows only
        if not new:
            return 0
        ia, isat = self.idx.get("armed", 2), self.idx.get("saturated", -1)
        if self.t0 is None:
            for r in new:
                if r[ia] == "1":
                    self.t0 = float(r[0])
                    break
        self.rows += len(new)
        self.sat += sum(r[isat] == "1" for r in new)
        if self.first_wall is None:
            self.first_wall = time.monotonic()
        self.last = new[-1]
        return len(new)

    def sim_time(self) -> float:
        """Trajectory time of the newest row (s since arming), 0 before arming."""
        if self.last is None or self.t0 is None:
            return 0.0
        return float(self.last[0]) - self.t0

    def z1(self) -> list[float]:
        if self.last is None or not self.idx:
            return [math.nan] * 3
        return [abs(float(self.last[self.idx[f"z1_{ch}"]])) for ch in CHANNELS]


def load_record(path: Path) -> dict[str, np.ndarray]:
    """The state record as arrays by column name (COLUMNS), every row."""
    with open(path) as f:
        header = f.readline().strip().split(",")
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise DemoError(f"state record {path}: columns missing: {', '.join(missing)}")
    cols = [header.index(c) for c in COLUMNS]
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=cols, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(COLUMNS)}


# ---------------------------------------------------------------------------- one flight


@dataclass
class Vehicle:
    """One SITL + daemon pair: MAVLink system id, ports and files."""

    sysid: int
    law: str
    sim_port: int
    record: Path
    sitl: Child
    daemon: Child
    tail: RecordTail
    done: bool = False
    start_wall: float = 0.0
    end_wall: float | None = None


@dataclass
class Flight:
    """What one law's flight produced, per vehicle."""

    law: str
    records: dict[int, dict[str, np.ndarray]]
    wall: dict[int, float]


def _sets(pairs: Sequence[tuple[str, object]]) -> list[str]:
    out: list[str] = []
    for k, v in pairs:
        out += ["--set", f"{k}={v}"]
    return out


def build_vehicle(args: argparse.Namespace, law: str, sysid: int, out: Path, wall_limit: float) -> Vehicle:
    """The two command lines of vehicle `sysid` on freshly picked free loopback ports."""
    n = args.vehicles
    suffix = f"{law}" if n == 1 else f"{law}_v{sysid}"
    record = out / f"state_{suffix}.csv"
    sim_port = free_udp_port()
    py = [sys.executable, "-m", "attctl"]
    sitl_sets: list[tuple[str, object]] = [("sim.port", sim_port), ("sim.sysid", sysid), ("sim.status_period", 0),
                                           ("sim.dt", repr(1.0 / args.rate_hz))]  # = the control period
    if args.realtime:
        sitl_sets += [("sim.mode", "realtime"), ("sim.speed", "1.0")]
    else:
        sitl_sets += [("sim.mode", "lockstep"), ("sim.speed", "max"), ("sim.duration", args.duration)]
    sitl_argv = py + ["sitl"] + _sets(sitl_sets)
    for item in args.sitl_set:
        sitl_argv += ["--set", item]

    gcs = args.gcs if (args.gcs and sysid == 1) else f"udpout:127.0.0.1:{free_udp_port()}"
    daemon_argv = py + ["run"]
    if args.config:
        daemon_argv += ["-c", str(args.config)]
    daemon_argv += _sets([("mode", "TRAJECTORY"), ("safety.auto_arm", "true")])
    for item in args.set:
        daemon_argv += ["--set", item]
    tele: list[tuple[str, object]] = [("telemetry.enabled", "true" if args.telemetry else "false")]
    if args.telemetry and sysid > 1:  # vehicle 1 listens on tcp/127.0.0.1:7447, the others connect to it
        tele += [("telemetry.listen", "[]"), ("telemetry.connect", "[tcp/127.0.0.1:7447]")]
    daemon_argv += _sets([
        ("controller.law", law),
        ("controller.lockstep", "false" if args.realtime else "true"),
        ("links.sysid", sysid),
        ("links.sim", f"udpout:127.0.0.1:{sim_port}"),
        ("links.gcs", gcs),
        ("links.gcs_local_port", 0),
        ("links.offboard", f"udpout:127.0.0.1:{free_udp_port()}"),
        ("links.offboard_local_port", 0),
        ("record.state_file", record),
        *tele,
    ])
    daemon_argv += ["--duration", f"{wall_limit + 10.0:g}"]  # stops by itself even if orphaned
    logs = out / "logs"
    return Vehicle(sysid, law, sim_port, record,
                   Child(f"attctl sitl (vehicle {sysid})", sitl_argv, logs / f"sitl_{suffix}.log"),
                   Child(f"attctl run (vehicle {sysid})", daemon_argv, logs / f"run_{suffix}.log"),
                   RecordTail(record))


class Progress:
    """The live progress line on stderr ('\\r'-updated on a terminal, a line every 2 s otherwise)."""

    def __init__(self, stream=sys.stderr) -> None:
        self.stream = stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.period = 0.2 if self.tty else 2.0
        self.next = 0.0
        self.prev_rows = 0
        self.prev_wall = time.monotonic()
        self.rate = 0.0
        self.width = 0

    def update(self, law: str, vehicles: Sequence[Vehicle], duration: float, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now < self.next:
            return
        self.next = now + self.period
        rows = sum(v.tail.rows for v in vehicles)
        firsts = [v.tail.first_wall for v in vehicles if v.tail.first_wall is not None]
        if force and firsts and now > min(firsts):  # the final line: the average over the flight
            self.rate = rows / (now - min(firsts))
        elif now > self.prev_wall:
            self.rate = (rows - self.prev_rows) / (now - self.prev_wall)
        self.prev_rows, self.prev_wall = rows, now
        t = min(min(v.tail.sim_time(), duration) for v in vehicles)
        zs = [v.tail.z1() for v in vehicles if v.tail.last is not None]
        z = [f"{max(col):.4f}" for col in zip(*zs, strict=True)] if zs else ["-"] * 3
        sat = sum(v.tail.sat for v in vehicles) / max(rows, 1)
        many = f" x{len(vehicles)}" if len(vehicles) > 1 else ""
        line = (f"{law.upper()}{many}  sim {t:6.2f}/{duration:g} s  |z1| roll {z[0]} pitch {z[1]} "
                f"yaw {z[2]} rad  {self.rate:6.0f} ticks/s  saturated {100 * sat:5.1f}%")
        if self.tty:
            pad = max(0, self.width - len(line))
            self.stream.write("\r" + line + " " * pad)
            self.width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def finish(self) -> None:
        if self.tty and self.width:
            self.stream.write("\n")
            self.stream.flush()
            self.width = 0


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError:
        return b""


def _fail(child: Child, why: str, code: int = 1) -> DemoError:
    return DemoError(f"{child.name} {why}; last lines of {child.log_path}:\n{child.tail()}", code)


def fly(args: argparse.Namespace, law: str, out: Path, wall_limit: float) -> Flight:
    """Fly one law on every vehicle at once; returns the records. Children never outlive this."""
    vehicles = [build_vehicle(args, law, i, out, wall_limit) for i in range(1, args.vehicles + 1)]
    children = [c for v in vehicles for c in (v.sitl, v.daemon)]
    progress = Progress()
    dt = 1.0 / args.rate_hz
    try:
        for v in vehicles:
            v.record.unlink(missing_ok=True)
            v.sitl.start()
        # Let the SITLs bind before the daemons send to them (they would also find each other later,
        # through the daemon's 1 Hz heartbeat on the sim link). A port taken by someone else between
        # our probe and the SITL's bind (another program picking free ports too): new ports, again.
        bound_by = time.monotonic() + 10.0
        pending = list(vehicles)
        retries = {v.sysid: 0 for v in vehicles}
        while pending and time.monotonic() < bound_by:
            for v in list(pending):
                rc = v.sitl.exited()
                log = _read_bytes(v.sitl.log_path)
                if rc == 2 and b"in use" in log and retries[v.sysid] < PORT_RETRIES:
                    retries[v.sysid] += 1
                    nv = build_vehicle(args, law, v.sysid, out, wall_limit)
                    vehicles[vehicles.index(v)] = nv
                    pending[pending.index(v)] = nv
                    children += [nv.sitl, nv.daemon]
                    nv.sitl.start()
                elif rc is not None:  # 2 = its config or port was refused: a usage error for us too
                    raise _fail(v.sitl, f"exited at start-up with code {rc}", 2 if rc == 2 else 1)
                elif b"listening" in log:
                    pending.remove(v)
            time.sleep(0.02)
        for v in vehicles:
            v.daemon.start()
            v.start_wall = time.monotonic()
        pids = ", ".join(f"{c.name} pid {c.pid}" for v in vehicles for c in (v.sitl, v.daemon))
        print(f"attctl demo: flying {LAW_LABELS[law]} for {args.duration:g} s "
              f"({'real time' if args.realtime else 'lockstep, as fast as possible'}): {pids}",
              file=sys.stderr, flush=True)
        start = time.monotonic()
        last_growth = {v.sysid: start for v in vehicles}
        while True:
            now = time.monotonic()
            for v in vehicles:
                if v.done:
                    continue
                if v.tail.poll():
                    last_growth[v.sysid] = now
                reached = v.tail.t0 is not None and v.tail.sim_time() >= args.duration - 0.5 * dt
                sitl_rc, run_rc = v.sitl.exited(), v.daemon.exited()
                if run_rc is not None:
                    raise _fail(v.daemon, f"exited early with code {run_rc} at sim time {v.tail.sim_time():.3f} s")
                if sitl_rc is not None and not (sitl_rc == 0 and not args.realtime):
                    raise _fail(v.sitl, f"exited early with code {sitl_rc} at sim time {v.tail.sim_time():.3f} s")
                if reached or sitl_rc == 0:  # lockstep: the SITL stops by itself at sim.duration
                    v.done = True
                    v.end_wall = time.monotonic()
                    _Signals.enter()
                    try:
                        stop_children([v.daemon, v.sitl])
                    finally:
                        _Signals.leave()
                    continue
                if v.tail.rows == 0 and now - start > CONNECT_TIMEOUT:
                    raise DemoError(f"vehicle {v.sysid}: no state recorded after {CONNECT_TIMEOUT:g} s: the daemon "
                                    f"and the SITL (udp 127.0.0.1:{v.sim_port}) are not talking.\n"
                                    f"  {v.sitl.name}:\n{v.sitl.tail()}\n  {v.daemon.name}:\n{v.daemon.tail()}")
                if v.tail.rows and now - last_growth[v.sysid] > STALL_TIMEOUT:
                    raise DemoError(f"vehicle {v.sysid}: the state record stopped growing at sim time "
                                    f"{v.tail.sim_time():.3f} s.\n  {v.sitl.name}:\n{v.sitl.tail()}\n"
                                    f"  {v.daemon.name}:\n{v.daemon.tail()}")
                if now - start > wall_limit:
                    raise DemoError(f"vehicle {v.sysid}: not done after {wall_limit:g} s of wall time "
                                    f"(sim time {v.tail.sim_time():.3f} s); is the machine overloaded?")
            progress.update(law, vehicles, args.duration)
            if all(v.done for v in vehicles):
                break
            time.sleep(0.05)
        progress.update(law, vehicles, args.duration, force=True)
    finally:
        _Signals.enter()  # no second Ctrl-C in the middle of the clean-up
        try:
            progress.finish()
            stop_children(children)
        finally:
            _Signals.critical = False
    records: dict[int, dict[str, np.ndarray]] = {}
    for v in vehicles:
        rc = v.daemon.exited()
        if rc not in (0, None):
            raise _fail(v.daemon, f"stopped with code {rc}")
        if not v.record.exists():
            raise _fail(v.daemon, f"wrote no state record {v.record}")
        rec = load_record(v.record)
        armed = np.flatnonzero(rec["armed"] > 0.5)
        if armed.size == 0:
            raise _fail(v.daemon, "never armed")
        rec = {k: a[armed[0]:] for k, a in rec.items()}
        rec["t"] = rec["t"] - rec["t"][0]
        keep = rec["t"] < args.duration - 0.5 * dt
        records[v.sysid] = {k: a[keep] for k, a in rec.items()}
        if records[v.sysid]["t"].size < 2:
            raise _fail(v.daemon, "recorded fewer than two armed ticks")
    wall = {v.sysid: (v.end_wall or time.monotonic()) - (v.tail.first_wall or v.start_wall) for v in vehicles}
    return Flight(law, records, wall)


# ---------------------------------------------------------------------------- metrics, plots, summary


def record_metrics(rec: dict[str, np.ndarray], dt: float, duration: float) -> tuple[dict, dict]:
    """(per-axis metrics as in `attctl paper`, saturation) of one recorded flight.

    z1 (rad) and the commanded torques u2..u4 (N·m, the law's output, as in the paper) go through
    MetricsAccumulator sample by sample at their recorded times t (s since arming)."""
    acc = MetricsAccumulator(dt, duration)
    z1 = np.column_stack([rec[f"z1_{ch}"] for ch in CHANNELS])
    u = np.column_stack([rec["u2_cmd"], rec["u3_cmd"], rec["u4_cmd"]])
    sat = rec["saturated"] > 0.5
    for k in range(len(rec["t"])):
        acc.update(z1[k], u[k], float(rec["t"][k]), saturated=np.asarray(sat[k]))
    s = acc.saturation()
    return acc.as_json(), {"sat_frac": float(s["sat_frac"]), "sat_max_s": float(s["sat_max_s"])}


def metrics_document(flights: Sequence[Flight], dt: float, duration: float, realtime: bool) -> dict:
    """metrics.json: {"dt", "duration", "laws": {law: {axis: {...}}}, "runs", ["vehicles"]}."""
    laws: dict[str, dict] = {}
    runs: dict[str, dict] = {}
    per_vehicle: dict[str, dict[str, dict]] = {}
    for fl in flights:
        run_v: dict[str, dict] = {}
        for sysid, rec in fl.records.items():
            m, sat = record_metrics(rec, dt, duration)
            per_vehicle.setdefault(str(sysid), {})[fl.law] = m
            if sysid == 1:
                laws[fl.law] = m
            wall = fl.wall[sysid]
            sim = float(rec["t"][-1] + dt)
            run_v[str(sysid)] = {"sim_s": sim, "wall_s": wall, "ticks": int(rec["t"].size),
                                 "sim_wall_ratio": sim / wall if wall > 0 else None, **sat}
        runs[fl.law] = run_v["1"] if len(run_v) == 1 else {"vehicles": run_v}
    doc: dict = {"dt": float(dt), "duration": float(duration), "laws": laws,
                 "runs": runs, "mode": "realtime" if realtime else "lockstep"}
    if len(per_vehicle) > 1:
        doc["vehicles"] = per_vehicle
    return doc


def summary_table(doc: dict) -> str:
    """The metrics as a plain-text table (one line per law and axis, per vehicle if several)."""
    head = (f"{'vehicle':>7} {'law':<7} {'axis':<5} {'settle (s)':>10} {'IAE (rad·s)':>11} {'|u| peak (N·m)':>14} "
            f"{'|du/dt| peak':>12} {'final |z1| (rad)':>16}")
    lines = [f"attctl demo — {doc['mode']}, dt = {doc['dt']:g} s, horizon = {doc['duration']:g} s", head,
             "-" * len(head)]
    per = doc.get("vehicles") or {"1": doc["laws"]}
    for sysid, laws in per.items():
        for law, axes in laws.items():
            for ch in CHANNELS:
                m = axes[ch]
                st = "never" if m["settle_time_s"] is None else f"{m['settle_time_s']:.3f}"
                lines.append(f"{sysid:>7} {law.upper():<7} {ch:<5} {st:>10} {m['iae']:>11.4f} {m['u_peak']:>14.4g} "
                             f"{m['du_peak']:>12.4g} {m['final_error']:>16.2e}")
    lines.append("")
    for law, r in doc["runs"].items():
        for sysid, rv in (r["vehicles"].items() if "vehicles" in r else [("1", r)]):
            ratio = rv["sim_wall_ratio"]
            lines.append(f"{law.upper()} vehicle {sysid}: {rv['ticks']} ticks, sim {rv['sim_s']:.3f} s in "
                         f"{rv['wall_s']:.2f} s wall (sim/wall {ratio:.2f}), saturated "
                         f"{100 * rv['sat_frac']:.1f}% (longest {rv['sat_max_s']:.3f} s)")
    return "\n".join(lines)


def plot_flights(flights: Sequence[Flight], out: Path, rotor_speed_max: float) -> list[Path]:
    """attitude.png, errors.png, torques.png, rotors.png of vehicle 1, the laws overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"cbsc": "C0", "sftbsc": "C3", "nftbsc": "C1"}
    files: list[Path] = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=100)
        plt.close(fig)
        files.append(p)

    def axes3(title: str, ylabel: str):
        fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        fig.suptitle(title)
        for ax, ch in zip(axs, CHANNELS, strict=True):
            ax.set_ylabel(f"{ch} {ylabel}")
            ax.grid(True, alpha=0.3)
        axs[-1].set_xlabel("t (s)")
        return fig, axs

    fig, axs = axes3("Attitude vs reference (closed loop over MAVLink, vehicle 1)", "(rad)")
    for n, fl in enumerate(flights):
        r = fl.records[1]
        for i, ch in enumerate(CHANNELS):
            if n == 0:
                axs[i].plot(r["t"], np.unwrap(r[f"ref_{ch}"]), "k--", lw=1.2, label="reference")
            axs[i].plot(r["t"], np.unwrap(r[ch]), color=colors[fl.law], label=LAW_LABELS[fl.law])
    axs[0].legend(loc="best", fontsize=8)
    save(fig, "attitude.png")

    fig, axs = axes3("Tracking error z1 = ξ − ξ_d", "z1 (rad)")
    for fl in flights:
        r = fl.records[1]
        for i, ch in enumerate(CHANNELS):
            axs[i].plot(r["t"], r[f"z1_{ch}"], color=colors[fl.law], label=LAW_LABELS[fl.law])
    axs[0].legend(loc="best", fontsize=8)
    save(fig, "errors.png")

    fig, axs = axes3("Torques: commanded by the law (solid) vs applied after allocation (dashed)", "(N·m)")
    for fl in flights:
        r = fl.records[1]
        for i, (ch, col) in enumerate(zip(CHANNELS, ("u2", "u3", "u4"), strict=True)):
            axs[i].plot(r["t"], r[f"{col}_cmd"], color=colors[fl.law], lw=1.2, label=f"{LAW_LABELS[fl.law]} cmd")
            axs[i].plot(r["t"], r[col], color=colors[fl.law], lw=1.0, ls="--", alpha=0.8,
                        label=f"{LAW_LABELS[fl.law]} applied")
            axs[i].set_ylabel(f"{col} {ch} (N·m)")
    axs[0].legend(loc="best", fontsize=7)
    save(fig, "torques.png")

    fig, axs = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    fig.suptitle("Rotor speeds (eq. 4 allocation)")
    for fl in flights:
        r = fl.records[1]
        for j in range(4):
            axs[j].plot(r["t"], r[f"w{j + 1}"], color=colors[fl.law], label=LAW_LABELS[fl.law])
    for j in range(4):
        axs[j].axhline(rotor_speed_max, color="k", lw=0.8, ls=":")
        axs[j].set_ylabel(f"Ω{j + 1} (rad/s)")
        axs[j].grid(True, alpha=0.3)
    axs[0].legend(loc="best", fontsize=8)
    axs[-1].set_xlabel("t (s)")
    save(fig, "rotors.png")
    return files


# ---------------------------------------------------------------------------- container health check


def _pid1_argv() -> list[str]:
    try:
        raw = Path("/proc/1/cmdline").read_bytes()
    except OSError:
        return []
    return [a.decode(errors="replace") for a in raw.split(b"\0") if a]


def healthcheck(port: int | None = None, timeout: float = 3.0) -> int:
    """The Dockerfile's HEALTHCHECK: 0 healthy, 1 not.

    When the container runs the daemon (`attctl run` as PID 1, or `port` given), send a MAVLink
    HEARTBEAT to its GCS link's local UDP port on 127.0.0.1 (`links.gcs_local_port`, default
    18570, from PID 1's `-c FILE` and `--set` arguments) and wait up to `timeout` s for the daemon's
    HEARTBEAT (it answers whoever talks to it, 1 Hz). Any other command (demo, sitl): healthy while
    it runs."""
    if port is None:
        argv = _pid1_argv()
        if "run" not in argv:
            return 0
        p = argparse.ArgumentParser(add_help=False)
        p.add_argument("-c", "--config")
        p.add_argument("--set", action="append", default=[])
        known, _ = p.parse_known_args(argv[argv.index("run") + 1:])
        try:
            port = load_config(AttctlConfig, known.config, known.set).links.gcs_local_port
        except ConfigError:
            return 1
        if port == 0:
            return 0  # an ephemeral port cannot be probed
    from attctl.mavlink_io import MAV, MavCodec

    codec = MavCodec(255, 190)
    hb = codec.encode("heartbeat", MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE)
    deadline = time.monotonic() + timeout
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        next_send = 0.0
        while (now := time.monotonic()) < deadline:
            if now >= next_send:
                with contextlib.suppress(OSError):
                    s.sendto(hb, ("127.0.0.1", port))
                next_send = now + 0.5
            s.settimeout(max(0.01, min(deadline, next_send) - now))
            try:
                data, _ = s.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            if any(m.get_type() == "HEARTBEAT" for m in codec.decode(data)):
                return 0
    return 1


# ---------------------------------------------------------------------------- command line


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="attctl demo",
        description="The main job: starts `attctl sitl` and `attctl run` on free loopback ports, flies the paper's "
                    "trajectories (mode TRAJECTORY) over MAVLink, shows live progress, writes plots and "
                    "metrics.json.")
    p.add_argument("--duration", type=float, default=20.0, help="sim time to fly per law, s (default 20)")
    p.add_argument("--law", default="nftbsc", choices=(*LAW_NAMES, "all"),
                   help="control law, or 'all' for the three one after another (default nftbsc)")
    p.add_argument("--realtime", action="store_true",
                   help="SITL in real time and the daemon on its own fixed-rate clock (default: lockstep, "
                        "as fast as possible)")
    p.add_argument("--out", default="demo-out", help="output directory (default demo-out/)")
    p.add_argument("--vehicles", type=int, default=1, help="SITL + daemon pairs flying at once, sysid 1..N")
    p.add_argument("--telemetry", action="store_true",
                   help="Zenoh telemetry on (vehicle 1 listens on tcp/127.0.0.1:7447, the others connect to it)")
    p.add_argument("--gcs", metavar="URL",
                   help="point vehicle 1's GCS link here, e.g. udpout:127.0.0.1:14550 to watch the demo in "
                        "QGroundControl (default: a free port nobody listens on)")
    p.add_argument("-c", "--config", help="controller config YAML for the daemons (gains, airframe)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a daemon config key, e.g. --set controller.k1=3")
    p.add_argument("--sitl-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a SITL config key, e.g. --sitl-set faults.noise.angle_std=[0.01,0.01,0.01]")
    p.add_argument("--no-plots", action="store_true", help="write metrics.json only")
    return p


def _check_args(args: argparse.Namespace) -> AttctlConfig:
    if not (0.5 <= args.duration <= 600.0) or not math.isfinite(args.duration):
        raise ConfigError(f"--duration: {args.duration:g} out of range [0.5, 600] s")
    if not (1 <= args.vehicles <= 16):
        raise ConfigError(f"--vehicles: {args.vehicles} out of range [1, 16]")
    if args.gcs:
        from attctl.mavlink_io import parse_connection

        try:
            ep = parse_connection(args.gcs)
        except ValueError as exc:
            raise ConfigError(f"--gcs: {exc}") from exc
        if ep.host not in ("127.0.0.1", "localhost", "::1"):
            raise ConfigError(f"--gcs: {args.gcs!r}: the demo talks to loopback only (127.0.0.1)")
    # The daemon's config as the demo will run it: errors here name the key, before anything starts.
    cfg = load_config(AttctlConfig, args.config, ["mode=TRAJECTORY", *args.set])
    if args.sitl_set:
        for item in args.sitl_set:
            if "=" not in item:
                raise ConfigError(f"--sitl-set {item!r}: expected KEY=VALUE")
    return cfg


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    cfg = _check_args(args)  # ConfigError → exit 2 (attctl.cli)
    args.rate_hz = cfg.controller.rate_hz
    dt = 1.0 / args.rate_hz
    plots = not args.no_plots
    if plots:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("attctl demo: matplotlib is needed for the plots: pip install 'attctl[plot]' "
                  "(or run with --no-plots)", file=sys.stderr)
            return 1
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"attctl demo: cannot create --out {out}: {exc}", file=sys.stderr)
        return 1
    laws = list(LAW_NAMES) if args.law == "all" else [args.law]
    per_sim_s = 1.0 if args.realtime else 10.0  # generous wall seconds per sim second (lockstep is faster)
    wall_limit = 60.0 + args.duration * per_sim_s * max(1.0, args.vehicles / 2)

    handlers = {s: signal.signal(s, _Signals.handler) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    t_start = time.monotonic()
    try:
        flights = [fly(args, law, out, wall_limit) for law in laws]
    except Interrupted as exc:
        _Signals.pending = None
        print(f"\nattctl demo: interrupted ({exc}): SITL and daemon stopped", file=sys.stderr)
        return 130
    except DemoError as exc:
        print(f"\nattctl demo: {exc}", file=sys.stderr)
        return exc.code
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    wall_total = time.monotonic() - t_start

    doc = metrics_document(flights, dt, args.duration, args.realtime)
    doc["wall_s"] = wall_total
    (out / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    files = [out / "metrics.json"]
    if plots:
        files += plot_flights(flights, out, cfg.airframe.rotor_speed_max)
    print(summary_table(doc))
    print("wrote " + ", ".join(str(f) for f in files) + f" (state records and logs in {out})")
    return 0


__all__ = ["main", "healthcheck", "metrics_document", "record_metrics", "load_record", "free_udp_port", "METRIC_NAMES"]
