"""GCS telemetry streams: one builder per stream (PX4's streams/*.hpp), and their scheduler.

The list of streams is `attctl.config.sections.STREAMS` (name, message, default and highest rate,
ATC_SR_* parameter); this module gives each its builder — a function of a `Snapshot`
(what the vehicle is doing now, assembled by the service only when a stream is due)
returning the message(s) to send as (message name, encode arguments). `StreamScheduler`
keeps each stream's next due time on the monotonic clock, per GCS link once attached to them
(each link its own rates within its data rate).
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
    collective thrust / its maximum; controls the four normalised rotor commands; torque_cmd / torque
    the law's demand and what the rotors realise (N·m); healthy: vehicle state fresh and no failsafe;
    prearm_ok: arming would be allowed now, or the vehicle is armed; load_permille: loop compute time / period
    × 1000; errors: inputs refused so far; lyapunov: the live Lyapunov certificate (None for laws without one).
    """

    uptime_s: float
    heartbeat: tuple[int, int, int, int, int]
    angles: Vec3
    rates: Vec3
    ref: Reference
    thrust_norm: float
    controls: tuple[float, float, float, float]
    torque_cmd: Vec3
    torque: Vec3
    healthy: bool
    prearm_ok: bool
    load_permille: int
    errors: int
    lyapunov: LyapunovSample | None = None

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


def _servo_output_raw(s: Snapshot) -> list[Message]:
    pwm = [int(1000 + 1000 * min(1.0, max(0.0, c))) for c in s.controls] + [0] * 4
    return [("servo_output_raw", (s.time_usec & 0xFFFFFFFF, 0, *pwm))]


def _actuator_output_status(s: Snapshot) -> list[Message]:
    return [("actuator_output_status", (s.time_usec, 4, [float(c) for c in s.controls] + [0.0] * 28))]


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
}
assert set(BUILDERS) == {sp.name for sp in STREAMS}, "every stream of attctl.config.sections.STREAMS needs a builder"

#: MAVLink message id → stream name (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE).
STREAM_BY_ID = {getattr(MAV, f"MAVLINK_MSG_ID_{sp.message}"): sp.name for sp in STREAMS}
STREAM_SPEC = {sp.name: sp for sp in STREAMS}


def build(name: str, snap: Snapshot) -> list[Message]:
    """The message(s) of stream `name` for this snapshot."""
    return BUILDERS[name](snap)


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
#: How often (s) a link's rate factor is recomputed from its rates, burst sizes and target count.
RATE_MULT_PERIOD = 0.25


class StreamScheduler:
    """Next due time (monotonic s) of each stream at its rate (Hz, 0 = off); streams start staggered.

    Alone it keeps one schedule. Attached to the GCS links (`attach`) it keeps one per link: each link runs
    a stream at its own rate (`LinkSchedule.overrides`, else the parameter's), slowed by the link's rate
    factor so that all its streams together stay within `STREAM_SHARE` of its data rate (HEARTBEAT is
    never slowed); `due` then returns the streams due on any link and marks, on each link, the ones it
    sends there (`LinkSchedule.due`: `GcsLink.send` sends a stream message only on those links). The
    paced work (`pace`: the parameter transfers, the receiver's backlogs) runs at every `due` call first."""

    def __init__(self, now: float = 0.0) -> None:
        self.next_due = {sp.name: now + i * STREAM_PHASE_S for i, sp in enumerate(STREAMS)}
        self.links: tuple[GcsLink, ...] = ()
        self.paced: list[Callable[[float], None]] = []
        self._mult_at = -1e18

    def attach(self, links: Iterable[GcsLink], paced: Callable[[float], None] | None = None) -> None:
        """Schedule per link from now on (each link starts from the current phases)."""
        self.links = tuple(links)
        for lk in self.links:
            lk.schedule.attached = True
            lk.schedule.next_due = dict(self.next_due)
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

    def _update_rate_mult(self, now: float, rates: dict[str, float]) -> None:
        for lk in self.links:
            sch = lk.schedule
            n = len(lk.targets(now)) if lk.udp is not None else 1
            fixed = demand = 0.0
            for name in rates:
                b = sch.burst_bytes.get(name, BURST_BYTES_GUESS) * n
                if name == "heartbeat":
                    fixed += rates[name] * b
                else:
                    demand += sch.rate(name, rates) * b
            room = max(0.0, STREAM_SHARE * lk.policy.data_rate - fixed)
            sch.rate_mult = 1.0 if demand <= room else room / demand

    def due(self, now: float, rates: dict[str, float], limit: int = STREAMS_PER_CALL) -> list[str]:
        """Up to `limit` streams due at `now`, the most overdue first; their next time is advanced by one
        period (re-phased after a stall). The others stay due."""
        for fn in self.paced:
            fn(now)
        if not self.links:
            return self._due_one(self.next_due, now, rates, limit)
        if now - self._mult_at >= RATE_MULT_PERIOD:
            self._mult_at = now
            self._update_rate_mult(now, rates)
        due_on: dict[str, list[tuple[GcsLink, float]]] = {}  # stream → (link, Hz) where it is due
        first: dict[str, float] = {}  # stream → its earliest due time
        for lk in self.links:
            nd = lk.schedule.next_due
            for name, hz in self.link_rates(lk, rates).items():
                if hz > 0 and now >= nd[name]:
                    due_on.setdefault(name, []).append((lk, hz))
                    first[name] = min(first.get(name, nd[name]), nd[name])
        targets = {lk.name: (len(lk.targets(now)) if lk.udp is not None else 1) for lk in self.links}
        out: list[str] = []
        cost = 0
        for _, name in sorted((t, n) for n, t in first.items()):
            c = sum(lk.schedule.burst_msgs.get(name, 1) * targets[lk.name] for lk, _ in due_on[name])
            if out and (len(out) >= limit or cost + c > DATAGRAMS_PER_CALL):
                break
            out.append(name)
            cost += c
        sent: dict[str, list[str]] = {lk.name: [] for lk in self.links}
        for name in out:
            for lk, hz in due_on[name]:
                sch = lk.schedule
                sent[lk.name].append(name)
                nxt = sch.next_due[name] + 1.0 / hz
                sch.next_due[name] = nxt if nxt > now else now + 1.0 / hz
        for lk in self.links:
            lk.schedule.due = frozenset(sent[lk.name])
        return out

    def _due_one(self, next_due: dict[str, float], now: float, rates: dict[str, float], limit: int) -> list[str]:
        ready = sorted((next_due[name], name) for name, hz in rates.items() if hz > 0 and now >= next_due[name])
        out = []
        for _, name in ready[:limit]:
            out.append(name)
            period = 1.0 / rates[name]
            nxt = next_due[name] + period
            next_due[name] = nxt if nxt > now else now + period
        return out

    def next_time(self, rates: dict[str, float], default: float) -> float:
        """When the next stream falls due (`default` if none runs)."""
        if not self.links:
            times = [self.next_due[n] for n, hz in rates.items() if hz > 0]
        else:
            times = [lk.schedule.next_due[n] for lk in self.links
                     for n, hz in self.link_rates(lk, rates).items() if hz > 0]
        return min(times) if times else default

    def restart(self, names: Iterable[str], now: float, link: GcsLink | None = None) -> None:
        """Send these streams at the next opportunity (a rate was changed), on `link` or everywhere."""
        names = tuple(names)
        for n in names:
            self.next_due[n] = now
        for lk in self.links if link is None else (link,):
            for n in names:
                lk.schedule.next_due[n] = now
