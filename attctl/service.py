"""`attctl run`: the controller daemon.

Wires the pure core (law, reference filter, mixer) to the links: the sim link
to the vehicle or SITL, the GCS and offboard links to ground stations and
apps, Zenoh telemetry, the tlog and the state record. State machine:

    BOOT (no vehicle state yet) → STANDBY (disarmed, rotors 0) ⇄ ACTIVE (armed)
    any → CRITICAL failsafe on vehicle-state loss / sim step mismatch (rotors idle),
    back without a restart when valid state returns.

Modes (custom_mode laid out as PX4 does: main mode in bits 16–23, sub mode in
bits 24–31): OFFBOARD = main 6, HOLD = main 4 / sub 3, TRAJECTORY = main 4 / sub 4.
OFFBOARD with the setpoint stream lost for longer than its timeout flies HOLD
(heartbeat shows HOLD, status says `setpoint_lost`) and resumes OFFBOARD when
setpoints come back.

Clocks: in lockstep the tick runs once per vehicle-state message and the
daemon's control clock is the sim time it carries (setpoint timeouts
included); vehicle-state liveness and the GCS streams use the monotonic wall
clock (sim time stops when the vehicle does). In real time the loop runs on
absolute monotonic deadlines and uses the newest state, checking its age.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from attctl import mavlink_io as mio
from attctl.config import AttctlConfig, ConfigError, load_config, to_dict
from attctl.core.allocation import ScalarMixer
from attctl.core.angles import euler_to_quat, quat_to_euler, wrap_angle_scalar
from attctl.core.laws import LAW_IDS, AttitudeState, Reference, make_law
from attctl.core.reference import ScalarFilter, level_reference, paper_reference_scalar
from attctl.loop import FixedRateClock, RollingStats, apply_realtime
from attctl.params import PARAM_INDEX, PARAMS, LiveSettings, ParamError, all_params, get_param, set_param

MAV = mio.MAV

MODES = {"OFFBOARD": (6, 0), "HOLD": (4, 3), "TRAJECTORY": (4, 4)}
MODE_BY_NUMBERS = {v: k for k, v in MODES.items()}
#: ArduCopter-style mode numbers (custom_mode < 256), as MAVProxy sends them to a
#: vehicle it does not know as PX4: GUIDED → OFFBOARD, LOITER/POSHOLD/BRAKE → HOLD, AUTO → TRAJECTORY.
ARDU_MODES = {4: "OFFBOARD", 5: "HOLD", 16: "HOLD", 17: "HOLD", 3: "TRAJECTORY"}

ATTITUDE_IGNORE = 128
THROTTLE_IGNORE = 64
RATE_IGNORE = (1, 2, 4)

STREAM_MSG_IDS = {
    "heartbeat": MAV.MAVLINK_MSG_ID_HEARTBEAT,
    "sys_status": MAV.MAVLINK_MSG_ID_SYS_STATUS,
    "attitude": MAV.MAVLINK_MSG_ID_ATTITUDE,
    "attitude_target": MAV.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    "servo_output_raw": MAV.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    "actuator_output_status": MAV.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
    "debug_vect": MAV.MAVLINK_MSG_ID_DEBUG_VECT,
}
STREAM_BY_ID = {v: k for k, v in STREAM_MSG_IDS.items()}
#: Messages that change what the vehicle does: refused unsigned when signing is on.
PROTECTED = {"SET_ATTITUDE_TARGET", "COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "SET_MODE"}


def custom_mode_of(mode: str) -> int:
    main, sub = MODES[mode]
    return (main << 16) | (sub << 24)


def log(msg: str) -> None:
    print(f"[attctl {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


@dataclass
class VehicleState:
    """Newest valid vehicle state: t (s, vehicle clock), angles (φ, θ, ψ) rad, body rates (p, q, r)
    rad/s, received (monotonic s), t_us the vehicle time stamp exactly as sent (µs), which every
    HIL_ACTUATOR_CONTROLS answering this state must carry."""

    t: float
    angles: tuple[float, float, float]
    rates: tuple[float, float, float]
    received: float
    t_us: int


@dataclass
class Setpoint:
    """Newest valid SET_ATTITUDE_TARGET, converted: angles rad (None = attitude ignored), body-rate
    feed-forward rad/s (0 on ignored axes, clipped to the rate limit), thrust 0..1 (None = ignored),
    t on the control clock."""

    angles: np.ndarray | None
    rate_ff: tuple[float, float, float]
    thrust: float | None
    t: float


class Counters(dict):
    def inc(self, key: str, n: int = 1) -> None:
        self[key] = self.get(key, 0) + n


class Daemon:
    """The controller service. `run()` loops until stopped or `max_wall` seconds."""

    def __init__(self, cfg: AttctlConfig, tlog: str | None = None, max_wall: float | None = None) -> None:
        self.cfg = cfg
        self.max_wall = max_wall
        self.sysid, self.compid = cfg.links.sysid, cfg.links.compid
        self.live = LiveSettings.from_config(cfg)
        self.airframe = cfg.airframe.model()
        af = self.airframe
        # The per-tick path uses the scalar forms of attctl.core (tested equal to the array forms).
        self.mixer = ScalarMixer.from_airframe(af)
        self.thrust_max = 4.0 * af.thrust_coeff * af.rotor_speed_max**2
        self.period = 1.0 / cfg.controller.rate_hz
        self.period_us = int(round(1e6 / cfg.controller.rate_hz))
        self.lockstep = cfg.controller.lockstep
        self.euler_kinematics = cfg.controller.kinematics == "euler"
        sd = cfg.controller.signed_drag
        self.signed_drag = self.euler_kinematics if sd is None else sd
        if self.signed_drag and not self.euler_kinematics:
            raise ConfigError("controller.signed_drag: true needs controller.kinematics: euler (the paper laws "
                              "use the printed k·ω² drag)")
        self._inertia = self.airframe.inertia_array
        self._drag = self.airframe.drag_array
        self._build_law()
        self.filter = ScalarFilter(self.live.filter_params())
        self.counters = Counters()
        self.running = True

        key = None
        if cfg.signing.key_file:
            try:
                key = mio.signing_key_from_file(cfg.signing.key_file)
            except (OSError, ValueError) as exc:
                raise ConfigError(f"signing.key_file: {exc}") from exc
        self.signing = key is not None
        try:
            self.sim = mio.UdpLink(cfg.links.sim, name="sim link", peer_timeout=5.0, reply_to_peers=False)
            self.gcs = mio.UdpLink(cfg.links.gcs, local_port=cfg.links.gcs_local_port, name="GCS link")
            self.off = mio.UdpLink(cfg.links.offboard, local_port=cfg.links.offboard_local_port,
                                   name="offboard link")
        except ValueError as exc:
            raise ConfigError(f"links: {exc}") from exc
        self.sim_codec = mio.MavCodec(self.sysid, self.compid)
        self.sim_peer: tuple | None = None
        self.sim_peer_seen = 0.0
        self.gcs_codecs = {
            "gcs": mio.MavCodec(self.sysid, self.compid, key, cfg.signing.link_id),
            "off": mio.MavCodec(self.sysid, self.compid, key, cfg.signing.link_id),
        }
        self.links = {"gcs": self.gcs, "off": self.off}
        tlog = tlog or cfg.record.tlog
        self.tlog = mio.TlogWriter(tlog) if tlog else None
        self.state_file = open(cfg.record.state_file, "w") if cfg.record.state_file else None  # noqa: SIM115
        if self.state_file:
            self.state_file.write(STATE_HEADER + "\n")

        # Flight state
        self.armed = False
        self.mode = cfg.mode
        self.mode_entry_t: float | None = None
        self.sp_lost = False
        self.failsafe: str | None = None
        self.state: VehicleState | None = None
        self.last_tick_t: float | None = None
        self.setpoint: Setpoint | None = None
        self.hold_yaw = 0.0
        self.mismatch_run = 0
        self.seq = 0
        self.auto_arm_pending = cfg.safety.auto_arm
        # Last tick outputs (for streams and telemetry)
        self.ref = level_reference()
        self.z1 = np.zeros(3)
        self.z2 = np.zeros(3)
        self.torque_cmd = np.zeros(3)
        self.torque = np.zeros(3)
        self.thrust = 0.0
        self.rotor_speed = np.zeros(4)
        self.controls = [0.0] * 16
        self.saturated = False
        # Loop statistics
        self.lateness = RollingStats()
        self.compute = RollingStats()
        self.ticks = 0
        self.overruns = 0
        self.clock: FixedRateClock | None = None
        # Streams (wall clock)
        now = time.monotonic()
        self.next_stream = {n: now for n in STREAM_MSG_IDS}
        self.next_1hz = now + 1.0
        self.next_sim_hello = now
        self.last_text: dict[str, float] = {}
        self.start_wall = now
        self.gcs_heard: dict[str, float] = {}

        self.telemetry = None
        self._open_telemetry()

    # ------------------------------------------------------------------ setup
    def _build_law(self) -> None:
        self.law = make_law(self.live.law, self.live.law_params(), self.airframe, scalar=True,
                            kinematics=self.cfg.controller.kinematics, signed_drag=self.signed_drag)
        self._law_version = self.live.version

    def _open_telemetry(self) -> None:
        tc = self.cfg.telemetry
        if not tc.enabled:
            return
        try:
            from attctl import telemetry as tm
        except Exception as exc:  # zenoh missing or broken: fly without it
            log(f"warning: telemetry off: {exc}")
            return
        settings = tm.TelemetrySettings(
            enabled=True, mode=tc.mode, listen=tuple(tc.listen), connect=tuple(tc.connect),
            multicast_scouting=tc.multicast_scouting, gossip=tc.gossip,
            key_prefix=tc.key_prefix.format(sysid=self.sysid), state_hz=tc.state_hz)
        try:
            self.telemetry = tm.Telemetry(settings, log=log)
            self.telemetry.set_config_provider(self.config_doc)
            self.telemetry.open()
        except Exception as exc:
            log(f"warning: telemetry off: {exc}")
            self.telemetry = None

    def config_doc(self) -> dict:
        return {"config": to_dict(self.cfg), "params": dict(all_params(self.live)),
                "law": self.live.law, "mode": self.effective_mode()}

    # ------------------------------------------------------------------ events
    def event(self, text: str, severity: int = MAV.MAV_SEVERITY_INFO, key: str | None = None,
              min_interval: float = 0.0) -> None:
        """A STATUSTEXT to every GCS, a log line and a telemetry event (rate-limited by `key`)."""
        now = time.monotonic()
        if key is not None:
            if now - self.last_text.get(key, -1e9) < min_interval:
                return
            self.last_text[key] = now
        log(text)
        for name, link in self.links.items():
            pkt = self.gcs_codecs[name].encode("statustext", severity, text[:50].encode())
            self._send(link, name, pkt, now)
        if self.telemetry is not None:
            sev = {0: "emergency", 1: "alert", 2: "critical", 3: "error", 4: "warning", 5: "notice",
                   6: "info", 7: "debug"}.get(severity, "info")
            self.telemetry.publish_event(text, sev)

    def effective_mode(self) -> str:
        return "HOLD" if (self.mode == "OFFBOARD" and self.sp_lost) else self.mode

    def status_doc(self) -> dict:
        now = time.monotonic()
        age = None if self.state is None else (now - self.state.received) * 1000.0
        return {"armed": self.armed, "mode": self.effective_mode(), "requested_mode": self.mode,
                "failsafe": self.failsafe or ("setpoint_lost" if self.sp_lost else None),
                "law": self.live.law,
                "links": {"sim": {"state_age_ms": age, "healthy": self.failsafe is None and age is not None},
                          "gcs_peers": len(self.gcs.peers), "offboard_peers": len(self.off.peers)},
                "counters": dict(self.counters)}

    def _status_changed(self) -> None:
        if self.telemetry is not None:
            self.telemetry.publish_status(self.status_doc())
        self._send_heartbeats(time.monotonic())

    def set_armed(self, armed: bool, why: str) -> None:
        if armed == self.armed:
            return
        self.armed = armed
        if armed:
            self._reset_reference()
        self.event(f"{'Armed' if armed else 'Disarmed'} ({why})")
        self._status_changed()

    def set_mode(self, mode: str, why: str) -> None:
        t = self.last_tick_t if self.last_tick_t is not None else 0.0
        changed = mode != self.mode
        self.mode = mode
        self.sp_lost = False
        self.mode_entry_t = t
        self._reset_reference()
        if changed:
            self.event(f"Mode {mode} ({why})")
            self._status_changed()

    def set_failsafe(self, reason: str | None) -> None:
        if reason == self.failsafe:
            return
        prev = self.failsafe
        self.failsafe = reason
        if reason is None:
            self.event(f"Failsafe cleared ({prev}): vehicle state OK", MAV.MAV_SEVERITY_NOTICE)
            self._reset_reference()
        else:
            self.event(f"FAILSAFE {reason}: rotors idle", MAV.MAV_SEVERITY_CRITICAL)
            self._send_idle()
        self._status_changed()

    def _reset_reference(self) -> None:
        """Start the setpoint filter from the current attitude (no jump on arming or mode change)."""
        self.filter.params = self.live.filter_params()
        if self.state is not None:
            self.filter.reset(self.state.angles, np.clip(self.state.rates, -self.live.ref_rate_limit,
                                                         self.live.ref_rate_limit))
            self.hold_yaw = float(self.state.angles[2])

    # ------------------------------------------------------------------ I/O
    def _send(self, link: mio.UdpLink, name: str, pkt: bytes, now: float, addr: tuple | None = None) -> None:
        link.send(pkt, now, addr)
        if self.tlog is not None:
            self.tlog.write(pkt)

    def _broadcast(self, name: str, now: float, *args) -> None:
        """Encode message `name` for each GCS link (each has its own codec/signing) and send it to all."""
        for lname, link in self.links.items():
            pkt = self.gcs_codecs[lname].encode(name, *args)
            self._send(link, lname, pkt, now)

    def _send_idle(self) -> None:
        """Command idle rotors to the vehicle now (failsafe entry): `safety.idle_rotor_speed` when armed, else 0."""
        idle = self.cfg.safety.idle_rotor_speed / self.airframe.rotor_speed_max if self.armed else 0.0
        ctl = [min(1.0, idle)] * 4 + [0.0] * 12
        tus = self.state.t_us if self.state is not None else 0
        armed = MAV.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        pkt = self.sim_codec.encode("hil_actuator_controls", tus, ctl, armed, 1 if self.lockstep else 0)
        self._send(self.sim, "sim", pkt, time.monotonic())
        self.controls = ctl

    # ------------------------------------------------------------------ sim link
    def _sim_sender_ok(self, addr: tuple, now: float) -> bool:
        """Vehicle state is taken only from the vehicle: the configured sim remote (udpout), or for a
        listening sim link the first sender, replaced only once it has been silent for the state timeout."""
        if self.sim.remote is not None:
            return mio._same_addr(addr, self.sim.remote)
        if self.sim_peer is None or now - self.sim_peer_seen > self._state_timeout():
            self.sim_peer = addr
        if addr == self.sim_peer:
            self.sim_peer_seen = now
            return True
        return False

    def _handle_sim(self, now: float) -> None:
        for data, addr in self.sim.recv(now, 64):
            if not self._sim_sender_ok(addr, now):
                self.counters.inc("sim_foreign")
                self.event("Refused traffic on the sim link from a stranger", MAV.MAV_SEVERITY_WARNING,
                           key="sim_foreign", min_interval=5.0)
                continue
            msgs = self.sim_codec.decode(data)
            att = None
            t_us = None
            for m in msgs:
                if self.tlog is not None:
                    self.tlog.write(bytes(m.get_msgbuf()))
                mt = m.get_type()
                if mt == "ATTITUDE":
                    att = m
                elif mt == "HIL_STATE_QUATERNION":
                    t_us = m.time_usec
                    if att is None:
                        att = m
                elif mt == "HEARTBEAT":
                    pass
                else:
                    self.counters.inc("sim_ignored")
            if att is None:
                if not msgs:
                    self.counters.inc("sim_malformed")
                continue
            st = self._vehicle_state(att, t_us, now)
            if st is None:
                continue
            if self.lockstep:
                self._lockstep_tick(st, now)
            else:
                self.state = st

    def _vehicle_state(self, m, t_us: int | None, now: float) -> VehicleState | None:
        """Validate an ATTITUDE (or HIL_STATE_QUATERNION) into a VehicleState; None if refused."""
        try:
            if m.get_type() == "ATTITUDE":
                ang = (float(m.roll), float(m.pitch), float(m.yaw))
                if t_us is None:
                    t_us = int(m.time_boot_ms) * 1000
            else:
                q = [float(v) for v in m.attitude_quaternion]
                n = math.sqrt(sum(v * v for v in q)) if all(map(math.isfinite, q)) else math.nan
                if not abs(n - 1.0) <= self.cfg.safety.quat_tolerance:
                    self.counters.inc("state_rejected")
                    return None
                ang = tuple(quat_to_euler(np.array(q) / n).tolist())
            rates = (float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed))
        except (AttributeError, TypeError, ValueError):
            self.counters.inc("state_rejected")
            return None
        lim_a, lim_r = math.pi + 1e-3, self.cfg.safety.max_rate
        ok = all(math.isfinite(a) and abs(a) <= lim_a for a in ang) and \
            all(math.isfinite(r) and abs(r) <= lim_r for r in rates)
        if not ok:
            self.counters.inc("state_rejected")
            self.event("Vehicle state rejected (non-finite or out of range)", MAV.MAV_SEVERITY_WARNING,
                       key="state_rejected", min_interval=2.0)
            return None
        return VehicleState(t_us * 1e-6, ang, rates, now, int(t_us))

    def _lockstep_tick(self, st: VehicleState, now: float) -> None:
        prev = self.state
        self.state = st
        if prev is not None:
            dt_us = st.t_us - prev.t_us
            if dt_us < 0:
                self.event("Sim time went backwards: vehicle restarted; references re-anchored",
                           MAV.MAV_SEVERITY_NOTICE)
                self.last_tick_t = None
                self.mode_entry_t = st.t
                self._reset_reference()
            elif dt_us == 0:
                self.counters.inc("state_repeats")  # a resend: answer it again
            elif dt_us != self.period_us:
                self.mismatch_run += 1
                self.counters.inc("step_mismatch")
                if self.mismatch_run >= 3:
                    self.set_failsafe("sim_step_mismatch")
                    self.event(f"Sim step {dt_us} us != control period {self.period_us} us",
                               MAV.MAV_SEVERITY_CRITICAL, key="mismatch", min_interval=5.0)
            else:
                self.mismatch_run = 0
                if self.failsafe == "sim_step_mismatch":
                    self.set_failsafe(None)
        if self.failsafe == "state_lost":
            self.set_failsafe(None)
        t0 = time.perf_counter()
        self.tick(st.t, st.t_us)
        self.compute.add((time.perf_counter() - t0) * 1e6)

    # ------------------------------------------------------------------ control tick
    def tick(self, t: float, t_us: int) -> None:
        """One control step at control-clock time t (s); sends HIL_ACTUATOR_CONTROLS."""
        st = self.state
        dt = self.period if self.last_tick_t is None else min(max(t - self.last_tick_t, 0.0), 0.1)
        self.last_tick_t = t
        if self.mode_entry_t is None:
            self.mode_entry_t = t
            self._reset_reference()
        if self.auto_arm_pending and st is not None and self.failsafe is None:
            self.auto_arm_pending = False
            self.set_armed(True, "auto_arm")
        if self.live.version != self._law_version:
            self._build_law()
            self.filter.params = self.live.filter_params()
        self._check_setpoint(t)

        ok = st is not None and self.failsafe is None
        if ok:
            ref = self._reference(t, dt, st)
            u, z1, z2 = self.law.step(t, AttitudeState(st.angles, st.rates), ref)
            if not all(map(math.isfinite, u)):
                self.counters.inc("nonfinite_torque")
                u = (0.0, 0.0, 0.0)
            self.ref, self.z1, self.z2, self.torque_cmd = ref, z1, z2, u
            sp = self.setpoint
            if self.effective_mode() == "OFFBOARD" and sp is not None and sp.thrust is not None:
                thrust = sp.thrust * self.thrust_max
            else:
                thrust = self.airframe.hover_thrust
        else:
            u, thrust = (0.0, 0.0, 0.0), 0.0
        if ok and self.armed:
            w, self.thrust, self.torque, self.saturated = self.mixer.allocate(thrust, u)
            wm = self.airframe.rotor_speed_max
            ctl = [w[0] / wm, w[1] / wm, w[2] / wm, w[3] / wm]
            if not all(math.isfinite(c) and 0.0 <= c <= 1.0 for c in ctl):  # never emitted
                self.counters.inc("nonfinite_output")
                ctl = [0.0] * 4
            self.rotor_speed = w
        else:
            # disarmed: rotors 0; armed but in failsafe (no valid state): the configured idle speed
            idle = self.cfg.safety.idle_rotor_speed if self.armed else 0.0
            ctl = [min(1.0, idle / self.airframe.rotor_speed_max)] * 4
            self.rotor_speed = (idle,) * 4
            self.torque = (0.0, 0.0, 0.0)
            self.thrust = 0.0
            self.saturated = False
            if not self.armed and st is not None:
                self._reset_reference()
        self.controls = ctl + [0.0] * 12
        mode_flags = MAV.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        flags = MAV.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if self.lockstep else 0
        pkt = self.sim_codec.encode("hil_actuator_controls", t_us, self.controls, mode_flags, flags)
        self._send(self.sim, "sim", pkt, time.monotonic())
        self.ticks += 1
        self.seq += 1
        self._record(t)

    def _reference(self, t: float, dt: float, st: VehicleState) -> Reference:
        mode = self.effective_mode()
        if mode == "TRAJECTORY":
            return paper_reference_scalar(t - (self.mode_entry_t or 0.0))
        if mode == "HOLD":
            return self.filter.update(dt, (0.0, 0.0, self.hold_yaw))
        sp = self.setpoint
        assert sp is not None
        ff = sp.rate_ff
        if sp.angles is None:  # rate-only setpoint: integrate the commanded rates into the target
            target = tuple(wrap_angle_scalar(a + f * dt) for a, f in zip(self.filter.angle, ff, strict=True))
        else:
            target = sp.angles
        return self.filter.update(dt, target, ff)

    def _check_setpoint(self, t: float) -> None:
        if self.mode != "OFFBOARD":
            return
        sp = self.setpoint
        lost = sp is None or (t - sp.t) > self.live.setpoint_timeout or t < sp.t - 1.0
        if lost and not self.sp_lost:
            last = "none" if sp is None else f"{sp.t:.4f}"
            log(f"setpoint loss detected at t={t:.4f} s (last setpoint t={last} s, "
                f"timeout {self.live.setpoint_timeout:g} s)")
            self.sp_lost = True
            self._reset_reference()
            self.event("Offboard setpoints lost: holding level attitude", MAV.MAV_SEVERITY_WARNING)
            self._status_changed()
        elif not lost and self.sp_lost:
            self.sp_lost = False
            self._reset_reference()
            self.event("Offboard setpoints resumed: following them")
            self._status_changed()

    def _record(self, t: float) -> None:
        need_tm = self.telemetry is not None
        if not (need_tm or self.state_file):
            return
        st = self.state
        ang = st.angles if st is not None else (0.0, 0.0, 0.0)
        rates = st.rates if st is not None else (0.0, 0.0, 0.0)
        if self.state_file:
            row = [t, self.effective_mode(), int(self.armed), *ang, *rates, *self.ref.angle, *self.ref.rate,
                   *self.z1, *self.z2, *self.torque_cmd, *self.torque, self.thrust, *self.rotor_speed,
                   int(self.saturated)]
            self.state_file.write(",".join(x if isinstance(x, str) else f"{x:.9g}" for x in row) + "\n")
        if need_tm:
            self.telemetry.publish_state(t, {
                "t": t, "seq": self.seq, "law": self.live.law, "armed": self.armed,
                "mode": self.effective_mode(), "attitude": list(ang), "rates": list(rates),
                "ref": [float(v) for v in self.ref.angle], "ref_rate": [float(v) for v in self.ref.rate],
                "z1": [float(v) for v in self.z1], "z2": [float(v) for v in self.z2],
                "torque": [float(v) for v in self.torque_cmd], "torque_applied": [float(v) for v in self.torque],
                "thrust": self.thrust, "rotor_speed": [float(v) for v in self.rotor_speed],
                "saturated": self.saturated})

    # ------------------------------------------------------------------ GCS links
    def _handle_gcs(self, now: float, until: float) -> None:
        """Handle GCS traffic in small batches until `until` (monotonic s) or the sockets are empty,
        so that a flood on the GCS ports cannot starve the control tick."""
        busy = True
        while busy:
            busy = False
            for lname, link in self.links.items():
                batch = link.recv(now, 8)
                busy = busy or len(batch) == 8
                self._handle_batch(lname, link, batch, now)
            if time.monotonic() >= until:
                if busy:
                    self.counters.inc("gcs_deferred")
                return

    def _handle_batch(self, lname: str, link: mio.UdpLink, batch: list, now: float) -> None:
        codec = self.gcs_codecs[lname]
        for data, addr in batch:
            msgs = codec.decode(data)
            if not msgs:
                self.counters.inc("gcs_malformed")
            for m in msgs:
                if self.tlog is not None:
                    self.tlog.write(bytes(m.get_msgbuf()))
                try:
                    self._handle_msg(lname, link, codec, m, addr, now)
                except Exception as exc:  # a hostile message must never stop the loop
                    self.counters.inc("gcs_handler_errors")
                    log(f"handler error on {m.get_type()}: {type(exc).__name__}: {exc}")
                    self.event(f"Refused {m.get_type()}: {type(exc).__name__}", MAV.MAV_SEVERITY_WARNING,
                               key="handler", min_interval=2.0)

    def _for_us(self, m, sys_field: str = "target_system", comp_field: str | None = "target_component") -> bool:
        ts = getattr(m, sys_field, 0)
        if ts not in (0, self.sysid):
            return False
        if comp_field is None:
            return True
        return getattr(m, comp_field, 0) in (0, self.compid)

    def _reply(self, lname: str, link: mio.UdpLink, addr: tuple, now: float, name: str, *args) -> None:
        pkt = self.gcs_codecs[lname].encode(name, *args)
        self._send(link, lname, pkt, now, addr)

    def _handle_msg(self, lname, link, codec, m, addr, now) -> None:
        mt = m.get_type()
        if self.signing and mt in PROTECTED:
            sig = codec.signature_state(m)
            if sig != "signed":
                self.counters.inc("unsigned_refused" if sig == "unsigned" else "bad_signature_refused")
                self.event(f"Refused {sig} {mt} (signing on)", MAV.MAV_SEVERITY_WARNING, key="sign",
                           min_interval=2.0)
                return
        if mt == "HEARTBEAT":
            self.gcs_heard[lname] = now
        elif mt == "SET_ATTITUDE_TARGET":
            if self._for_us(m):
                self._on_setpoint(m)
            else:
                self.counters.inc("wrong_target")
        elif mt in ("COMMAND_LONG", "COMMAND_INT"):
            if self._for_us(m):
                self._on_command(lname, link, m, addr, now)
            else:
                self.counters.inc("wrong_target")
        elif mt == "PARAM_REQUEST_LIST":
            if self._for_us(m):
                for i, (name, value) in enumerate(all_params(self.live)):
                    self._reply(lname, link, addr, now, "param_value", name.encode(), value,
                                MAV.MAV_PARAM_TYPE_REAL32, len(PARAMS), i)
        elif mt == "PARAM_REQUEST_READ":
            if self._for_us(m):
                self._on_param_read(lname, link, m, addr, now)
        elif mt == "PARAM_SET":
            if self._for_us(m):
                self._on_param_set(lname, link, m, addr, now)
            else:
                self.counters.inc("wrong_target")
        elif mt == "FILE_TRANSFER_PROTOCOL":
            self._on_ftp(lname, link, m, addr, now)
        elif mt == "SET_MODE":
            if m.target_system == self.sysid:
                mode = self._decode_mode(m.custom_mode)
                if mode is None:
                    self.event(f"Unknown mode {m.custom_mode}", MAV.MAV_SEVERITY_WARNING)
                else:
                    self._try_mode(mode, "SET_MODE")
        elif mt == "MISSION_REQUEST_LIST":
            if self._for_us(m):  # no missions here: say so at once so that planners do not retry
                self._reply(lname, link, addr, now, "mission_count", m.get_srcSystem(), m.get_srcComponent(), 0,
                            getattr(m, "mission_type", 0))
        elif mt == "TIMESYNC":
            if m.tc1 == 0:  # a request: answer with our time (ns) as PX4 does
                self._reply(lname, link, addr, now, "timesync", int(time.monotonic() * 1e9), m.ts1)
        elif mt == "REQUEST_DATA_STREAM":
            pass  # ArduPilot-style stream requests: our streams run at their configured rates
        else:
            self.counters.inc("gcs_ignored")

    # setpoints
    def _on_setpoint(self, m) -> None:
        mask = int(m.type_mask)
        reason = None
        angles = None
        if not mask & ATTITUDE_IGNORE:
            q = np.array(m.q, dtype=float)
            n = float(np.linalg.norm(q)) if np.isfinite(q).all() else float("nan")
            if not math.isfinite(n) or abs(n - 1.0) > self.cfg.safety.quat_tolerance:
                reason = "quaternion not finite/unit"
            else:
                angles = quat_to_euler(q / n)
                if abs(angles[0]) > self.live.max_tilt or abs(angles[1]) > self.live.max_tilt:
                    reason = f"tilt beyond ATC_MAX_TILT {self.live.max_tilt:.2f} rad"
        rates = np.full(3, np.nan)
        for i, (bit, v) in enumerate(zip(RATE_IGNORE, (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate),
                                         strict=True)):
            if not mask & bit:
                if not math.isfinite(v) or abs(v) > self.cfg.safety.max_rate:
                    reason = reason or "body rate not finite/in range"
                rates[i] = v
        thrust = None
        if not mask & THROTTLE_IGNORE:
            th = float(m.thrust)
            if not (math.isfinite(th) and 0.0 <= th <= 1.0):
                reason = reason or "thrust not in [0, 1]"
            thrust = th
        if angles is None and np.isnan(rates).all() and thrust is None:
            reason = reason or "type_mask ignores everything"
        if reason is not None:
            self.counters.inc("setpoint_rejected")
            self.event(f"Setpoint rejected: {reason}", MAV.MAV_SEVERITY_WARNING, key="sp_rej", min_interval=1.0)
            return
        lim = self.live.ref_rate_limit
        rate_ff = tuple(0.0 if math.isnan(v) else min(max(float(v), -lim), lim) for v in rates)
        t = self.last_tick_t if self.last_tick_t is not None else 0.0
        self.setpoint = Setpoint(angles, rate_ff, thrust, t)
        self.counters.inc("setpoints")

    # commands
    def _ack(self, lname, link, addr, now, m, cmd: int, result: int) -> None:
        self._reply(lname, link, addr, now, "command_ack", cmd, result, 0, 0, m.get_srcSystem(),
                    m.get_srcComponent())

    def _on_command(self, lname, link, m, addr, now) -> None:
        cmd = int(m.command)
        p = [m.param1, m.param2, m.param3, m.param4]
        R = MAV
        if cmd == R.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                why = self._arm_refusal(now)
                if why:
                    self.event(f"Arming refused: {why}", R.MAV_SEVERITY_WARNING)
                    self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_TEMPORARILY_REJECTED)
                else:
                    self.set_armed(True, "command")
                    self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_ACCEPTED)
            elif p[0] == 0.0:
                self.set_armed(False, "command")
                self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_ACCEPTED)
            else:
                self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_DENIED)
        elif cmd == R.MAV_CMD_DO_SET_MODE:
            mode = None
            if all(math.isfinite(v) for v in p[:3]) and int(p[0]) & R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                mode = self._decode_mode_numbers(int(p[1]), int(p[2]))
            if mode is None:
                self.event(f"Mode {p[1]:g}/{p[2]:g} not supported", R.MAV_SEVERITY_WARNING)
                self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_DENIED)
            else:
                res = self._try_mode(mode, "command")
                self._ack(lname, link, addr, now, m, cmd, res)
        elif cmd == R.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = p[0], p[1]
            name = STREAM_BY_ID.get(int(msg_id)) if math.isfinite(msg_id) else None
            if name is None or not math.isfinite(interval):
                self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_DENIED)
                return
            if interval < 0:
                hz = 0.0
            elif interval == 0:
                hz = float(getattr(self.cfg.streams, name))
            else:
                hz = min(1e6 / interval, 1000.0)
            streams = dict(self.live.streams)
            streams[name] = hz
            self.live.streams = streams
            self.next_stream[name] = now
            self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_ACCEPTED)
        elif cmd == R.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid in STREAM_BY_ID:
                self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_ACCEPTED)
                self._send_stream(STREAM_BY_ID[mid], now, (lname, addr))
            elif mid == R.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_ACCEPTED)
                self._send_autopilot_version(lname, link, addr, now)
            else:
                self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_UNSUPPORTED)
        elif cmd == R.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_ACCEPTED)
            self._send_autopilot_version(lname, link, addr, now)
        else:
            self._ack(lname, link, addr, now, m, cmd, R.MAV_RESULT_UNSUPPORTED)

    @staticmethod
    def _decode_mode_numbers(main: int, sub: int) -> str | None:
        """PX4 main/sub mode numbers (or an ArduCopter-style number with sub 0) → our mode."""
        if (main, sub) in MODE_BY_NUMBERS:
            return MODE_BY_NUMBERS[(main, sub)]
        if main == 6:
            return "OFFBOARD"
        return ARDU_MODES.get(main) if sub == 0 else None

    def _decode_mode(self, custom_mode: int) -> str | None:
        """A SET_MODE custom_mode (PX4 layout, or a small ArduCopter-style number) → our mode."""
        if custom_mode < 256:
            return ARDU_MODES.get(custom_mode)
        return self._decode_mode_numbers((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    def _try_mode(self, mode: str, why: str) -> int:
        if mode == "OFFBOARD":
            sp = self.setpoint
            t = self.last_tick_t or 0.0
            if sp is None or (t - sp.t) > self.live.setpoint_timeout:
                self.event("OFFBOARD refused: no setpoint stream", MAV.MAV_SEVERITY_WARNING)
                return MAV.MAV_RESULT_TEMPORARILY_REJECTED
        self.set_mode(mode, why)
        return MAV.MAV_RESULT_ACCEPTED

    def _arm_refusal(self, now: float) -> str | None:
        if self.failsafe:
            return f"failsafe {self.failsafe}"
        if self.state is None:
            return "no vehicle state"
        if now - self.state.received > self._state_timeout():
            return "vehicle state stale"
        return None

    # parameters
    def _param_value(self, lname, link, addr, now, name: str, to_all: bool = False) -> None:
        args = (name.encode(), get_param(self.live, name), MAV.MAV_PARAM_TYPE_REAL32, len(PARAMS),
                PARAM_INDEX[name])
        if to_all:
            self._broadcast("param_value", now, *args)
            if not any(mio._same_addr(addr, a) for a in link.targets(now)):
                self._reply(lname, link, addr, now, "param_value", *args)
        else:
            self._reply(lname, link, addr, now, "param_value", *args)

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", errors="replace")
        return str(raw).split("\x00", 1)[0].strip()

    def _on_param_read(self, lname, link, m, addr, now) -> None:
        name = self._param_name(m.param_id)
        if m.param_index >= 0:
            if m.param_index < len(PARAMS):
                name = PARAMS[m.param_index].name
            else:
                name = ""
        if name in PARAM_INDEX:
            self._param_value(lname, link, addr, now, name)
        else:
            self.counters.inc("param_unknown")
            self.event(f"Unknown parameter {name[:20]!r}", MAV.MAV_SEVERITY_WARNING, key="pu", min_interval=0.5)

    def _on_param_set(self, lname, link, m, addr, now) -> None:
        name = self._param_name(m.param_id)
        try:
            value = float(m.param_value)
            self.live = set_param(self.live, name, value)
        except ParamError as exc:
            self.counters.inc("param_refused")
            key = f"param:{name}" if name in PARAM_INDEX else "param:unknown"  # a flood says it once per 0.2 s
            self.event(str(exc)[:50], MAV.MAV_SEVERITY_WARNING, key=key, min_interval=0.2)
            if name in PARAM_INDEX:
                self._param_value(lname, link, addr, now, name)
            return
        self.event(f"{name} = {get_param(self.live, name):g}"[:50])
        log(f"parameter {name} set at t={self.last_tick_t or 0.0:.4f} s, applied from the next tick")
        self._param_value(lname, link, addr, now, name, to_all=True)

    def _on_ftp(self, lname, link, m, addr, now) -> None:
        """Answer any MAVLink FTP request with a NAK (no FTP here: use the parameter protocol)."""
        pl = bytes(m.payload)
        seq = int.from_bytes(pl[0:2], "little") if len(pl) >= 2 else 0
        session = pl[2] if len(pl) > 2 else 0
        req_opcode = pl[3] if len(pl) > 3 else 0
        nak = bytearray(251)
        nak[0:2] = ((seq + 1) % 65536).to_bytes(2, "little")
        nak[2] = session
        nak[3] = 129  # NAK
        nak[4] = 1  # size
        nak[5] = req_opcode
        nak[12] = 7  # error: UnknownCommand (FTP not supported)
        self._reply(lname, link, addr, now, "file_transfer_protocol", 0, m.get_srcSystem(), m.get_srcComponent(),
                    bytes(nak))

    def _send_autopilot_version(self, lname, link, addr, now) -> None:
        caps = (MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | MAV.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        self._reply(lname, link, addr, now, "autopilot_version", caps, 0x00010000, 0, 0, 0, bytes(8), bytes(8),
                    bytes(8), 0, 0, self.sysid)

    # ------------------------------------------------------------------ streams
    def _heartbeat_args(self) -> tuple:
        base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= MAV.MAV_MODE_FLAG_SAFETY_ARMED
        if self.failsafe:
            status = MAV.MAV_STATE_CRITICAL
        elif self.state is None:
            status = MAV.MAV_STATE_BOOT
        elif self.armed:
            status = MAV.MAV_STATE_ACTIVE
        else:
            status = MAV.MAV_STATE_STANDBY
        return (MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_GENERIC, base,
                custom_mode_of(self.effective_mode()), status)

    def _send_heartbeats(self, now: float) -> None:
        self._broadcast("heartbeat", now, *self._heartbeat_args())

    def _send_stream(self, name: str, now: float, only: tuple | None = None) -> None:
        st = self.state
        tb = int((now - self.start_wall) * 1000) & 0xFFFFFFFF
        ang = st.angles if st is not None else (0.0, 0.0, 0.0)
        rates = st.rates if st is not None else (0.0, 0.0, 0.0)
        if name == "heartbeat":
            args = self._heartbeat_args()
        elif name == "sys_status":
            sensors = (MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO | MAV.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                       | MAV.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | MAV.MAV_SYS_STATUS_PREARM_CHECK)
            health = sensors if self.failsafe is None and st is not None else 0
            if self._arm_refusal(now) is not None:
                health &= ~MAV.MAV_SYS_STATUS_PREARM_CHECK
            load = int(min(1000, self.compute.summary()["p50"] / (self.period * 1e6) * 1000))
            rej = sum(v for k, v in self.counters.items() if "reject" in k or "refused" in k or "malformed" in k)
            args = (sensors, sensors, health, load, 0, -1, -1, 0, min(rej, 65535), 0, 0, 0, 0)
        elif name == "attitude":
            args = (tb, *map(float, ang), *map(float, rates))
        elif name == "attitude_target":
            q = euler_to_quat(self.ref.angle).tolist()
            thr = self.thrust / self.thrust_max if self.thrust_max > 0 else 0.0
            args = (tb, 0, q, *map(float, self.ref.rate), float(thr))
        elif name == "servo_output_raw":
            pwm = [int(1000 + 1000 * min(1.0, max(0.0, c))) for c in self.controls[:4]] + [0] * 4
            args = (int((now - self.start_wall) * 1e6) & 0xFFFFFFFF, 0, *pwm)
        elif name == "actuator_output_status":
            args = (int((now - self.start_wall) * 1e6), 4, [float(c) for c in self.controls[:16]] + [0.0] * 16)
        elif name == "debug_vect":
            tu = int((now - self.start_wall) * 1e6)
            if only is None:
                self._broadcast("debug_vect", now, b"TORQUE_CMD", tu, *map(float, self.torque_cmd))
            else:
                self._reply(only[0], self.links[only[0]], only[1], now, "debug_vect", b"TORQUE_CMD", tu,
                            *map(float, self.torque_cmd))
            args = (b"TORQUE", tu, *map(float, self.torque))
        else:
            return
        if only is None:
            self._broadcast(name, now, *args)
        else:
            self._reply(only[0], self.links[only[0]], only[1], now, name, *args)

    def _side_outputs(self, now: float) -> None:
        for name, hz in self.live.streams.items():
            if hz <= 0:
                continue
            if now >= self.next_stream[name]:
                self._send_stream(name, now)
                nxt = self.next_stream[name] + 1.0 / hz
                self.next_stream[name] = nxt if nxt > now else now + 1.0 / hz
        if self.state is None and now >= self.next_sim_hello:
            # until the vehicle answers, say hello often so that a SITL started after us finds us at once
            self.next_sim_hello = now + 0.1
            self._send(self.sim, "sim", self.sim_codec.encode("heartbeat", *self._heartbeat_args()), now)
        if now >= self.next_1hz:
            self.next_1hz += 1.0
            if self.next_1hz < now:
                self.next_1hz = now + 1.0
            # the SITL learns its client from our heartbeat
            self._send(self.sim, "sim", self.sim_codec.encode("heartbeat", *self._heartbeat_args()), now)
            if self.telemetry is not None:
                self.telemetry.publish_loop(self.loop_doc(now))
                self.telemetry.publish_status(self.status_doc())
            if self.tlog is not None:
                self.tlog.flush()
            if self.state_file:
                self.state_file.flush()

    def loop_doc(self, now: float) -> dict:
        age = None if self.state is None else (now - self.state.received) * 1000.0
        return {"rate_hz": self.cfg.controller.rate_hz, "lockstep": self.lockstep, "ticks": self.ticks,
                "overruns": self.overruns, "lateness_us": self.lateness.summary(),
                "compute_us": self.compute.summary(), "state_age_ms": age}

    def _state_timeout(self) -> float:
        """Wall-clock age (s) beyond which the vehicle state counts as lost."""
        return self.cfg.safety.lockstep_state_timeout if self.lockstep else self.live.state_timeout

    def _check_state_age(self, now: float) -> None:
        st = self.state
        if st is None:
            return
        stale = now - st.received > self._state_timeout()
        if stale and self.failsafe is None:
            self.set_failsafe("state_lost")
        elif not stale and self.failsafe == "state_lost" and not self.lockstep:
            self.set_failsafe(None)

    # ------------------------------------------------------------------ main loop
    def stop(self, *_args) -> None:
        self.running = False

    def run(self) -> int:
        cfg = self.cfg
        apply_realtime(cfg.controller.realtime_priority, list(cfg.controller.cpu_affinity), log)
        mode_txt = "lockstep" if self.lockstep else f"real time {cfg.controller.rate_hz:g} Hz"
        log(f"attctl run: sysid {self.sysid}, law {self.live.law.upper()}, {mode_txt}, mode {self.mode}; "
            f"sim {cfg.links.sim}, GCS {cfg.links.gcs} (local {self.gcs.local_address[1]}), "
            f"offboard {cfg.links.offboard} (local {self.off.local_address[1]})"
            + (", signing on" if self.signing else ""))
        # The machine-readable line whoever started us waits for: every socket is bound.
        ready = {"sysid": self.sysid, "sim_local_port": self.sim.local_address[1],
                 "gcs_local_port": self.gcs.local_address[1], "offboard_local_port": self.off.local_address[1],
                 "zenoh_listen": self.telemetry.endpoints["listen"] if self.telemetry is not None else []}
        log("ready " + json.dumps(ready))
        now = time.monotonic()
        self._send(self.sim, "sim", self.sim_codec.encode("heartbeat", *self._heartbeat_args()), now)
        self._send_heartbeats(now)
        socks = [self.sim.sock, self.gcs.sock, self.off.sock]
        if not self.lockstep:
            self.clock = FixedRateClock(cfg.controller.rate_hz)
        deadline_wall = None if self.max_wall is None else now + self.max_wall
        spin = cfg.controller.spin_us * 1e-6
        while self.running:
            now = time.monotonic()
            if deadline_wall is not None and now >= deadline_wall:
                break
            if self.clock is not None:
                ttd = self.clock.time_to_deadline()
                if 0.0 < ttd <= spin:  # the last stretch before the deadline: spin, don't sleep
                    while self.clock.time_to_deadline() > 0.0:
                        pass
                    ttd = 0.0
                timeout = max(0.0, ttd - spin)
            else:
                timeout = 0.02
            timeout = min(timeout, max(0.0, min(self.next_stream.values(), default=now) - now), 0.02)
            try:
                readable, _, _ = select.select(socks, [], [], timeout)
            except InterruptedError:
                continue
            now = time.monotonic()
            if self.sim.sock in readable:
                self._handle_sim(now)
            if self.clock is not None and self.clock.time_to_deadline() <= 0:
                self._realtime_tick()
                now = time.monotonic()
            if self.gcs.sock in readable or self.off.sock in readable:
                if self.clock is not None:  # leave the next deadline alone
                    until = self.clock.next_deadline - 0.25 * self.clock.period
                else:  # lockstep: the SITL waits for us; answer it again within ~2 ms
                    until = now + 0.002
                self._handle_gcs(now, max(until, now + 50e-6))
            self._check_state_age(now)
            self._side_outputs(now)
        self.shutdown()
        return 0

    def _realtime_tick(self) -> None:
        assert self.clock is not None
        t_start = time.monotonic()
        late = self.clock.advance(t_start)
        self.lateness.add(max(0.0, late) * 1e6)
        self.overruns = self.clock.overruns
        t = self.clock.start + self.clock.k * self.clock.period
        self._check_state_age(t_start)  # clear (or raise) the state-loss failsafe before this tick
        p0 = time.perf_counter()
        self.tick(t, int(t * 1e6))
        self.compute.add((time.perf_counter() - p0) * 1e6)

    def shutdown(self) -> None:
        """Rotors commanded to zero first, then final statistics, then close everything."""
        self.armed = False
        for _ in range(3):
            tus = self.state.t_us if self.state is not None else 0
            pkt = self.sim_codec.encode("hil_actuator_controls", tus, [0.0] * 16, 0,
                                        1 if self.lockstep else 0)
            self._send(self.sim, "sim", pkt, time.monotonic())
        now = time.monotonic()
        self._send_heartbeats(now)
        doc = self.loop_doc(now)
        doc["counters"] = dict(self.counters)
        log("stopped: rotors commanded to zero; " + json.dumps(doc))
        if self.telemetry is not None:
            try:
                self.telemetry.publish_status(self.status_doc())
                self.telemetry.close()
            except Exception as exc:
                log(f"warning: telemetry close: {exc}")
        if self.tlog is not None:
            self.tlog.close()
        if self.state_file:
            self.state_file.close()
        for link in (self.sim, self.gcs, self.off):
            link.close()


STATE_HEADER = ",".join(
    ["t", "mode", "armed", "roll", "pitch", "yaw", "p", "q", "r", "ref_roll", "ref_pitch", "ref_yaw",
     "ref_rate_roll", "ref_rate_pitch", "ref_rate_yaw", "z1_roll", "z1_pitch", "z1_yaw", "z2_roll", "z2_pitch",
     "z2_yaw", "u2_cmd", "u3_cmd", "u4_cmd", "u2", "u3", "u4", "thrust", "w1", "w2", "w3", "w4", "saturated"])


def instance_sets(n: int) -> list[str]:
    """The --set overrides that make this daemon vehicle instance n of several (PX4's port layout)."""
    if n == 0:
        return []
    return [f"links.sysid={n + 1}", f"links.sim=udpout:127.0.0.1:{4560 + n}", f"links.gcs_local_port={18570 + n}",
            f"links.offboard=udpout:127.0.0.1:{14540 + n}", f"links.offboard_local_port={14580 + n}"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attctl run", description="The attctl controller daemon.")
    p.add_argument("-c", "--config", help="controller config YAML (default: embedded defaults)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set controller.k1=3")
    p.add_argument("--instance", type=int, default=0, metavar="N",
                   help="vehicle instance N (as PX4's -i): sysid N+1, sim port 4560+N, offboard ports "
                        "14540+N / 14580+N, GCS local port 18570+N; --set still overrides")
    p.add_argument("--tlog", help="record all MAVLink traffic to this .tlog file")
    p.add_argument("--duration", type=float, help="stop after this many wall-clock seconds")
    p.add_argument("--print-config", action="store_true", help="print the effective config as YAML and exit")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if not (0 <= args.instance <= 254):
        raise ConfigError(f"--instance: {args.instance} out of range [0, 254]")
    cfg = load_config(AttctlConfig, args.config, instance_sets(args.instance) + list(args.set))
    if args.print_config:
        import yaml

        print(yaml.safe_dump(to_dict(cfg), sort_keys=False, allow_unicode=True))
        return 0
    for fname in (args.tlog, cfg.record.tlog, cfg.record.state_file):
        if fname and not Path(fname).resolve().parent.is_dir():
            raise ConfigError(f"output directory of {fname} does not exist")
    try:
        daemon = Daemon(cfg, tlog=args.tlog, max_wall=args.duration)
    except mio.LinkError as exc:
        print(f"attctl run: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, daemon.stop)
    signal.signal(signal.SIGTERM, daemon.stop)
    return daemon.run()


__all__ = ["Daemon", "main", "LAW_IDS"]
