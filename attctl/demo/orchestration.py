"""Flying one law: the SITL and daemon of every vehicle started through attctl.procs, watched
(live progress from the state records) and always stopped; Ctrl-C / SIGTERM handling.

Ports: each SITL binds an OS-chosen port (`sim.port=0`) and reports it on its ready line; the daemon
is then pointed at it. The daemon's GCS and offboard links send to UDP sockets the demo binds and
keeps open for the flight (nobody reads them, so the demo never disturbs a ground station or an app
on 14550/14540; `--gcs` points vehicle 1's GCS link elsewhere); its own local ports are OS-chosen.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TextIO

import numpy as np

from attctl import procs
from attctl.core.registry import LAW_LABELS
from attctl.demo.recording import Flight, RecordTail, load_record

#: Wall seconds allowed for the first state row (both processes up and talking).
CONNECT_TIMEOUT = 30.0
#: Wall seconds without a new state row before the run counts as stalled.
STALL_TIMEOUT = 15.0
#: Wall seconds a child gets to print its ready line (several demos may be starting at once).
READY_TIMEOUT = 60.0
#: Wall seconds a child gets to stop after SIGINT before it is killed.
STOP_GRACE = 1.2


class DemoError(RuntimeError):
    """A failure of the demo; the message says what and where to look. Exit `code`: 1 at run time,
    2 when a child refused its configuration at start-up (e.g. a bad --sitl-set key)."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


class Interrupted(Exception):
    """SIGINT/SIGTERM/SIGHUP received by the demo."""


class SignalGate:
    """The demo's signal handler. While `critical` (starting or stopping children) a signal is held in
    `pending`, not raised, so that a Ctrl-C never loses a Popen object (the child would be orphaned)."""

    critical = False
    pending: str | None = None
    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    @classmethod
    def handler(cls, signum: int, _frame: FrameType | None) -> None:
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

    @classmethod
    @contextlib.contextmanager
    def held(cls) -> Iterator[None]:
        """Signals held for the duration; one that came meanwhile is raised on leaving."""
        cls.enter()
        try:
            yield
        finally:
            cls.leave()

    @classmethod
    @contextlib.contextmanager
    def installed(cls) -> Iterator[None]:
        """The handler installed for SIGINT, SIGTERM, SIGHUP; the previous ones restored afterwards."""
        previous = {s: signal.signal(s, cls.handler) for s in cls.SIGNALS}
        try:
            yield
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
            cls.critical, cls.pending = False, None


@dataclass
class VehiclePair:
    """One SITL + daemon pair: MAVLink system id, files, the two children."""

    sysid: int
    law: str
    record: Path
    sitl: procs.Child
    tail: RecordTail
    daemon: procs.Child | None = None
    sim_port: int = 0
    done: bool = False
    start_wall: float = 0.0
    end_wall: float | None = None


def _suffix(args: argparse.Namespace, law: str, sysid: int) -> str:
    return law if args.vehicles == 1 else f"{law}_v{sysid}"


#: `--plant rotorpy`: RotorPy's step (s): PX4's Gazebo rate; over PX4's interface the daemon's period follows it.
ROTORPY_DT = 0.004


def rotorpy_child(args: argparse.Namespace, law: str, sysid: int, out: Path) -> procs.Child:
    """RotorPy's PX4Multirotor (`python -m sitl.rotorpy_plant`, aerodynamics and motor lag on) on an OS-chosen TCP
    port, from the paper's x(0), for `--duration` s of sim time; each answer waited for up to 1 s (strict
    lockstep: the figures do not depend on the machine's load; RotorPy's own wait is 10 ms)."""
    from sitl.plant import PAPER_X0

    x0 = [f"{v:.6f}" for v in PAPER_X0]
    argv = procs.python_argv("sitl.rotorpy_plant", "--port", "0", "--dt", repr(ROTORPY_DT),
                             "--duration", f"{args.duration:g}", "--attitude", *x0[:3], "--rates", *x0[3:],
                             "--answer-timeout", "1", "--give-up", f"{STALL_TIMEOUT:g}")
    return procs.Child(f"RotorPy plant (vehicle {sysid})", argv, out / "logs" / f"sitl_{_suffix(args, law, sysid)}.log")


