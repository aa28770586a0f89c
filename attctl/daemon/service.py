"""`attctl run`: the controller daemon — wiring only (the command line is in attctl.cli).

The parts, each unit-tested alone: `sim_link` (vehicle state in, actuator controls out),
`tick` (one pass: commander, `controller` on attctl.core, one send, one sample),
`commander` (arming, modes, failsafes), `gcs` (the MAVLink ground-station side:
receiver, commands, parameters, setpoints, streams), `reporting` (heartbeats, streams,
telemetry documents, the record), `telemetry` (Zenoh), `recorder` and the tlog.

`Daemon.__init__` only builds them (no I/O); `open()` reads the signing key file, binds the
sockets and opens the files; `run()` is `try: loop finally: shutdown()`, and `shutdown()` always commands the
rotors to zero first. An unexpected exception in a tick or a handler → rotors to zero,
a CRITICAL STATUSTEXT, the traceback in the log, exit 1.

One tick (lockstep): `SimLink.poll` decodes an ATTITUDE into a `VehicleState` →
`Tick.on_state` → the commander's checks → `AttitudeController.update` (reference,
law, eq. (4) allocation, certificate) → `SimLink.send_controls` (HIL_ACTUATOR_CONTROLS,
once) → the `TickSample` returned → `Reporter.record` (state record, telemetry sample);
then the loop publishes what the pass queued (`Tick.drain`: notices, log lines, status).

Clocks: the monotonic clock is read once per loop iteration (`now`) and passed down. In
lockstep the tick runs once per vehicle-state message and the control clock is the sim
time it carries (setpoint timeouts included); vehicle-state liveness uses the monotonic
clock (sim time stops when the vehicle does). The GCS streams are scheduled on the stream
clock (attctl.gcs.streams.StreamClock): in lockstep the sim time of the states (a ground
station sees each stream at its rate per sim second at any plant speed), on the wall clock
while no state comes; they are sent right after the pass whose state brought one due.
HEARTBEAT (link liveness), peer liveness, reply credit, byte budgets (bytes per wall second:
at `sim.speed: max` they may slow the streams) and notice rate limits stay on the monotonic
clock. In real time
the loop runs on absolute monotonic deadlines and uses the newest state, checking its age.
"""

from __future__ import annotations

import gc
import json
import logging
import os
import time
import traceback
from collections.abc import Callable

from attctl.config.schema import ConfigError
from attctl.config.sections import AttctlConfig
from attctl.control.commander import Commander
from attctl.control.controller import AttitudeController
from attctl.control.estimator import AhrsGains, AttitudeEstimator, load_fusion
from attctl.control.events import EventSink, InjectedFault, Severity
from attctl.control.vehicle import MAX_SIM_STEP_US
from attctl.core.compiled.tick_kernel import load_kernel
from attctl.daemon.faults import FAULT_ENV, FaultHook
from attctl.daemon.logs import level_of, log
from attctl.daemon.loop import FixedRateClock, LoopStats, Waiter, apply_realtime
from attctl.daemon.px4_link import is_tcp, make_sim_link
from attctl.daemon.recorder import StateRecorder
from attctl.daemon.reporting import Reporter
from attctl.daemon.sdnotify import Notifier
from attctl.daemon.sim_link import SimLink
from attctl.daemon.tick import Tick
from attctl.daemon.ulog_writer import FlightLogs, default_log_dir
from attctl.gcs import services
from attctl.gcs.commands import CommandHandler
from attctl.gcs.links import GcsLinks, LinkPolicy, LinkSpec
from attctl.gcs.logs import LogService
from attctl.gcs.params import ParamService
from attctl.gcs.receiver import GcsReceiver
from attctl.gcs.setpoints import setpoint_handler
from attctl.gcs.streams import StreamScheduler
from attctl.mavlink import codec as mio
from attctl.mavlink.signing import signing_key_from_file
from attctl.mavlink.tcp import parse_sim_endpoint
from attctl.mavlink.udp import parse_connection
from attctl.params.store import ParamStore, ParamStoreError, default_path
from attctl.params.table import LiveSettings

