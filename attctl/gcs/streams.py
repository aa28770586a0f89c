"""GCS telemetry streams: one builder per stream (PX4's streams/*.hpp), and their scheduler.

The list of streams is `attctl.config.sections.STREAMS` (name, message, default and highest rate,
ATC_SR_* parameter); this module gives each its builder — a function of a `Snapshot`
(what the vehicle is doing now, assembled by the service only when a stream is due)
returning the message(s) to send as (message name, encode arguments). `StreamScheduler`
keeps each stream's next due time on the stream clock, per GCS link once attached to them
(each link its own rates within its data rate).

Two clocks. The *stream clock* (`StreamClock`) says which stream is due when: sim time in lockstep (a
ground station sees each stream at its rate per sim second, whatever the plant's speed against the wall
clock, as PX4's lockstep SITL sends on its simulated clock), the monotonic clock otherwise. HEARTBEAT,
the link's liveness (`WALL_STREAMS`), and everything that protects a link against the network stay on
the *monotonic* clock (`now`): ground stations' link-loss timers, peer liveness and timeouts,
strangers' reply credit, the byte budget (`LinkBudget`, bytes per wall second) and the rate factor that
keeps the streams within it, and the paced work. So when the stream clock runs faster than the wall clock
(`sim.speed: max`), the streams' bytes per wall second grow by that factor and the rate factor may slow
them: a ground station then sees fewer than the configured rate per sim second, by what the link's data
rate (`links.data_rate`) leaves; within the budget it sees the configured rate.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from attctl.config.sections import STREAMS
from attctl.core.angles import euler_to_quat_scalar
from attctl.core.laws import Reference
from attctl.core.lyapunov import LyapunovSample
from attctl.gcs.links import BURST_BYTES_GUESS, STREAM_SHARE, GcsLink
from attctl.mavlink import codec as mio

MAV = mio.MAV
Vec3 = tuple[float, float, float]
Message = tuple[str, tuple[Any, ...]]

SENSORS = (MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO | MAV.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | MAV.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | MAV.MAV_SYS_STATUS_PREARM_CHECK)


@dataclass(frozen=True)
class Snapshot:
    """What the streams report, at one moment.

    uptime_s: seconds since the daemon started (time_boot_ms / time_usec count from it);
    heartbeat: HEARTBEAT's (type, autopilot, base_mode, custom_mode, system_status);
    angles rad, rates rad/s (zeros before the first state); ref the reference flown; thrust_norm the
    collective thrust / its maximum; controls the normalised rotor commands, one per rotor (N ≤ 16 reported);
    torque_cmd / torque the law's demand and what the rotors realise (N·m); healthy: vehicle state fresh and
    no failsafe; prearm_ok: arming would be allowed now, or the vehicle is armed; load_permille: loop compute
    time / period × 1000; errors: inputs refused so far; lyapunov: the live Lyapunov certificate (None for
    laws without one).
    """

    uptime_s: float
    heartbeat: tuple[int, int, int, int, int]
    angles: Vec3
    rates: Vec3
    ref: Reference
    thrust_norm: float
    controls: tuple[float, ...]
    torque_cmd: Vec3
    torque: Vec3
    healthy: bool
    prearm_ok: bool
    load_permille: int
    errors: int
    lyapunov: LyapunovSample | None = None
    time_unix_usec: int = 0  # the wall clock (µs since 1970), SYSTEM_TIME's time_unix_usec; 0 = unknown
    current_mode: tuple[int, int, int] = (0, 0, 0)  # CURRENT_MODE's (standard, custom, intended custom) mode

    @property
    def time_boot_ms(self) -> int:
        return int(self.uptime_s * 1000) & 0xFFFFFFFF

    @property
    def time_usec(self) -> int:
        return int(self.uptime_s * 1e6)


def _heartbeat(s: Snapshot) -> list[Message]:
    return [("heartbeat", s.heartbeat)]


#: SYS_STATUS battery fields of a vehicle without a battery monitor: "not measured", not a flat battery.
VOLTAGE_UNKNOWN, CURRENT_UNKNOWN, REMAINING_UNKNOWN = 0xFFFF, -1, -1


def _sys_status(s: Snapshot) -> list[Message]:
    """Sensors present and enabled; healthy while the vehicle state is fresh and no failsafe is on; the
    pre-arm bit healthy when arming would be allowed, and all the time while armed (as PX4)."""
    prearm = MAV.MAV_SYS_STATUS_PREARM_CHECK
    health = (SENSORS & ~prearm if s.healthy else 0) | (prearm if s.prearm_ok else 0)
    return [("sys_status", (SENSORS, SENSORS, health, s.load_permille, VOLTAGE_UNKNOWN, CURRENT_UNKNOWN,
                            REMAINING_UNKNOWN, 0, min(s.errors, 65535), 0, 0, 0, 0))]


def _attitude(s: Snapshot) -> list[Message]:
    return [("attitude", (s.time_boot_ms, *s.angles, *s.rates))]


def _attitude_quaternion(s: Snapshot) -> list[Message]:
    q = [float(v) for v in euler_to_quat_scalar(*s.angles)]
    return [("attitude_quaternion", (s.time_boot_ms, *q, *s.rates, [0.0, 0.0, 0.0, 0.0]))]


def _attitude_target(s: Snapshot) -> list[Message]:
    a = s.ref.angle
    q = list(euler_to_quat_scalar(float(a[0]), float(a[1]), float(a[2])))
    return [("attitude_target", (s.time_boot_ms, 0, q, *(float(v) for v in s.ref.rate), float(s.thrust_norm)))]


#: Outputs SERVO_OUTPUT_RAW carries (servo1..8, servo9..16 in its MAVLink 2 extension) and ACTUATOR_OUTPUT_STATUS.
SERVO_OUTPUTS, ACTUATOR_OUTPUTS = 16, 32


def _servo_output_raw(s: Snapshot) -> list[Message]:
    """The rotor commands as 1000–2000 µs on servo1..N (port 0; N ≤ 16, outputs beyond 16 are not reported),
    unused outputs 0."""
    pwm = [int(1000 + 1000 * min(1.0, max(0.0, c))) for c in s.controls[:SERVO_OUTPUTS]]
    pwm += [0] * (SERVO_OUTPUTS - len(pwm))
    return [("servo_output_raw", (s.time_usec & 0xFFFFFFFF, 0, *pwm))]


def _actuator_output_status(s: Snapshot) -> list[Message]:
    """active = N (the number of rotor commands), actuator[0..N-1] the normalised commands, the rest 0."""
    out = [float(c) for c in s.controls[:ACTUATOR_OUTPUTS]]
    return [("actuator_output_status", (s.time_usec, len(out), out + [0.0] * (ACTUATOR_OUTPUTS - len(out))))]


def _debug_vect(s: Snapshot) -> list[Message]:
    tu = s.time_usec
    return [("debug_vect", (b"TORQUE_CMD", tu, *(float(v) for v in s.torque_cmd))),
            ("debug_vect", (b"TORQUE", tu, *(float(v) for v in s.torque)))]


def _lyapunov(s: Snapshot) -> list[Message]:
    """NAMED_VALUE_FLOAT LYAP_V_R/P/Y (V per axis), LYAP_REG (the region's bound), LYAP_IN (bit i: axis i in it)."""
    ly = s.lyapunov
    if ly is None:
        return []
    tb = s.time_boot_ms
    bits = sum(1 << i for i in range(3) if ly.in_region[i])
    return [("named_value_float", (tb, name, float(v))) for name, v in
            ((b"LYAP_V_R", ly.V[0]), (b"LYAP_V_P", ly.V[1]), (b"LYAP_V_Y", ly.V[2]), (b"LYAP_REG", ly.V_region),
             (b"LYAP_IN", bits))]


#: Collective thrust (fraction of the maximum) at or below which an armed vehicle counts as on the ground: PX4's
#: MPC_THR_MIN default (0.12), the idle thrust its multicopter land detector calls "low throttle".
LANDED_THRUST = 0.12


def landed_state(armed: bool, thrust_norm: float) -> int:
    """MAV_LANDED_STATE of a vehicle without a land detector (no altitude, no vertical speed): disarmed → ON_GROUND
    (PX4's land detector reports landed whenever disarmed); armed with at most LANDED_THRUST → ON_GROUND (idle
    thrust cannot lift it); armed with more → IN_AIR."""
    if not armed or thrust_norm <= LANDED_THRUST:
        return int(MAV.MAV_LANDED_STATE_ON_GROUND)
    return int(MAV.MAV_LANDED_STATE_IN_AIR)


def _extended_sys_state(s: Snapshot) -> list[Message]:
    """EXTENDED_SYS_STATE as PX4's streams/EXTENDED_SYS_STATE.hpp sends it for a vehicle that is not a VTOL:
    vtol_state MAV_VTOL_STATE_UNDEFINED (PX4 sets MC/FW/transition only when `is_vtol`), landed_state as
    `landed_state`."""
    armed = bool(s.heartbeat[2] & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
    return [("extended_sys_state", (int(MAV.MAV_VTOL_STATE_UNDEFINED), landed_state(armed, s.thrust_norm)))]


def _system_time(s: Snapshot) -> list[Message]:
    """SYSTEM_TIME (PX4's streams/SYSTEM_TIME.hpp): the wall clock in µs since 1970 and time_boot_ms on the clock
    every other time_boot_ms counts (sim time in lockstep)."""
    return [("system_time", (int(s.time_unix_usec), s.time_boot_ms))]


BUILDERS: dict[str, Callable[[Snapshot], list[Message]]] = {
    "heartbeat": _heartbeat,
    "sys_status": _sys_status,
    "attitude": _attitude,
    "attitude_quaternion": _attitude_quaternion,
    "attitude_target": _attitude_target,
    "servo_output_raw": _servo_output_raw,
    "actuator_output_status": _actuator_output_status,
    "debug_vect": _debug_vect,
    "lyapunov": _lyapunov,
    "extended_sys_state": _extended_sys_state,
    "system_time": _system_time,
}
assert set(BUILDERS) == {sp.name for sp in STREAMS}, "every stream of attctl.config.sections.STREAMS needs a builder"

#: MAVLink message id → stream name (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE).
STREAM_BY_ID = {getattr(MAV, f"MAVLINK_MSG_ID_{sp.message}"): sp.name for sp in STREAMS}
STREAM_SPEC = {sp.name: sp for sp in STREAMS}


def _current_mode(s: Snapshot) -> list[Message]:
    return [("current_mode", s.current_mode)]


#: Messages built from a snapshot that are not streams: sent on request (MAV_CMD_REQUEST_MESSAGE) and on change.
ON_REQUEST: dict[str, Callable[[Snapshot], list[Message]]] = {"current_mode": _current_mode}


def build(name: str, snap: Snapshot) -> list[Message]:
    """The message(s) of stream `name` (or of an ON_REQUEST message) for this snapshot."""
    fn = BUILDERS.get(name) or ON_REQUEST[name]
    return fn(snap)


#: Phase offset between consecutive streams (s): streams whose periods are multiples of one another
#: (20 / 100 / 200 / 1000 ms) would otherwise fall due on the same tick and be built and sent in one burst
#: (measured: ~1 ms every 200 ms at the defaults, an overrun of a 1 kHz loop each time).
STREAM_PHASE_S = 0.0023
#: Streams built and sent per `due` call at most; the others stay due for the next call (the loop calls
#: again at once in lockstep, on the next tick in real time), so no tick pays for every stream at once.
STREAMS_PER_CALL = 2
#: Datagrams (messages × targets, both links) one `due` call may cause at most — one stream always goes,
#: however many it takes: with links.max_peers bounded, no peer count makes one call long.
DATAGRAMS_PER_CALL = 32
#: How often (monotonic s) a link's rate factor is recomputed from its rates, burst sizes, target count and
#: the stream clock's speed against the wall clock.
RATE_MULT_PERIOD = 0.25
#: Lockstep: wall seconds without a vehicle state after which the stream clock runs on the wall clock (no
#: plant yet, or it stopped: HEARTBEAT and the other streams keep going). Far above one plant step at any
#: speed it is run at (1 ms of sim time at 0.01x real time is 0.1 s).
STREAM_STALL_S = 0.25
#: Streams scheduled on the monotonic clock whatever the stream clock: HEARTBEAT is the link's liveness (a
#: ground station calls the vehicle lost after a few wall seconds without one, whatever the plant's speed).
WALL_STREAMS = frozenset({"heartbeat"})


class StreamClock:
    """The clock the stream schedule runs on (s): sim time in lockstep, the monotonic clock otherwise.

    In lockstep it advances by the sim time the vehicle states carry (`on_state`, each with the monotonic
    time it arrived). Before the first state, and whenever no state has come for `stall` wall seconds, it
    runs on the wall clock from where it stood; the next state carries on from there. It never goes back:
    a plant restarting at t = 0 (a new run) or stepping backwards adds nothing, the clock goes on. Not
    lockstep: `time(now)` is `now`. Pure: time comes in."""

    def __init__(self, lockstep: bool, start: float, stall: float = STREAM_STALL_S) -> None:
        self.lockstep = lockstep
        self.stall = stall
        self.base = 0.0  # the stream time at `at` (lockstep: 0 at `start`)
        self.at = start - stall  # monotonic time of the newest state (before the first: runs free from start)
        self.t: float | None = None  # sim time (s) of the newest state

    def time(self, now: float) -> float:
        """The stream time at monotonic `now`."""
        if not self.lockstep:
            return now
        return self.base + max(0.0, now - self.at - self.stall)

    def running_free(self, now: float) -> bool:
        """True when the stream clock follows the wall clock at `now` (not lockstep, or no recent state)."""
        return not self.lockstep or now - self.at > self.stall

    def on_state(self, t: float, received: float) -> None:
        """A vehicle state at sim time `t` (s) arrived at monotonic `received` (s)."""
        if not self.lockstep:
            return
        free = max(0.0, received - self.at - self.stall)  # what the clock ran on its own since the last state
        step = 0.0 if self.t is None or t < self.t else t - self.t
        self.base += free + step
        self.t, self.at = t, max(self.at, received)


class StreamScheduler:
    """Next due time of each stream at its rate (Hz, 0 = off); streams start staggered.

    The schedule runs on the stream clock `t` passed to `due` (module docstring; `t` defaults to `now`, the
    monotonic time, which everything else here uses), but for the streams of `WALL_STREAMS` (HEARTBEAT: the
    link's liveness, which ground stations time on their wall clock), which run on `now`. A stream clock
    that goes back (a new plant run from t = 0) restarts the schedule from there, staggered again: no
    stream waits for the old times.

    Alone it keeps one schedule. Attached to the GCS links (`attach`) it keeps one per link: each link runs
    a stream at its own rate (`LinkSchedule.overrides`, else the parameter's), slowed by the link's rate
    factor so that all its streams together stay within `STREAM_SHARE` of its data rate in bytes per wall
    second (the streams' bytes per stream-clock second times the stream clock's speed against the wall
    clock, measured every RATE_MULT_PERIOD; HEARTBEAT is never slowed); `due` then returns the streams due
    on any link and marks, on each link, the ones it sends there (`LinkSchedule.due`: `GcsLink.send` sends a
    stream message only on those links). The paced work (`pace`: the parameter transfers, the receiver's
    backlogs) runs at every `due` call first. `next_at`: when (stream clock) the next stream of the stream
    clock falls due, refreshed by every `due` call, `restart` and `attach` (a rate changed in between may
    make it late, never early)."""

    def __init__(self, now: float = 0.0) -> None:
        self.next_due = self._phased(now, now)
        self.links: tuple[GcsLink, ...] = ()
        self.paced: list[Callable[[float], None]] = []
        self.t = now  # the stream clock at the latest `due` call
        self.now = now  # the monotonic time then
        self.next_at = now
        self.restarts = 0  # schedules restarted because the stream clock went back
        self._mult_at = -1e18  # monotonic time of the latest rate-factor update
        self._mult_t = now  # the stream clock then

    @staticmethod
    def _phased(t: float, now: float, wall: dict[str, float] | None = None) -> dict[str, float]:
        """Staggered due times from stream time `t`; the wall-clock streams' from `now` (or kept from `wall`)."""
        out = {}
        for i, sp in enumerate(STREAMS):
            if sp.name in WALL_STREAMS:
                out[sp.name] = wall[sp.name] if wall is not None else now + i * STREAM_PHASE_S
            else:
                out[sp.name] = t + i * STREAM_PHASE_S
        return out

    def attach(self, links: Iterable[GcsLink], paced: Callable[[float], None] | None = None) -> None:
        """Schedule per link from now on (each link starts from the current phases)."""
        self.links = tuple(links)
        for lk in self.links:
            lk.schedule.attached = True
            lk.schedule.next_due = dict(self.next_due)
        self.next_at = min(self.next_at, *(v for n, v in self.next_due.items() if n not in WALL_STREAMS))
        if paced is not None:
            self.pace(paced)

    def pace(self, fn: Callable[[float], None]) -> None:
        """Run `fn(now)` at every `due` call, before the streams (GCS work paced with them)."""
        self.paced.append(fn)

    def link_rates(self, link: GcsLink, rates: dict[str, float]) -> dict[str, float]:
        """The rates (Hz) `link` runs its streams at now: its own or the parameters', times its rate factor."""
        sch, mult = link.schedule, link.schedule.rate_mult
        return {name: (hz if name == "heartbeat" else sch.rate(name, rates) * mult)
                for name, hz in rates.items()}

    def _update_rate_mult(self, now: float, rates: dict[str, float], speed: float = 1.0) -> None:
        """Each link's rate factor: its stream-clock streams' bytes per stream-clock second × `speed`
        (stream-clock s per wall s) within STREAM_SHARE of its data rate (bytes per wall s), less HEARTBEAT's."""
        for lk in self.links:
            sch = lk.schedule
            n = len(lk.targets(now)) if lk.udp is not None else 1
            fixed = demand = 0.0
            for name in rates:
                b = sch.burst_bytes.get(name, BURST_BYTES_GUESS) * n
                if name == "heartbeat":
                    fixed += rates[name] * b
                else:
                    demand += sch.rate(name, rates) * b * speed
            room = max(0.0, STREAM_SHARE * lk.policy.data_rate - fixed)
            sch.rate_mult = 1.0 if demand <= room else room / demand

    def _speed(self, now: float, t: float) -> float:
        """Stream-clock seconds per wall second since the last rate-factor update (1 when unknown)."""
        wall = now - self._mult_at
        if self._mult_at < -1e17 or wall <= 0.0 or t < self._mult_t:
            return 1.0
        return (t - self._mult_t) / wall

    def _restart_schedule(self, t: float) -> None:
        """The stream clock went back to `t`: every stream-clock schedule starts again from it, staggered."""
        self.restarts += 1
        self.next_due = self._phased(t, self.now, self.next_due)
        for lk in self.links:
            lk.schedule.next_due = self._phased(t, self.now, lk.schedule.next_due)
        self._mult_t = t

    def due(self, now: float, rates: dict[str, float], limit: int = STREAMS_PER_CALL,
            t: float | None = None) -> list[str]:
        """Up to `limit` streams due at stream time `t` (default: `now`; WALL_STREAMS at `now`), the most
        overdue first; their next time is advanced by one period (re-phased after a stall). The others stay
        due. `now` (monotonic s) is also for the links (targets, rate factor) and the paced work."""
        t = now if t is None else t
        if t < self.t:
            self._restart_schedule(t)
        self.t, self.now = t, now
        for fn in self.paced:
            fn(now)
        if not self.links:
            out = self._due_one(self.next_due, now, t, rates, limit)
        else:
            if now - self._mult_at >= RATE_MULT_PERIOD:
                speed = self._speed(now, t)
                self._mult_at, self._mult_t = now, t
                self._update_rate_mult(now, rates, speed)
            out = self._due_links(now, t, rates, limit)
        self.next_at = self.next_time(rates, float("inf"))
        return out

    def _due_links(self, now: float, t: float, rates: dict[str, float], limit: int) -> list[str]:
        due_on: dict[str, list[tuple[GcsLink, float]]] = {}  # stream → (link, Hz) where it is due
        lag: dict[str, float] = {}  # stream → how long it has been due (s of its clock), the most on any link
        for lk in self.links:
            nd = lk.schedule.next_due
            for name, hz in self.link_rates(lk, rates).items():
                late = (now if name in WALL_STREAMS else t) - nd[name]
                if hz > 0 and late >= 0:
                    due_on.setdefault(name, []).append((lk, hz))
                    lag[name] = max(lag.get(name, late), late)
        targets = {lk.name: (len(lk.targets(now)) if lk.udp is not None else 1) for lk in self.links}
        out: list[str] = []
        cost = 0
        for _, name in sorted((-late, n) for n, late in lag.items()):
            c = sum(lk.schedule.burst_msgs.get(name, 1) * targets[lk.name] for lk, _ in due_on[name])
            if out and (len(out) >= limit or cost + c > DATAGRAMS_PER_CALL):
                break
            out.append(name)
            cost += c
        sent: dict[str, list[str]] = {lk.name: [] for lk in self.links}
        for name in out:
            at = now if name in WALL_STREAMS else t
            for lk, hz in due_on[name]:
                sch = lk.schedule
                sent[lk.name].append(name)
                nxt = sch.next_due[name] + 1.0 / hz
                sch.next_due[name] = nxt if nxt > at else at + 1.0 / hz
        for lk in self.links:
            lk.schedule.due = frozenset(sent[lk.name])
        return out

    @staticmethod
    def _due_one(next_due: dict[str, float], now: float, t: float, rates: dict[str, float],
                 limit: int) -> list[str]:
        clock = {name: (now if name in WALL_STREAMS else t) for name in rates}
        ready = sorted((next_due[name] - clock[name], name) for name, hz in rates.items()
                       if hz > 0 and clock[name] >= next_due[name])
        out = []
        for _, name in ready[:limit]:
            out.append(name)
            period = 1.0 / rates[name]
            nxt = next_due[name] + period
            next_due[name] = nxt if nxt > clock[name] else clock[name] + period
        return out

    def _times(self, rates: dict[str, float], wall: bool) -> list[float]:
        if not self.links:
            return [self.next_due[n] for n, hz in rates.items() if hz > 0 and (n in WALL_STREAMS) == wall]
        return [lk.schedule.next_due[n] for lk in self.links
                for n, hz in self.link_rates(lk, rates).items() if hz > 0 and (n in WALL_STREAMS) == wall]

    def next_time(self, rates: dict[str, float], default: float) -> float:
        """When (stream clock) the next stream of the stream clock falls due (`default` if none runs)."""
        times = self._times(rates, False)
        return min(times) if times else default

    def next_wall_time(self, rates: dict[str, float], default: float) -> float:
        """When (monotonic s) the next stream of WALL_STREAMS falls due (`default` if none runs)."""
        times = self._times(rates, True)
        return min(times) if times else default

    def restart(self, names: Iterable[str], now: float, link: GcsLink | None = None) -> None:
        """Send these streams at the next `due` call (a rate was changed), on `link` or everywhere. `now` is
        the caller's monotonic time; a stream-clock stream is due from the stream clock's latest time (`t`),
        which the caller (a command handler) need not know."""
        names = tuple(names)
        for lk_due in [self.next_due, *(lk.schedule.next_due for lk in (self.links if link is None else (link,)))]:
            for n in names:
                lk_due[n] = now if n in WALL_STREAMS else self.t
        if any(n not in WALL_STREAMS for n in names):
            self.next_at = min(self.next_at, self.t)