def sitl_child(args: argparse.Namespace, law: str, sysid: int, out: Path) -> procs.Child:
    """`attctl sitl` of vehicle `sysid` on an OS-chosen port, stepping at the control period, from the paper's
    initial state (section IV: the trajectories the demo flies start there; the SITL's own default is at rest).
    With `--plant rotorpy`: RotorPy's plant instead (`rotorpy_child`)."""
    if getattr(args, "plant", "attctl") == "rotorpy":
        return rotorpy_child(args, law, sysid, out)
    sets: list[tuple[str, object]] = [("sim.port", 0), ("sim.sysid", sysid), ("sim.status_period", 0),
                                      ("sim.dt", repr(1.0 / args.rate_hz)),  # = the control period
                                      ("initial.preset", "paper")]
    if args.realtime:
        sets += [("sim.mode", "realtime"), ("sim.speed", "1.0")]
    else:
        sets += [("sim.mode", "lockstep"), ("sim.speed", "max"), ("sim.duration", args.duration)]
    argv = procs.python_argv("attctl", "sitl", *procs.set_args(sets), *procs.set_args(args.sitl_set))
    return procs.Child(f"attctl sitl (vehicle {sysid})", argv, out / "logs" / f"sitl_{_suffix(args, law, sysid)}.log")


def ulog_path(record: Path) -> Path:
    """The ULog beside state record `record`: state_<law>.csv → flight_<law>.ulg."""
    return record.with_name("flight_" + record.stem.removeprefix("state_") + ".ulg")


def daemon_child(args: argparse.Namespace, v: VehiclePair, out: Path, wall_limit: float) -> procs.Child:
    """`attctl run` of vehicle `v`, sending to its SITL's reported port and to sockets the demo holds."""
    keep = [procs.udp_socket()]  # the offboard link's target
    if args.gcs and v.sysid == 1:
        gcs = args.gcs
    else:
        keep.append(procs.udp_socket())
        gcs = f"udpout:127.0.0.1:{procs.port_of(keep[-1])}"
    scheme = "tcp" if getattr(args, "plant", "attctl") == "rotorpy" else "udpout"
    argv = procs.python_argv("attctl", "run")
    if args.config:
        argv += ["-c", str(args.config)]
    argv += procs.set_args([("mode", "TRAJECTORY"), ("safety.auto_arm", "true")]) + procs.set_args(args.set)
    tele: list[tuple[str, object]] = [("telemetry.enabled", "true" if args.telemetry else "false")]
    if args.telemetry and v.sysid > 1:  # vehicle 1 listens on tcp/127.0.0.1:7447, the others connect to it
        tele += [("telemetry.listen", "[]"), ("telemetry.connect", "[tcp/127.0.0.1:7447]")]
    argv += procs.set_args([
        ("controller.law", v.law),
        ("controller.lockstep", "false" if args.realtime else "true"),
        ("links.sysid", v.sysid),
        ("links.sim", f"{scheme}:127.0.0.1:{v.sim_port}"),  # tcp: PX4's simulator interface (RotorPy)
        ("links.gcs", gcs),
        ("links.gcs_local_port", 0),
        ("links.offboard", f"udpout:127.0.0.1:{procs.port_of(keep[0])}"),
        ("links.offboard_local_port", 0),
        ("record.state_file", v.record),
        ("record.ulog", ulog_path(v.record)),  # the flight's ULog beside its CSV (docs/logs.md)
        ("record.flight_logs", "false"),  # nothing in the user's log directory (as --no-params)
        *tele,
    ])
    argv += ["--no-params"]  # the demo never picks up (or changes) a user's tuned parameters
    argv += ["--duration", f"{wall_limit + 10.0:g}"]  # stops by itself even if orphaned
    log = out / "logs" / f"run_{_suffix(args, v.law, v.sysid)}.log"
    return procs.Child(f"attctl run (vehicle {v.sysid})", argv, log, keep=keep)


