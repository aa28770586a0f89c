"""ULog encoding: the per-tick sample as PX4's ULog messages (docs.px4.io "ULog File Format"). Pure: bytes out,
no I/O (the file is attctl.daemon.ulog_writer's).

A file is the 16-byte header (magic ``ULog\\x01\\x12\\x35``, version 1, uint64 start time in µs), the definitions
section ('B' flag bits first, 'I' info, 'F' formats, 'P' parameters with their values at start) and the data
section ('A' subscriptions, then per tick one 'D' message per topic, 'P' for a changed parameter, 'L' logged
strings, 'S' sync). Every message is ``uint16 msg_size, uint8 msg_type`` + msg_size bytes; data is packed
little-endian as the format lists it (no padding); every topic's first field is ``uint64_t timestamp``: the
tick's control time (sim time in lockstep) in µs.

Topics (PX4's names where the quantity is the same; the units are attctl's and said where they differ):
- vehicle_attitude: q (w, x, y, z) from the Euler attitude; vehicle_angular_velocity: xyz (rad/s);
- vehicle_attitude_setpoint: q_d from the reference ξ_d, thrust_body (0, 0, −u1/u1_max);
- vehicle_rates_setpoint: roll, pitch, yaw = α = ω − z2, the backstepping virtual control (rad/s), thrust_body;
- vehicle_torque_setpoint: xyz = the law's torque demand (N·m; PX4's is normalised);
- actuator_motors: control[n] = the normalised rotor commands (HIL_ACTUATOR_CONTROLS); actuator_outputs:
  noutputs = n, output[n] = rotor speeds (rad/s);
- vehicle_status (first tick and each change): arming_state (1 disarmed, 2 armed), nav_state (PX4's numbers:
  3 AUTO_MISSION = TRAJECTORY, 4 AUTO_LOITER = HOLD, 14 OFFBOARD), failsafe, vehicle_type 1 (rotary wing);
- attctl_state and attctl_law: generated from the sample's field table (attctl.control.sample.FIELDS): every
  state-record column (`RECORD_TOPIC` says which topic: z1, z2, torque_cmd in attctl_law, the rest in
  attctl_state; field = the FIELDS name, vectors as arrays, `mode` as its nav_state number, `t` as double);
  attctl_law adds the law (ATC_LAW number), the live Lyapunov certificate (V[3], V_region, in_region[3],
  T_s_bound[3]; NaN for the laws it does not cover) and the loop timing: dt (control s since the previous
  tick) and latency (monotonic s from the state's arrival to the record).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from attctl.control.sample import RECORD_FIELDS, ROTORS, TickSample, record_columns
from attctl.core.angles import euler_to_quat_scalar
from attctl.core.registry import LAW_IDS

MAGIC = b"ULog\x01\x12\x35"
FILE_VERSION = 1
SYNC_MAGIC = bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))
#: PX4's vehicle_status.nav_state numbers of our modes (the HEARTBEAT's custom modes: AUTO MISSION, AUTO
#: LOITER, OFFBOARD)
NAV_STATE = {"TRAJECTORY": 3, "HOLD": 4, "OFFBOARD": 14}
ARMING_DISARMED, ARMING_ARMED = 1, 2
#: attctl.control.events.Severity (MAV_SEVERITY 0..7) → the 'L' message's log level ('0'..'7')
LEVEL_CHARS = b"01234567"
#: State-record fields carried by attctl_law (the others by attctl_state)
LAW_FIELDS = ("z1", "z2", "torque_cmd")
_CODES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
          "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?", "char": "c"}
_NAN3 = (math.nan, math.nan, math.nan)


def message(kind: str, payload: bytes) -> bytes:
    """One ULog message: uint16 msg_size (payload bytes), uint8 msg_type, the payload."""
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def file_header(start_us: int) -> bytes:
    """The 16-byte file header: magic, version, the logging start time (µs)."""
    return MAGIC + bytes((FILE_VERSION,)) + struct.pack("<Q", start_us)


def flag_bits() -> bytes:
    """'B': compat flags, incompat flags (none: no appended data), three appended offsets (0)."""
    return message("B", bytes(8) + bytes(8) + bytes(24))


def _key_value(type_name: str, key: str, value: str | int | float) -> bytes:
    if isinstance(value, str):
        raw = value.encode()
        head = f"char[{len(raw)}] {key}".encode()
    else:
        raw = struct.pack("<" + _CODES[type_name], value)
        head = f"{type_name} {key}".encode()
    return bytes((len(head),)) + head + raw


def info(key: str, value: str | int, type_name: str = "char") -> bytes:
    """'I': one information item (a string, or an integer of `type_name`)."""
    return message("I", _key_value(type_name, key, value))


def parameter(name: str, value: float) -> bytes:
    """'P': a float parameter (the definitions section: its value at start; the data section: a change)."""
    return message("P", _key_value("float", name, float(value)))


def logged_string(level: int, t_us: int, text: str) -> bytes:
    """'L': a logged string (MAV_SEVERITY `level` 0..7) at `t_us` µs."""
    lv = LEVEL_CHARS[min(7, max(0, int(level)))]
    return message("L", struct.pack("<BQ", lv, t_us) + text.encode("utf-8", "replace"))


def sync() -> bytes:
    """'S': the sync magic (a reader finds its way back after corruption)."""
    return message("S", SYNC_MAGIC)


@dataclass(frozen=True)
class Topic:
    """One logged topic: name, subscription id and its fields as (type, name, array size; 0: scalar), the
    first one ``uint64_t timestamp``. `pack(*values)` builds its 'D' message (the timestamp first)."""

    name: str
    msg_id: int
    fields: tuple[tuple[str, str, int], ...]

    @property
    def struct(self) -> struct.Struct:
        codes = "".join((str(n) if n else "") + _CODES[t] for t, _, n in self.fields)
        return struct.Struct("<HBH" + codes)

    def format_message(self) -> bytes:
        """'F': ``name:type field;type[n] field;...``."""
        body = "".join(f"{t}[{n}] {f};" if n else f"{t} {f};" for t, f, n in self.fields)
        return message("F", f"{self.name}:{body}".encode())

    def subscription(self) -> bytes:
        """'A': multi_id 0, msg_id, the topic's name."""
        return message("A", struct.pack("<BH", 0, self.msg_id) + self.name.encode())