SEVERITY_NAMES = {0: "emergency", 1: "alert", 2: "critical", 3: "error", 4: "warning", 5: "notice", 6: "info",
                  7: "debug"}


def _signed_drag(cfg: AttctlConfig) -> bool:
    c = cfg.controller
    euler = cfg.kinematics() == "euler"  # controller.kinematics, `auto` resolved by the sim link
    signed = euler if c.signed_drag is None else c.signed_drag
    if signed and not euler:
        raise ConfigError("controller.signed_drag: true needs controller.kinematics: euler (the paper laws "
                          "use the printed k·ω² drag)")
    return signed


def _signing_key(cfg: AttctlConfig) -> bytes | None:
    if not cfg.signing.key_file:
        return None
    try:
        return signing_key_from_file(cfg.signing.key_file)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"signing.key_file: {exc}") from exc


def _estimator(cfg: AttctlConfig) -> AttitudeEstimator | None:
    """The attitude estimator `estimator.kind` asks for (None: truth); ConfigError (exit 2) when the ahrs extra is
    missing."""
    e = cfg.estimator
    if e.kind != "ahrs":
        return None
    try:
        fusion = load_fusion()
    except ImportError as exc:
        raise ConfigError(str(exc)) from exc
    return AttitudeEstimator(AhrsGains(e.gain, e.acceleration_rejection, e.magnetic_rejection, e.rejection_timeout,
                                       e.gyroscope_range, e.magnetometer), fusion)