class DemoProgress:
    """The live progress line on stderr ('\\r'-updated on a terminal, a line every 2 s otherwise)."""

    def __init__(self, stream: TextIO = sys.stderr) -> None:
        self.stream = stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.period = 0.2 if self.tty else 2.0
        self.next = 0.0
        self.prev_rows = 0
        self.prev_wall = time.monotonic()
        self.rate = 0.0
        self.width = 0

    def update(self, law: str, vehicles: Sequence[VehiclePair], duration: float, force: bool = False) -> None:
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


def _fail(child: procs.Child, why: str, code: int = 1) -> DemoError:
    return DemoError(f"{child.name} {why}; last lines of {child.log_path}:\n{child.tail()}", code)


def _start(child: procs.Child, children: list[procs.Child]) -> None:
    children.append(child)  # before it starts: whatever happens next, it is stopped
    with SignalGate.held():
        child.start()


def _ready(child: procs.Child) -> dict:
    """The child's ready line; a child that exits first fails the demo (code 2 for a refused config)."""
    try:
        return child.wait_ready(READY_TIMEOUT)
    except procs.ChildExited as exc:
        raise _fail(child, f"exited at start-up with code {exc.returncode}", 2 if exc.returncode == 2 else 1) from None
    except procs.ChildTimeout:
        raise _fail(child, f"was not ready after {READY_TIMEOUT:g} s") from None


def start_pairs(args: argparse.Namespace, law: str, out: Path, wall_limit: float,
                children: list[procs.Child]) -> list[VehiclePair]:
    """Every SITL, then (once each reported its port) every daemon; every child lands in `children`."""
    pairs = []
    for sysid in range(1, args.vehicles + 1):
        record = out / f"state_{_suffix(args, law, sysid)}.csv"
        record.unlink(missing_ok=True)
        v = VehiclePair(sysid, law, record, sitl_child(args, law, sysid, out), RecordTail(record))
        _start(v.sitl, children)
        pairs.append(v)
    for v in pairs:
        v.sim_port = int(_ready(v.sitl)["port"])
    for v in pairs:
        v.daemon = daemon_child(args, v, out, wall_limit)
        _start(v.daemon, children)
        v.start_wall = time.monotonic()
    for v in pairs:
        assert v.daemon is not None
        _ready(v.daemon)
    return pairs


def _check(args: argparse.Namespace, v: VehiclePair, now: float, start: float, last_growth: float,
           wall_limit: float, dt: float) -> bool:
    """One look at a flying pair: True once it reached the duration; DemoError when it failed."""
    assert v.daemon is not None
    reached = v.tail.t0 is not None and v.tail.sim_time() >= args.duration - 0.5 * dt
    sitl_rc, run_rc = v.sitl.returncode, v.daemon.returncode
    if run_rc is not None:
        raise _fail(v.daemon, f"exited early with code {run_rc} at sim time {v.tail.sim_time():.3f} s")
    if sitl_rc is not None and not (sitl_rc == 0 and not args.realtime):
        raise _fail(v.sitl, f"exited early with code {sitl_rc} at sim time {v.tail.sim_time():.3f} s")
    if reached or sitl_rc == 0:  # lockstep: the SITL stops by itself at sim.duration
        return True
    both = f"  {v.sitl.name}:\n{v.sitl.tail()}\n  {v.daemon.name}:\n{v.daemon.tail()}"
    if v.tail.rows == 0 and now - start > CONNECT_TIMEOUT:
        raise DemoError(f"vehicle {v.sysid}: no state recorded after {CONNECT_TIMEOUT:g} s: the daemon "
                        f"and the SITL (udp 127.0.0.1:{v.sim_port}) are not talking.\n{both}")
    if v.tail.rows and now - last_growth > STALL_TIMEOUT:
        raise DemoError(f"vehicle {v.sysid}: the state record stopped growing at sim time "
                        f"{v.tail.sim_time():.3f} s.\n{both}")
    if now - start > wall_limit:
        raise DemoError(f"vehicle {v.sysid}: not done after {wall_limit:g} s of wall time "
                        f"(sim time {v.tail.sim_time():.3f} s); is the machine overloaded?")
    return False


