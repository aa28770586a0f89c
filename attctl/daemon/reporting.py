"""What the daemon reports, and when: heartbeats, GCS streams, telemetry documents, the per-tick record.

`Reporter` keeps the last `TickSample` and the last `Status` it was handed (it holds no
reference to the tick) and assembles the documents from them, the loop statistics and the
links (`heartbeat_args`, `snapshot` for the GCS streams, `status_doc` / `loop_doc` /
`config_doc` for Zenoh); it sends the streams that are due and the 1 Hz housekeeping
(sim-link heartbeat, loop and status telemetry, tlog and record flush), and records each
sample (`record`: state CSV row and telemetry `state` document, both generated from the
sample's field table, attctl.control.sample). Decimated side outputs: they never hold up
the tick.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterable
from typing import Any

from attctl.config.schema import to_dict
from attctl.config.sections import AttctlConfig
from attctl.control.commander import Status, base_mode_of, custom_mode_of
from attctl.control.sample import TickSample, idle_sample, state_doc
from attctl.daemon.loop import LoopStats
from attctl.daemon.recorder import StateRecorder
from attctl.daemon.sim_link import SimLink
from attctl.gcs import modes
from attctl.gcs.links import GcsLinks, Peer
from attctl.gcs.params import ParamService
from attctl.gcs.streams import Snapshot, StreamClock, StreamScheduler, build
from attctl.mavlink import codec as mio
from attctl.params.table import all_params

MAV = mio.MAV


#: Configuration keys whose values are file paths or secrets: published as "<set>" (or null when unset).
_PRIVATE_SUFFIXES = ("_file", "_path", "_dir", "password", "tlog", "ulog", "zenoh_config")


def redact_paths(doc: dict[str, Any]) -> dict[str, Any]:
    """A copy of a configuration document (attctl.config.schema.to_dict) in which every value of a key naming
    a file, a directory or a secret (signing.key_file, telemetry.password_file, record.tlog, params.file, ...)
    is "<set>" when set and None when not: no published document hands out where the key lives."""
    out: dict[str, Any] = {}
    for k, v in doc.items():
        if isinstance(v, dict):
            out[k] = redact_paths(v)
        elif k.endswith(_PRIVATE_SUFFIXES) or k == "file":
            out[k] = None if v in (None, "") else "<set>"
        else:
            out[k] = v
    return out


class Reporter:
    """Documents, streams and records (module docstring). `telemetry`, `tlog` and `recorder` may be None."""

    def __init__(self, cfg: AttctlConfig, status: Status, thrust_max: float, params: ParamService, gcs: GcsLinks,
                 sim: SimLink, scheduler: StreamScheduler, stats: LoopStats, counters: Iterable[Counter[str]],
                 start: float) -> None:
        """`status`: the vehicle's status before the first tick; `thrust_max` (N) normalises ATTITUDE_TARGET's
        thrust."""
        self.cfg = cfg
        self.status = status
        self.modes_sent = (status.mode, status.requested_mode)  # the modes the latest CURRENT_MODE broadcast told
        n_rotors = cfg.airframe.geometry().n
        self.last: TickSample = idle_sample(0.0, params.live.law, status, n_rotors)
        self.mav_type = mio.vehicle_type(n_rotors)  # HEARTBEAT.type: QUADROTOR, HEXAROTOR, ...
        self.lockstep = cfg.controller.lockstep
        self.params = params
        self.gcs = gcs
        self.sim = sim
        self.scheduler = scheduler
        #: what the stream schedule runs on: sim time in lockstep (attctl.gcs.streams.StreamClock)
        self.stream_clock = StreamClock(self.lockstep, start)
        self.stats = stats
        self.counter_sources = tuple(counters)
        self.start = start
        self.telemetry: Any = None
        self.tlog: mio.TlogWriter | None = None
        self.recorder: StateRecorder | None = None
        self.ulog: Any = None  # attctl.daemon.ulog_writer.FlightLogs
        self.thrust_max = thrust_max
        self.autopilot = MAV.MAV_AUTOPILOT_PX4 if cfg.mavlink.autopilot == "px4" else MAV.MAV_AUTOPILOT_GENERIC
        self.period_us = 1e6 / cfg.controller.rate_hz
        self.next_1hz = start + 1.0
        self.next_sim_hello = start
        self._load = self._errors = 0

    # -- documents ------------------------------------------------------------------------------------------

    def counters(self) -> dict[str, int]:
        total: Counter[str] = Counter()
        for c in self.counter_sources:
            total.update(c)
        return dict(total)

    def state_age(self, now: float) -> float | None:
        """Age (monotonic s) of the state the last sample flew on, None before the first."""
        rx = self.last.state_received
        return None if rx is None else now - rx

    def uptime(self, now: float) -> float:
        """The vehicle's time since boot (s) that MAVLink timestamps carry (time_boot_ms, time_usec, TIMESYNC):
        in lockstep the sim time of the newest tick (the daemon's clock is the simulator's, as in PX4's
        lockstep SITL: a plant at 0.5× real time gives timestamps at 0.5× the wall clock), else the
        monotonic time since the daemon started."""
        if self.lockstep:
            return self.last.t
        return now - self.start

    def state_timeout(self) -> float:
        """Monotonic age (s) beyond which the vehicle state counts as lost (as the tick decides it)."""
        return self.cfg.safety.lockstep_state_timeout if self.lockstep else self.params.live.state_timeout

    def heartbeat_args(self) -> tuple[int, int, int, int, int]:
        st = self.status
        """HEARTBEAT's (type, autopilot, base_mode, custom_mode, system_status): base_mode and custom_mode of the
        mode flown, as PX4 (attctl.control.commander.base_mode_of)."""
        return (self.mav_type, self.autopilot, base_mode_of(st.mode, st.armed), custom_mode_of(st.mode),
                st.system_state)

    def config_doc(self) -> dict:
        """The config queryable's reply: the active configuration (file paths and secrets redacted:
        `redact_paths`), the parameters, the law and the mode."""
        live = self.params.live
        return {"config": redact_paths(to_dict(self.cfg)), "params": dict(all_params(live)), "law": live.law,
                "mode": self.status.mode}

    def status_doc(self, now: float) -> dict:
        st = self.status
        age = self.state_age(now)
        peers = self.gcs.peer_counts()
        return {"armed": st.armed, "mode": st.mode, "requested_mode": st.requested_mode, "failsafe": st.failsafe,
                "law": self.params.live.law,
                "links": {"sim": {"state_age_ms": None if age is None else age * 1000.0,
                                  "healthy": st.failsafe is None and age is not None},
                          "gcs_peers": peers.get("gcs", 0), "offboard_peers": peers.get("off", 0)},
                "counters": self.counters()}

    def loop_doc(self, now: float) -> dict:
        age = self.state_age(now)
        return {"rate_hz": self.cfg.controller.rate_hz, "lockstep": self.lockstep, **self.stats.doc(),
                "state_age_ms": None if age is None else age * 1000.0}

    def _prearm_ok(self, now: float) -> bool:
        """Arming would be accepted now (attctl.control.commander.Commander.arm_refusal on the last status)."""
        st, age = self.status, self.state_age(now)
        if st.armed:
            return True
        return st.failsafe is None and age is not None and age <= self.state_timeout()

    def snapshot(self, now: float, health: bool = True) -> Snapshot:
        """What the streams report now; `health`: recompute the load and error count (else the last ones)."""
        last = self.last
        out, has_state = last.out, last.state_received is not None
        if health:  # SYS_STATUS's load and error count: not for every stream's snapshot
            self._load = int(min(1000, self.stats.compute.summary()["p50"] / self.period_us * 1000))
            self._errors = sum(v for k, v in self.counters().items()
                               if "reject" in k or "refused" in k or "malformed" in k)
        load, errors = self._load, self._errors
        return Snapshot(self.uptime(now), self.heartbeat_args(), last.attitude, last.rates, out.ref,
                        out.thrust / self.thrust_max, out.controls, out.torque_cmd, out.torque,
                        healthy=self.status.failsafe is None and has_state, prearm_ok=self._prearm_ok(now),
                        load_permille=load, errors=errors, lyapunov=out.lyapunov,
                        time_unix_usec=int(time.time() * 1e6), current_mode=modes.current_mode(self.status))

    # -- sending ------------------------------------------------------------------------------------------------

    def send_stream(self, now: float, name: str, peer: Peer) -> None:
        """Stream `name` once, to one peer (MAV_CMD_REQUEST_MESSAGE)."""
        for msg, args in build(name, self.snapshot(now, health=name == "sys_status")):
            peer.reply(now, msg, *args)

    def status_changed(self, now: float, status: Status) -> None:
        """The commander changed what the vehicle reports: status telemetry and a heartbeat at once."""
        self.status = status
        if self.telemetry is not None:
            self.telemetry.publish_status(self.status_doc(now))
        self.gcs.broadcast(now, "heartbeat", *self.heartbeat_args())
        if (status.mode, status.requested_mode) != self.modes_sent:  # standard modes: CURRENT_MODE on change
            self.modes_sent = (status.mode, status.requested_mode)
            self.gcs.broadcast(now, "current_mode", *modes.current_mode(status))

    def stream_time(self, now: float) -> float:
        """The stream clock at monotonic `now`: the time the GCS stream schedule runs on."""
        return self.stream_clock.time(now)

    def streams_due(self, now: float) -> bool:
        """A GCS stream is due by the stream clock (lockstep: the sim time the newest states carried)."""
        return self.stream_clock.time(now) >= self.scheduler.next_at

    def next_streams(self, now: float, default: float) -> float:
        """Monotonic time by which the next GCS stream falls due (at most `default` while the next one waits
        for sim time: the pass that brings it due sends it, `streams_due`)."""
        rates = self.params.live.streams
        wall = self.scheduler.next_wall_time(rates, default)  # HEARTBEAT, on the monotonic clock
        if not self.lockstep:
            return min(wall, self.scheduler.next_time(rates, default))
        wait = self.scheduler.next_at - self.stream_clock.time(now)
        if wait <= 0.0:
            return now
        return min(wall, now + wait if self.stream_clock.running_free(now) else default)

    def side_outputs(self, now: float) -> None:
        """The GCS streams that are due (on the stream clock), hellos to a silent vehicle, and the 1 Hz
        housekeeping (wall clock)."""
        due = self.scheduler.due(now, self.params.live.streams, t=self.stream_clock.time(now))
        if due:
            snap = self.snapshot(now, health="sys_status" in due)
            for name in due:
                for msg, args in build(name, snap):
                    self.gcs.broadcast(now, msg, *args)
        if self.last.state_received is None and now >= self.next_sim_hello:
            # until the vehicle answers, say hello often so that a SITL started after us finds us at once
            self.next_sim_hello = now + 0.1
            self.sim.send_heartbeat(now, self.heartbeat_args())
        if now >= self.next_1hz:
            self.next_1hz += 1.0
            if self.next_1hz < now:
                self.next_1hz = now + 1.0
            self.sim.send_heartbeat(now, self.heartbeat_args())  # the SITL learns its client from it
            if self.telemetry is not None:
                self.telemetry.publish_loop(self.loop_doc(now))
                self.telemetry.publish_status(self.status_doc(now))
            if self.tlog is not None:
                self.tlog.flush()
            if self.recorder is not None:
                self.recorder.flush()
            if self.ulog is not None:
                self.ulog.flush()

    def record(self, sample: TickSample) -> None:
        """One tick's sample: kept as the last one, into the state record and the telemetry (each only when
        configured; the telemetry decimated to telemetry.state_hz)."""
        self.last = sample
        self.status = sample.status
        if sample.state_received is not None:
            self.stream_clock.on_state(sample.t, sample.state_received)
        tm, rec = self.telemetry, self.recorder
        if rec is not None:
            rec.write(sample)
        if self.ulog is not None:
            self.ulog.record(sample, self.params.live)
        if tm is not None and tm.state_due(sample.t):
            tm.publish_state(sample.t, state_doc(sample))