def _topic(name: str, msg_id: int, *fields: tuple[str, str, int]) -> Topic:
    return Topic(name, msg_id, (("uint64_t", "timestamp", 0), *fields))


def _record_field(f_name: str, kind: str, size: int, n_rotors: int) -> tuple[str, str, int]:
    if f_name == "t":
        return ("double", "t", 0)
    if kind == "vector":
        return ("float", f_name, n_rotors if size == ROTORS else size)
    return ({"number": "float", "integer": "int32_t", "boolean": "bool", "string": "uint8_t"}[kind], f_name, 0)


def record_topics(n_rotors: int) -> dict[str, tuple[str, ...]]:
    """{topic: the record fields it carries}, in FIELDS order: attctl_state and attctl_law."""
    out: dict[str, tuple[str, ...]] = {"attctl_state": (), "attctl_law": ()}
    for f in RECORD_FIELDS:
        key = "attctl_law" if f.name in LAW_FIELDS else "attctl_state"
        out[key] = (*out[key], f.name)
    return out


def record_map(n_rotors: int) -> dict[str, tuple[str, str]]:
    """State-record column → (topic, ULog field name as pyulog reads it: ``name`` or ``name[i]``)."""
    out: dict[str, tuple[str, str]] = {}
    for f in RECORD_FIELDS:
        topic = "attctl_law" if f.name in LAW_FIELDS else "attctl_state"
        cols = record_columns(f, n_rotors)
        for i, c in enumerate(cols):
            out[c] = (topic, f"{f.name}[{i}]" if f.kind == "vector" else f.name)
    return out


def topics(n_rotors: int) -> tuple[Topic, ...]:
    """Every topic of a file for an airframe of `n_rotors` rotors (subscription ids 0..)."""
    n = n_rotors
    by_name = {f.name: f for f in RECORD_FIELDS}
    groups = record_topics(n)
    state = tuple(_record_field(x, by_name[x].kind, by_name[x].size, n) for x in groups["attctl_state"])
    law = tuple(_record_field(x, by_name[x].kind, by_name[x].size, n) for x in groups["attctl_law"])
    return (
        _topic("vehicle_attitude", 0, ("float", "q", 4)),
        _topic("vehicle_attitude_setpoint", 1, ("float", "q_d", 4), ("float", "thrust_body", 3)),
        _topic("vehicle_angular_velocity", 2, ("float", "xyz", 3)),
        _topic("vehicle_rates_setpoint", 3, ("float", "roll", 0), ("float", "pitch", 0), ("float", "yaw", 0),
               ("float", "thrust_body", 3)),
        _topic("vehicle_torque_setpoint", 4, ("float", "xyz", 3)),
        _topic("actuator_motors", 5, ("uint16_t", "reversible_flags", 0), ("float", "control", n)),
        _topic("actuator_outputs", 6, ("uint32_t", "noutputs", 0), ("float", "output", n)),
        _topic("vehicle_status", 7, ("uint64_t", "armed_time", 0), ("uint8_t", "arming_state", 0),
               ("uint8_t", "nav_state", 0), ("bool", "failsafe", 0), ("uint8_t", "vehicle_type", 0)),
        _topic("attctl_state", 8, *state),
        _topic("attctl_law", 9, *law, ("uint8_t", "law", 0), ("float", "V", 3), ("float", "V_region", 0),
               ("bool", "in_region", 3), ("float", "T_s_bound", 3), ("float", "dt", 0), ("float", "latency", 0)),
    )