def watch(args: argparse.Namespace, law: str, pairs: Sequence[VehiclePair], progress: DemoProgress,
          wall_limit: float) -> None:
    """Follow every pair until each reached the duration (and was stopped) or one failed."""
    dt = 1.0 / args.rate_hz
    start = time.monotonic()
    last_growth = {v.sysid: start for v in pairs}
    while True:
        now = time.monotonic()
        for v in pairs:
            if v.done:
                continue
            if v.tail.poll():
                last_growth[v.sysid] = now
            if _check(args, v, now, start, last_growth[v.sysid], wall_limit, dt):
                v.done = True
                v.end_wall = time.monotonic()
                with SignalGate.held():
                    procs.stop_all([c for c in (v.daemon, v.sitl) if c is not None], STOP_GRACE)
        progress.update(law, pairs, args.duration)
        if all(v.done for v in pairs):
            break
        time.sleep(0.05)
    progress.update(law, pairs, args.duration, force=True)


def collect(args: argparse.Namespace, law: str, pairs: Sequence[VehiclePair]) -> Flight:
    """The armed part of each pair's record, t from arming, cut at the duration."""
    dt = 1.0 / args.rate_hz
    records: dict[int, dict[str, np.ndarray]] = {}
    for v in pairs:
        assert v.daemon is not None
        rc = v.daemon.returncode
        if rc not in (0, None):
            raise _fail(v.daemon, f"stopped with code {rc}")
        if not v.record.exists():
            raise _fail(v.daemon, f"wrote no state record {v.record}")
        try:
            rec = load_record(v.record)
        except ValueError as exc:
            raise DemoError(str(exc)) from None
        armed = np.flatnonzero(rec["armed"] > 0.5)
        if armed.size == 0:
            raise _fail(v.daemon, "never armed")
        rec = {k: a[armed[0]:] for k, a in rec.items()}
        rec["t"] = rec["t"] - rec["t"][0]
        keep = rec["t"] < args.duration - 0.5 * dt
        records[v.sysid] = {k: a[keep] for k, a in rec.items()}
        if records[v.sysid]["t"].size < 2:
            raise _fail(v.daemon, "recorded fewer than two armed ticks")
    wall = {v.sysid: (v.end_wall or time.monotonic()) - (v.tail.first_wall or v.start_wall) for v in pairs}
    return Flight(law, records, wall)


def fly(args: argparse.Namespace, law: str, out: Path, wall_limit: float) -> Flight:
    """Fly one law on every vehicle at once; returns the records. Children never outlive this."""
    children: list[procs.Child] = []
    progress = DemoProgress()
    try:
        pairs = start_pairs(args, law, out, wall_limit, children)
        pids = ", ".join(f"{c.name} pid {c.pid}" for v in pairs for c in (v.sitl, v.daemon) if c is not None)
        print(f"attctl demo: flying {LAW_LABELS[law]} for {args.duration:g} s "
              f"({'real time' if args.realtime else 'lockstep, as fast as possible'}): {pids}",
              file=sys.stderr, flush=True)
        watch(args, law, pairs, progress, wall_limit)
    finally:
        SignalGate.enter()  # no second Ctrl-C in the middle of the clean-up
        try:
            progress.finish()
            procs.stop_all(children, STOP_GRACE)
        finally:
            SignalGate.critical = False
    return collect(args, law, pairs)
