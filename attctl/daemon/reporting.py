"""What the daemon reports, and when: heartbeats, GCS streams, telemetry documents, the per-tick record.

`Reporter` assembles the documents from the flight, the loop statistics and the links
(`heartbeat_args`, `snapshot` for the GCS streams, `status_doc` / `loop_doc` /
`config_doc` for Zenoh), sends the streams that are due and the 1 Hz housekeeping
(sim-link heartbeat, loop and status telemetry, tlog and record flush), and records each
tick (`record`: state CSV row and telemetry sample). Decimated side outputs: they never
hold up the tick.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from typing import Any

from attctl.config.schema import to_dict
from attctl.config.sections import AttctlConfig
from attctl.control.commander import custom_mode_of
from attctl.control.controller import TickOutput
from attctl.daemon.loop import LoopStats
from attctl.daemon.recorder import StateRecorder
from attctl.daemon.sim_link import SimLink
from attctl.daemon.tick import Flight
from attctl.gcs.links import GcsLinks, Peer
from attctl.gcs.params import ParamService
from attctl.gcs.streams import Snapshot, StreamScheduler, build
from attctl.mavlink import codec as mio
from attctl.params.table import all_params

MAV = mio.MAV
_ZERO3 = (0.0, 0.0, 0.0)


class Reporter:
    """Documents, streams and records (module docstring). `telemetry`, `tlog` and `recorder` may be None."""

    def __init__(self, cfg: AttctlConfig, flight: Flight, params: ParamService, gcs: GcsLinks, sim: SimLink,
                 scheduler: StreamScheduler, stats: LoopStats, counters: Iterable[Counter[str]],
                 start: float) -> None:
        self.cfg = cfg
        self.flight = flight
        self.params = params
        self.gcs = gcs
        self.sim = sim
        self.scheduler = scheduler
        self.stats = stats
        self.counter_sources = tuple(counters)
        self.start = start
        self.telemetry: Any = None
        self.tlog: mio.TlogWriter | None = None
        self.recorder: StateRecorder | None = None
        self.thrust_max = flight.controller.thrust_max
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

    def heartbeat_args(self) -> tuple[int, int, int, int, int]:
        c = self.flight.commander
        base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV.MAV_MODE_FLAG_SAFETY_ARMED if c.armed else 0)
        return (MAV.MAV_TYPE_QUADROTOR, self.autopilot, base, custom_mode_of(c.effective_mode),
                int(c.system_state(self.flight.state is not None)))

    def config_doc(self) -> dict:
        live = self.params.live
        return {"config": to_dict(self.cfg), "params": dict(all_params(live)), "law": live.law,
                "mode": self.flight.commander.effective_mode}

    def status_doc(self, now: float) -> dict:
        c = self.flight.commander
        age = self.flight.state_age(now)
        peers = self.gcs.peer_counts()
        return {"armed": c.armed, "mode": c.effective_mode, "requested_mode": c.mode, "failsafe": c.failsafe_text(),
                "law": self.params.live.law,
                "links": {"sim": {"state_age_ms": None if age is None else age * 1000.0,
                                  "healthy": c.failsafe is None and age is not None},
                          "gcs_peers": peers.get("gcs", 0), "offboard_peers": peers.get("off", 0)},
                "counters": self.counters()}

    def loop_doc(self, now: float) -> dict:
        age = self.flight.state_age(now)
        return {"rate_hz": self.cfg.controller.rate_hz, "lockstep": self.flight.lockstep, **self.stats.doc(),
                "state_age_ms": None if age is None else age * 1000.0}

    def snapshot(self, now: float, health: bool = True) -> Snapshot:
        """What the streams report now; `health`: recompute the load and error count (else the last ones)."""
        fl = self.flight
        st, out, c = fl.state, fl.out, fl.commander
        if health:  # SYS_STATUS's load and error count: not for every stream's snapshot
            self._load = int(min(1000, self.stats.compute.summary()["p50"] / self.period_us * 1000))
            self._errors = sum(v for k, v in self.counters().items()
                               if "reject" in k or "refused" in k or "malformed" in k)
        load, errors = self._load, self._errors
        return Snapshot(now - self.start, self.heartbeat_args(), st.angles if st else _ZERO3,
                        st.rates if st else _ZERO3, out.ref, out.thrust / self.thrust_max, out.controls,
                        out.torque_cmd, out.torque, healthy=c.failsafe is None and st is not None,
                        prearm_ok=c.armed or c.arm_refusal(fl.state_age(now), fl.state_timeout()) is None,
                        load_permille=load, errors=errors, lyapunov=out.lyapunov)

    # -- sending ------------------------------------------------------------------------------------------------

    def send_stream(self, now: float, name: str, peer: Peer) -> None:
        """Stream `name` once, to one peer (MAV_CMD_REQUEST_MESSAGE)."""
        for msg, args in build(name, self.snapshot(now, health=name == "sys_status")):
            peer.reply(now, msg, *args)

    def status_changed(self, now: float) -> None:
        """The commander changed what the vehicle reports: status telemetry and a heartbeat at once."""
        if self.telemetry is not None:
            self.telemetry.publish_status(self.status_doc(now))
        self.gcs.broadcast(now, "heartbeat", *self.heartbeat_args())

    def side_outputs(self, now: float) -> None:
        """The GCS streams that are due, hellos to a silent vehicle, and the 1 Hz housekeeping."""
        due = self.scheduler.due(now, self.params.live.streams)
        if due:
            snap = self.snapshot(now, health="sys_status" in due)
            for name in due:
                for msg, args in build(name, snap):
                    self.gcs.broadcast(now, msg, *args)
        if self.flight.state is None and now >= self.next_sim_hello:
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

    def record(self, t: float, out: TickOutput) -> None:
        """One tick into the state record and the telemetry (each only when configured)."""
        tm, rec = self.telemetry, self.recorder
        if tm is not None and not tm.state_due(t):
            tm = None  # decimated away: do not build the sample
        if tm is None and rec is None:
            return
        fl = self.flight
        st = fl.state
        ang = st.angles if st is not None else _ZERO3
        rates = st.rates if st is not None else _ZERO3
        mode, armed = fl.commander.effective_mode, fl.commander.armed
        if rec is not None:
            rec.write(t, mode, armed, (*ang, *rates, *out.ref.angle, *out.ref.rate, *out.z1, *out.z2,
                                       *out.torque_cmd, *out.torque, out.thrust, *out.rotor_speed), out.saturated)
        if tm is not None:
            ly = out.lyapunov
            tm.publish_state(t, {
                "t": t, "seq": fl.seq, "law": self.params.live.law, "armed": armed, "mode": mode,
                "attitude": list(ang), "rates": list(rates), "ref": [float(v) for v in out.ref.angle],
                "ref_rate": [float(v) for v in out.ref.rate], "z1": list(out.z1), "z2": list(out.z2),
                "torque": list(out.torque_cmd), "torque_applied": list(out.torque), "thrust": out.thrust,
                "rotor_speed": list(out.rotor_speed), "saturated": out.saturated,
                **({} if ly is None else {"lyapunov": {
                    "V": list(ly.V), "V_region": ly.V_region, "in_region": list(ly.in_region),
                    "t_entry_s": None if ly.t_entry_s == (None, None, None) else list(ly.t_entry_s),
                    "T_s_bound": list(ly.T_s_bound)}})})