def definitions(start_us: int, n_rotors: int, infos: Iterable[tuple[str, str | int, str]],
                params: Iterable[tuple[str, float]]) -> bytes:
    """Header and definitions section: flag bits, `infos` ((key, value, type)), formats, `params` at start,
    then the subscriptions (the start of the data section)."""
    tps = topics(n_rotors)
    parts = [file_header(start_us), flag_bits()]
    parts += [info(k, v, t) for k, v, t in infos]
    parts += [t.format_message() for t in tps]
    parts += [parameter(k, v) for k, v in params]
    parts += [t.subscription() for t in tps]
    return b"".join(parts)


#: The topics written every tick, in file order (vehicle_status only when it changes, before them).
PER_TICK = ("vehicle_attitude", "vehicle_attitude_setpoint", "vehicle_angular_velocity", "vehicle_rates_setpoint",
            "vehicle_torque_setpoint", "actuator_motors", "actuator_outputs", "attctl_state", "attctl_law")


class TickEncoder:
    """Turns TickSamples into the 'D' messages of one tick (`encode`), for an airframe of `n_rotors` rotors
    whose collective thrust at full command is `thrust_max` (N). Keeps the previous tick's time and status."""

    def __init__(self, n_rotors: int, thrust_max: float) -> None:
        self.n = n_rotors
        self.thrust_max = thrust_max if thrust_max > 0 else 1.0
        tps = {t.name: t for t in topics(n_rotors)}
        self._s = {name: (t.struct, t.struct.size - 3, t.msg_id) for name, t in tps.items()}
        self._t_prev: float | None = None
        self._status: tuple | None = None
        self._armed_at = 0
        by_name = {f.name: f for f in RECORD_FIELDS}
        groups = record_topics(n_rotors)
        self._state_get = tuple((by_name[x].get, by_name[x].kind) for x in groups["attctl_state"])
        self._law_get = tuple((by_name[x].get, by_name[x].kind) for x in groups["attctl_law"])
        # The tick's messages but vehicle_status as ONE struct: each message's own little-endian, unpadded
        # layout ("<HBH" + its fields) concatenated is exactly their concatenation; one pack per tick.
        self._tick_struct = struct.Struct("<" + "".join(tps[name].struct.format[1:] for name in PER_TICK))
        self._heads = {name: (tps[name].struct.size - 3, 68, tps[name].msg_id) for name in PER_TICK}  # 68: 'D'

    def _pack(self, name: str, *values: object) -> bytes:
        st, size, msg_id = self._s[name]
        return st.pack(size, 68, msg_id, *values)  # 68: 'D'

    @staticmethod
    def _flat(getters: Sequence, s: TickSample) -> list:
        out: list = []
        extend, append = out.extend, out.append
        for get, kind in getters:
            if kind == "vector":
                extend(get(s))
            elif kind == "string":
                append(NAV_STATE.get(get(s), 0))
            else:
                append(get(s))
        return out

    def status(self, s: TickSample, ts: int) -> bytes:
        """vehicle_status, when arming, mode or failsafe changed (and at the first tick); else b""."""
        st = s.status
        key = (st.armed, st.mode, st.failsafe is not None)
        if key == self._status:
            return b""
        if st.armed and (self._status is None or not self._status[0]):
            self._armed_at = ts
        self._status = key
        return self._pack("vehicle_status", ts, self._armed_at if st.armed else 0,
                          ARMING_ARMED if st.armed else ARMING_DISARMED, NAV_STATE.get(st.mode, 0),
                          st.failsafe is not None, 1)

    def encode(self, s: TickSample, latency_s: float = math.nan) -> bytes:
        """The tick's 'D' messages (µs timestamp = round(t · 1e6))."""
        ts = max(0, int(round(s.t * 1e6)))
        out = s.out
        roll, pitch, yaw = s.attitude
        p, q, r = s.rates
        tb = (0.0, 0.0, -out.thrust / self.thrust_max)
        a1, a2, a3 = p - out.z2[0], q - out.z2[1], r - out.z2[2]
        ly = out.lyapunov
        if ly is None:
            lyv: tuple = (*_NAN3, math.nan, False, False, False, *_NAN3)
        else:
            lyv = (*ly.V, ly.V_region, *ly.in_region, *ly.T_s_bound)
        dt = math.nan if self._t_prev is None else s.t - self._t_prev
        self._t_prev = s.t
        h = self._heads
        values = (
            *h["vehicle_attitude"], ts, *euler_to_quat_scalar(roll, pitch, yaw),
            *h["vehicle_attitude_setpoint"], ts, *euler_to_quat_scalar(*out.ref.angle), *tb,
            *h["vehicle_angular_velocity"], ts, p, q, r,
            *h["vehicle_rates_setpoint"], ts, a1, a2, a3, *tb,
            *h["vehicle_torque_setpoint"], ts, *out.torque_cmd,
            *h["actuator_motors"], ts, 0, *out.controls,
            *h["actuator_outputs"], ts, self.n, *out.rotor_speed,
            *h["attctl_state"], ts, *self._flat(self._state_get, s),
            *h["attctl_law"], ts, *self._flat(self._law_get, s), LAW_IDS.get(s.law, 255), *lyv, dt, latency_s,
        )
        return self.status(s, ts) + self._tick_struct.pack(*values)