class Daemon:
    """The controller service (module docstring). `run()` loops until stopped or `max_wall` seconds."""

    def __init__(self, cfg: AttctlConfig, tlog: str | None = None, max_wall: float | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.max_wall = max_wall
        self.clock = clock
        links, safety = cfg.links, cfg.safety
        self.sysid = links.sysid
        for name, ep in (("sim", links.sim), ("gcs", links.gcs), ("offboard", links.offboard)):
            try:
                (parse_sim_endpoint if name == "sim" else parse_connection)(ep)  # sim: also tcp:HOST:PORT
            except ValueError as exc:
                raise ConfigError(f"links.{name}: {exc}") from exc
        self.key: bytes | None = None  # read from signing.key_file by open() (load_key): constructors do no I/O
        self.tlog_path = tlog or cfg.record.tlog
        self.events = EventSink(self._publish_event)
        live = LiveSettings.from_config(cfg)
        controller = AttitudeController(cfg.airframe.model(), live, cfg.kinematics(), _signed_drag(cfg),
                                        safety.idle_rotor_speed)
        self.gcs = GcsLinks((LinkSpec("gcs", links.gcs, links.gcs_local_port, "GCS link"),
                             LinkSpec("off", links.offboard, links.offboard_local_port, "offboard link")),
                            links.sysid, links.compid, None, cfg.signing.link_id, self._tap,
                            policy=LinkPolicy.from_config(links))
        self.sim = self._sim_link()
        store = ParamStore(cfg.params.file or default_path(links.sysid), links.sysid) if cfg.params.store else None
        self.params = ParamService(live, self.gcs, self.events, log, lambda: self.tick.control_time(), store)
        self.stats = LoopStats()
        commander = Commander(cfg.mode, safety.auto_arm, safety.offboard_auto_resume)
        self.tick = Tick(commander, controller, self.sim, self.stats, self.params,
                         lockstep=cfg.controller.lockstep, rate_hz=cfg.controller.rate_hz,
                         lockstep_state_timeout=safety.lockstep_state_timeout,
                         max_step_us=MAX_SIM_STEP_US if is_tcp(links.sim) else None,
                         estimator=_estimator(cfg))
        start = clock()
        # the stream schedule runs on the stream clock: sim time in lockstep, from 0 (Reporter.stream_clock)
        scheduler = StreamScheduler(0.0 if cfg.controller.lockstep else start)
        commands = CommandHandler(self.tick, lambda now, name, peer: self.reporter.send_stream(now, name, peer),
                                  self.params, scheduler, None, self.events,
                                  links.sysid)
        on_setpoint = setpoint_handler(self.tick.on_setpoint, lambda: self.params.live, safety.quat_tolerance,
                                       safety.max_rate, self.tick.control_time)
        self.receiver = GcsReceiver(self.gcs, links.sysid, links.compid, commands, self.params, self.events,
                                    on_setpoint, lambda now, mode: self.tick.set_mode(now, mode, "SET_MODE"),
                                    lambda now: int(self.reporter.uptime(now) * 1e9), self._tap, log, clock)
        rec = cfg.record  # the ULogs: the whole run, one per flight in the log directory, served over MAVLink
        log_dir = rec.log_dir or str(default_log_dir(links.sysid))
        self.ulog = (FlightLogs(rec.ulog, log_dir if rec.flight_logs else None, controller.n_rotors,
                                controller.thrust_max, cfg.airframe.preset, rate_hz=rec.ulog_hz)
                     if rec.ulog or rec.flight_logs else None)
        self.logs = LogService(log_dir, lambda: self.ulog.active() if self.ulog is not None else None, self.gcs, log)
        self.receiver.table.update(self.logs.table())
        scheduler.pace(self.logs.pump)
        self.reporter = Reporter(cfg, self.tick.status(), controller.thrust_max, self.params, self.gcs, self.sim,
                                 scheduler, self.stats,
                                 (self.sim.counters, self.receiver.counters, self.params.counters,
                                  self.tick.counters, controller.counters, self.logs.counters), start)
        self.recorder = (StateRecorder(cfg.record.state_file, controller.n_rotors, self.tick.estimator is not None)
                         if cfg.record.state_file else None)
        self.tlog: mio.TlogWriter | None = None
        self.telemetry = None
        self.notifier = Notifier()
        self._spin_hit = True  # the last lockstep answer arrived while spinning
        self._lockstep_window = cfg.controller.lockstep_spin_us * 1e-6  # s
        self.running = True
        self.opened = False
        self.statustext_id = 0
        self.faults = FaultHook.install(os.environ.get(FAULT_ENV, ""), self.tick, self.receiver.table)

    def _sim_link(self) -> SimLink:
        """The link to the vehicle; with signing on it signs with the GCS links' state (one stream table) and
        its own link id."""
        cfg = self.cfg
        links, safety = cfg.links, cfg.safety
        return make_sim_link(links.sim, links.sysid, links.compid, cfg.controller.lockstep, safety.quat_tolerance,
                             safety.max_rate, self.events, self._tap if self.tlog_path else None,
                             self.gcs.signing_state, (cfg.signing.link_id + 2) % 256, links.sim_rates)

    # ------------------------------------------------------------------ start-up and shutdown
    def load_key(self) -> None:
        """Read `signing.key_file` (ConfigError "signing.key_file: ...", exit 2, when it is unusable) and turn
        signing on for the GCS links and the sim link; nothing to do without a key file, or once done. Before
        any socket is bound: the links are built here again with the key, so nothing ever went out unsigned."""
        if self.key is not None:
            return
        key = _signing_key(self.cfg)
        if key is None:
            return
        self.gcs.sign_with(key)
        sim = self._sim_link()
        sim.counters = self.sim.counters  # the counters the reporter sums
        self.sim = self.tick.sink = self.reporter.sim = sim
        self.key = key

    def load_kernel(self) -> None:
        """Load the compiled tick `controller.kernel` asks for (ConfigError, exit 2, when it cannot be had)."""
        choice = self.cfg.controller.kernel
        try:
            kernel = load_kernel(choice)
        except ImportError as exc:
            raise ConfigError(str(exc)) from exc
        controller = self.tick.controller
        controller.use_kernel(kernel)
        if kernel is not None:
            log("tick: compiled (numba)" if controller.compiled else
                f"tick: python (controller.kernel: {choice} covers the paper laws with paper kinematics)")
        failed = ", ".join(str(i + 1) for i in controller.allocator.failed) or "none"
        log(f"airframe {self.cfg.airframe.preset}: {controller.n_rotors} rotors; allocation: PX4 sequential "
            f"desaturation, MC_AIRMODE {controller.allocator.airmode}, failed rotors {failed}, "
            f"{'compiled (numba)' if kernel is not None else 'python'}")

    def load_params(self) -> None:
        """Apply the stored parameters (ParamStoreError, exit 2, when the file is unusable). The default
        location being unwritable turns storage off with a warning; an explicit `params.file` must work."""
        store = self.params.store
        if store is None:
            log("parameter storage off: parameters changed over MAVLink last until the daemon stops")
            return
        try:
            store.check_writable()
        except OSError as exc:
            if self.cfg.params.file:
                raise ParamStoreError(f"parameter file {store.path}: cannot write there: {exc}") from exc
            log(f"warning: parameter storage off: {exc}", logging.WARNING)
            self.params.store = None
            return
        n = self.params.load_stored()
        log(f"parameters: {n} value(s) from {store.path}" if store.path.exists()
            else f"parameters: no file at {store.path} yet (defaults; written on the first change)")
        self.tick.controller.configure(self.params.live)

    def open(self) -> None:
        """Read the signing key, load the stored parameters, bind the sim and GCS links, open the tlog and the
        state record, start the telemetry; ConfigError for an unusable signing key file (before anything is
        opened), ParamStoreError for an unusable parameter file, LinkError when a port is taken, OSError when
        a file cannot be opened."""
        self.load_key()
        self.opened = True
        self.load_kernel()
        self.load_params()
        self.notifier.open()
        self.sim.open()
        self.gcs.open()
        if self.tlog_path:
            self.tlog = self.reporter.tlog = mio.TlogWriter(self.tlog_path)
        if self.recorder is not None:
            self.recorder.open()
            self.reporter.recorder = self.recorder
        if self.ulog is not None:
            self.ulog.open(self.params.live)
            self.reporter.ulog = self.ulog
        self.faults.delay("startup-delay")
        self.telemetry = self.reporter.telemetry = self._open_telemetry()
        # Everything built so far lives as long as the daemon: out of the cyclic collector's sight, so that a
        # collection in flight scans only what the loop allocated since (a full one over the start-up heap
        # takes 8 ms here, 27 ms with numba loaded: 8-27 missed 1 kHz deadlines).
        gc.collect()
        gc.freeze()

    def _open_telemetry(self):
        return open_telemetry(self.cfg, self.sysid, self.reporter.config_doc)

    def stop(self, *_args: object) -> None:
        self.running = False

    def shutdown(self) -> None:
        """Rotors commanded to zero first, then final statistics, then close everything (each step guarded).
        A daemon whose `open()` stopped before it opened anything (an unusable key file) has nothing to stop:
        no final statistics either (it never started)."""
        if not self.opened:
            return
        self.tick.stop_rotors(self.clock(), repeats=3)
        self.notifier.stopping()
        self.faults.delay("shutdown-delay")
        now = self.clock()
        rep = self.reporter
        steps: list[tuple[str, Callable[[], object]]] = [
            ("heartbeat", lambda: self.gcs.broadcast(now, "heartbeat", *rep.heartbeat_args()) if self.opened else None),
            ("stats", lambda: log("stopped: rotors commanded to zero; " + json.dumps(
                {**rep.loop_doc(now), "counters": rep.counters()}))),
            ("telemetry", lambda: self._close_telemetry(now)),
            ("parameters", lambda: self.params.store.close() if self.params.store is not None else None),
            ("tlog", lambda: self.tlog.close() if self.tlog is not None else None),
            ("state record", lambda: self.recorder.close() if self.recorder is not None else None),
            ("flight log", lambda: self.ulog.close() if self.ulog is not None else None),
            ("log transfers", self.logs.close),
            ("links", lambda: (self.sim.close(), self.gcs.close(), self.notifier.close())),
            ("collector", gc.unfreeze),  # what open() froze may be collected again (in-process users)
        ]
        for what, fn in steps:
            try:
                fn()
            except Exception as exc:
                log(f"warning: shutdown: {what}: {type(exc).__name__}: {exc}", logging.WARNING)

    def _close_telemetry(self, now: float) -> None:
        if self.telemetry is not None:
            self.telemetry.publish_status(self.reporter.status_doc(now))
            self.telemetry.close()

    # ------------------------------------------------------------------ events
    def _tap(self, pkt: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(pkt)

    def _publish_event(self, text: str, severity: Severity) -> None:
        """An event to the log, every GCS (STATUSTEXT) and the telemetry."""
        log(text, level_of(int(severity)))
        if self.ulog is not None:
            self.ulog.log(int(severity), text)
        if self.opened:
            now = self.clock()
            self.statustext_id += 1
            for chunk, cid, seq in services.statustext_chunks(text, self.statustext_id):
                self.gcs.broadcast(now, "statustext", int(severity), chunk, cid, seq)
        if self.telemetry is not None:
            self.telemetry.publish_event(text, SEVERITY_NAMES.get(int(severity), "info"))

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        """Loop until stopped; always shut down (rotors to zero). 0 on a clean stop, 1 on an internal error."""
        try:
            self._loop()
            return 0
        except Exception as exc:
            self._fatal(exc)
            return 1
        finally:
            self.shutdown()

    def _fatal(self, exc: BaseException) -> None:
        now = self.clock()
        try:
            self.tick.stop_rotors(now)
        finally:
            log("internal error, stopping: " + "".join(traceback.format_exception(exc)).rstrip())
            self.events.emit(now, f"CRITICAL internal error ({type(exc).__name__}): rotors to zero",
                             Severity.CRITICAL)

    def _banner(self) -> None:
        cfg = self.cfg
        mode_txt = "lockstep" if self.tick.lockstep else f"real time {cfg.controller.rate_hz:g} Hz"
        ports = {lk.name: lk.local_port for lk in self.gcs}
        log(f"attctl run: sysid {self.sysid}, law {self.params.live.law.upper()}, {mode_txt}, "
            f"mode {self.tick.commander.mode}; sim {cfg.links.sim}, GCS {cfg.links.gcs} (local {ports['gcs']}), "
            f"offboard {cfg.links.offboard} (local {ports['off']})" + (", signing on" if self.key else ""))
        # The machine-readable line whoever started us waits for: every socket is bound.
        ready = {"sysid": self.sysid, "sim_local_port": self.sim.local_port, "gcs_local_port": ports["gcs"],
                 "offboard_local_port": ports["off"],
                 "zenoh_listen": self.telemetry.endpoints["listen"] if self.telemetry is not None else []}
        log("ready " + json.dumps(ready))
        self.notifier.ready(f"flying, sysid {self.sysid}")

    def _wait_policy(self, clk: FixedRateClock | None, now: float, timeout: float) -> tuple[float, float]:
        """(spin_first, spin_last) for the next wait (attctl.daemon.loop.Waiter)."""
        if clk is None:  # lockstep: spin for the answer while answers come fast; a paced run barely spins
            window = self._lockstep_window
            return (window if self._spin_hit else min(window, 50e-6)), 0.0
        c = self.cfg.controller
        if c.timing == "spin":
            return 0.0, timeout
        if c.timing == "hybrid":
            return 0.0, min(timeout, c.spin_us * 1e-6)
        return 0.0, 0.0

    def _loop(self) -> None:
        cfg = self.cfg
        apply_realtime(cfg.controller.realtime_priority, list(cfg.controller.cpu_affinity), log,
                       spin=cfg.controller.timing == "spin" and not self.tick.lockstep)
        self._banner()
        tick, rep = self.tick, self.reporter
        now = self.clock()
        self.sim.send_heartbeat(now, rep.heartbeat_args())
        self.gcs.broadcast(now, "heartbeat", *rep.heartbeat_args())
        gcs_socks = [lk.udp.sock for lk in self.gcs if lk.udp is not None]
        waiter = Waiter([self.sim.sock, *gcs_socks], self.clock)
        sim_fd, gcs_fds = self.sim.sock.fileno(), {s.fileno() for s in gcs_socks}
        clk = None if tick.lockstep else FixedRateClock(cfg.controller.rate_hz, self.clock)
        deadline_wall = None if self.max_wall is None else now + self.max_wall
        next_house = now  # housekeeping: state age, streams, watchdog — at their due times, ≥ every 5 ms
        while self.running:
            now = self.clock()
            if deadline_wall is not None and now >= deadline_wall:
                break
            if clk is None:
                timeout = min(next_house - now, 0.02)
            else:  # housekeeping due in the last half period before a deadline waits for that tick
                house_at = next_house if clk.next_deadline - next_house > 0.5 * clk.period else clk.next_deadline
                timeout = min(house_at, clk.next_deadline) - now
            spin_first, spin_last = self._wait_policy(clk, now, max(0.0, timeout))
            hits = waiter.spin_hits
            ready = waiter.wait(timeout, spin_first, spin_last)
            now = self.clock()
            if sim_fd in ready:  # answered while spinning: spin the full window next time
                self._spin_hit = waiter.spin_hits > hits
                self._on_sim(now)
                if clk is None and rep.streams_due(now):  # lockstep: the states' sim time brought a stream due
                    next_house = now
            ticked = clk is not None and now >= clk.next_deadline
            if ticked:
                rep.record(tick.on_deadline(now, clk))
                self._publish(now)
                now = self.clock()
            if gcs_fds.intersection(ready):
                # real time: leave the next deadline alone; lockstep: the SITL waits for us, answer within ~2 ms
                until = clk.next_deadline - 0.25 * clk.period if clk is not None else now + 0.002
                self.receiver.handle(now, max(until, now + 50e-6))
                self._publish(now)
            # real time: housekeeping (streams: up to ~0.2 ms) right after a tick or with half a period to
            # spare, never just before a deadline (it would make that tick late)
            if now >= next_house and (clk is None or ticked or clk.next_deadline - now > 0.5 * clk.period):
                self.sim.maintain(now)  # a tcp sim link (re)connects here
                tick.check_state_age(now)
                self._publish(now)
                rep.side_outputs(now)
                self.notifier.watchdog(now)
                next_house = min(rep.next_streams(now, now + 0.005), now + 0.005)

    def _on_sim(self, now: float) -> None:
        """The states the sim link received: one pass each (lockstep), its sample recorded, what it queued
        published."""
        tick, rep = self.tick, self.reporter
        for st in self.sim.poll(now, tick.state_timeout()):
            sample = tick.on_state(st, now)
            if sample is not None:
                rep.record(sample)
                if tick.pending:
                    self._publish(now)

    def _publish(self, now: float) -> None:
        """What the tick's passes and the GCS requests queued: notices (STATUSTEXT, telemetry, log), log lines,
        and the status when it changed (status telemetry and a heartbeat at once)."""
        if not self.tick.pending:
            return
        notices, lines, status = self.tick.drain()
        for n in notices:
            self.events.notice(now, n)
        for line in lines:
            log(line)
        if status is not None:
            self.reporter.status_changed(now, status)


def open_telemetry(cfg: AttctlConfig, sysid: int, config_doc: Callable[[], dict]):
    """The Zenoh telemetry (an attctl.telemetry.Telemetry, opened), or None when it is off or cannot start (the
    daemon flies without it, with a warning). ConfigError when a secret file it names is unusable."""
    tc = cfg.telemetry
    if not tc.enabled:
        return None
    try:
        from attctl import telemetry as tm
    except Exception as exc:  # zenoh missing or broken: fly without it
        log(f"warning: telemetry off: {exc}", logging.WARNING)
        return None
    settings = tm.TelemetrySettings.from_config(tc, sysid)
    try:  # a password, users or zenoh config file others may read: a config error (exit 2), not "fly without"
        settings.check_files()
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    try:
        telemetry = tm.Telemetry(settings, log=log)
        telemetry.set_config_provider(config_doc)
        return telemetry.open()
    except Exception as exc:
        log(f"warning: telemetry off: {exc}", logging.WARNING)
        return None


__all__ = ["Daemon", "InjectedFault"]
