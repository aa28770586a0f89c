"""The per-tick sample, defined once: `TickSample` (what one tick produced) and `FIELDS` (its field table).

Every output of a tick is generated from `FIELDS` — name, unit, meaning, source, and the state-record
columns: the CSV header and rows of the state record (`RecordLayout`: its rotor columns w1..wn follow the
airframe's rotor count), the Zenoh `state` document
(`state_doc`) and its JSON schema (`state_schema`, used by attctl.telemetry.schemas), and the columns the
demo reads back. Pure: no I/O.

With `estimator.kind: ahrs` the attitude flown on is the AHRS estimate and the sample carries `truth`: the fields
marked `estimator` (the ground-truth attitude, the estimate's error) are then in the Zenoh document and the CSV
record (`RecordLayout(..., estimator=True)`); with `truth` (the default) they are absent and every output is as
before. The ULog topics carry the default fields only.

Torques: `torque_cmd` is what the law demands (N·m), `torque_applied` what the rotor speeds realise after
the eq. (4) allocation and its saturation. The Zenoh `state` document also carries `torque` (= torque_cmd),
the key's name before this table; it is kept for one release (README, telemetry section).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

from attctl.control.commander import Status
from attctl.control.controller import TickOutput
from attctl.control.estimator import attitude_error
from attctl.core.geometry import MAX_ROTORS

Vec3 = tuple[float, float, float]
_ZERO3: Vec3 = (0.0, 0.0, 0.0)
_NAN3: Vec3 = (math.nan, math.nan, math.nan)  # the truth of a sample without one (before the first state)
_AXES = ("roll", "pitch", "yaw")


class TickSample(NamedTuple):
    """One tick, as a value: control time t (s), tick counter, law, the status after the tick, the vehicle
    state flown on (attitude rad, body rates rad/s; zeros without one), the controller's output, and the
    monotonic time (s) that state was received (None: no state yet); `truth`: with an attitude estimator, the
    ground-truth attitude (rad) beside the estimate in `attitude` (None: flown on the reported attitude)."""

    t: float
    seq: int
    law: str
    status: Status
    attitude: Vec3
    rates: Vec3
    out: TickOutput
    state_received: float | None
    truth: Vec3 | None = None


@dataclass(frozen=True)
class Field:
    """One quantity of the sample: its `state` key, unit, meaning, where it comes from (`source`, as text),
    how to get it from a TickSample, and its state-record columns (empty: not in the record)."""

    name: str
    unit: str
    meaning: str
    source: str
    get: Callable[[TickSample], Any]
    kind: str  # "number" | "integer" | "boolean" | "string" | "vector"
    size: int = 0  # vector length
    columns: tuple[str, ...] = ()
    estimator: bool = False  # only with an attitude estimator (the sample's `truth` set)


#: Vector fields whose size is the airframe's rotor count have size ROTORS; their one column entry is a
#: prefix numbered 1..n (w1..wn) by `RecordLayout`.
ROTORS = -1


def _vec(name: str, unit: str, meaning: str, source: str, get: Callable[[TickSample], Any], size: int,
         columns: tuple[str, ...]) -> Field:
    return Field(name, unit, meaning, source, get, "vector", size, columns)


def _axes(prefix: str, suffix: str = "") -> tuple[str, ...]:
    return tuple(f"{prefix}{a}{suffix}" for a in _AXES)


FIELDS: tuple[Field, ...] = (
    Field("t", "s", "control clock: sim time in lockstep, s since the loop started in real-time mode",
          "the tick's time", lambda s: s.t, "number", columns=("t",)),
    Field("seq", "", "tick counter of the daemon", "the tick", lambda s: s.seq, "integer"),
    Field("law", "", "control law (cbsc, sftbsc, nftbsc, snftbsc)", "ATC_LAW", lambda s: s.law, "string"),
    Field("mode", "", "effective flight mode (OFFBOARD, HOLD, TRAJECTORY)", "commander",
          lambda s: s.status.mode, "string", columns=("mode",)),
    Field("armed", "", "rotors armed", "commander", lambda s: s.status.armed, "boolean", columns=("armed",)),
    _vec("attitude", "rad", "Euler ZYX attitude [φ roll, θ pitch, ψ yaw]", "vehicle state (ATTITUDE)",
         lambda s: s.attitude, 3, ("roll", "pitch", "yaw")),
    _vec("rates", "rad/s", "body rates [p, q, r]", "vehicle state (ATTITUDE)", lambda s: s.rates, 3,
         ("p", "q", "r")),
    _vec("ref", "rad", "attitude reference ξ_d [φ, θ, ψ]", "controller reference", lambda s: s.out.ref.angle, 3,
         _axes("ref_")),
    _vec("ref_rate", "rad/s", "reference rate ξ̇_d", "controller reference", lambda s: s.out.ref.rate, 3,
         _axes("ref_rate_")),
    _vec("z1", "rad", "tracking error z1 = ξ − ξ_d (eq. 9)", "control law", lambda s: s.out.z1, 3, _axes("z1_")),
    _vec("z2", "rad/s", "virtual-control error z2 = ω − α (eq. 10)", "control law", lambda s: s.out.z2, 3,
         _axes("z2_")),
    _vec("torque_cmd", "N·m", "torques [u2, u3, u4] commanded by the law", "control law",
         lambda s: s.out.torque_cmd, 3, _axes("torque_cmd_")),
    _vec("torque_applied", "N·m", "torques realised after the eq. (4) allocation and saturation",
         "allocation (eq. 4 forward)", lambda s: s.out.torque, 3, _axes("torque_applied_")),
    Field("thrust", "N", "collective thrust u1 realised", "allocation", lambda s: s.out.thrust, "number",
          columns=("thrust",)),
    Field("rotor_speed", "rad/s", "rotor speed commands [Ω1..Ωn], the airframe's output order", "allocation",
          lambda s: s.out.rotor_speed, "vector", ROTORS, ("w",)),
    Field("saturated", "", "the allocation gave up part of the demand this tick", "allocation",
          lambda s: s.out.saturated, "boolean", columns=("saturated",)),
    Field("attitude_truth", "rad", "ground-truth attitude [φ, θ, ψ] while `attitude` is the AHRS estimate",
          "HIL_STATE_QUATERNION (estimator.kind ahrs)", lambda s: s.truth or _NAN3, "vector", 3,
          ("roll_truth", "pitch_truth", "yaw_truth"), estimator=True),
    Field("estimate_error", "rad", "angle of the rotation from the true attitude to the estimate",
          "AHRS vs HIL_STATE_QUATERNION", lambda s: attitude_error(s.attitude, s.truth), "number",
          columns=("estimate_error",), estimator=True),
)
FIELD = {f.name: f for f in FIELDS}

#: State-record fields in column order (the default record: without the estimator's fields).
RECORD_FIELDS = tuple(f for f in FIELDS if f.columns and not f.estimator)
#: The estimator's fields, appended to the record with `estimator.kind: ahrs`.
ESTIMATOR_FIELDS = tuple(f for f in FIELDS if f.estimator)

_DEFAULT_FIELDS = tuple(f for f in FIELDS if not f.estimator)
_FORMATS = {"number": "%.9g", "integer": "%d", "boolean": "%d", "string": "%s"}


def record_columns(f: Field, n_rotors: int) -> tuple[str, ...]:
    """The state-record columns of field `f` on an airframe of `n_rotors` rotors."""
    return tuple(f"{f.columns[0]}{i}" for i in range(1, n_rotors + 1)) if f.size == ROTORS else f.columns


class RecordLayout:
    """The state record's columns for an airframe of `n_rotors` rotors (w1..wn): `header()`, `row(sample)`;
    `estimator`: the estimator's columns too (roll_truth.., estimate_error; every sample must carry `truth`)."""

    def __init__(self, n_rotors: int = 4, estimator: bool = False) -> None:
        self.n_rotors = n_rotors
        fields = RECORD_FIELDS + ESTIMATOR_FIELDS if estimator else RECORD_FIELDS
        self.columns: tuple[str, ...] = tuple(c for f in fields for c in record_columns(f, n_rotors))
        self._row = ",".join(",".join(["%.9g"] * len(record_columns(f, n_rotors))) if f.kind == "vector"
                             else _FORMATS[f.kind] for f in fields) + "\n"
        self._vector = tuple(f.kind == "vector" for f in fields)
        self._getters = tuple(f.get for f in fields)

    def header(self) -> str:
        """The header line (no newline)."""
        return ",".join(self.columns)

    def row(self, s: TickSample) -> str:
        """One row of `s` (with its newline)."""
        values: list[Any] = []
        for get, vec in zip(self._getters, self._vector, strict=True):
            if vec:
                values.extend(get(s))
            else:
                values.append(get(s))
        return self._row % tuple(values)


def state_doc(s: TickSample) -> dict[str, Any]:
    """The Zenoh `state` document of `s`: every field of FIELDS (the estimator's only when `s` has a truth),
    `torque` (= torque_cmd, kept for one release) and, for the laws it applies to, `lyapunov`."""
    doc: dict[str, Any] = {}
    for f in FIELDS if s.truth is not None else _DEFAULT_FIELDS:
        v = f.get(s)
        doc[f.name] = list(v) if f.kind == "vector" else v
    doc["torque"] = doc["torque_cmd"]
    ly = s.out.lyapunov
    if ly is not None:
        doc["lyapunov"] = {
            "V": list(ly.V), "V_region": ly.V_region, "in_region": list(ly.in_region),
            "t_entry_s": None if ly.t_entry_s == (None, None, None) else list(ly.t_entry_s),
            "T_s_bound": list(ly.T_s_bound)}
    return doc


def state_schema() -> dict[str, dict]:
    """JSON-schema properties of the `state` document's FIELDS (units in each description as "[unit]")."""
    props: dict[str, dict] = {}
    for f in FIELDS:
        desc = f"{f.meaning} [{f.unit}]" if f.unit else f.meaning
        if f.kind == "vector":
            lo, hi = (1, MAX_ROTORS) if f.size == ROTORS else (f.size, f.size)
            props[f.name] = {"type": "array", "items": {"type": "number"}, "minItems": lo, "maxItems": hi,
                             "description": f"{desc}; null where non-finite"}
        else:
            props[f.name] = {"type": f.kind, "description": desc}
    props["torque"] = dict(props["torque_cmd"], description="= torque_cmd (the key's former name, kept for one "
                           "release) [N·m]; null where non-finite")
    return props


def idle_sample(t: float, law: str, status: Status, n_rotors: int = 4) -> TickSample:
    """A sample before any tick (the reporter's first `last`) of an airframe of `n_rotors` rotors (no truth)."""
    zero = (0.0,) * n_rotors
    return TickSample(t, 0, law, status, _ZERO3, _ZERO3, TickOutput(rotor_speed=zero, controls=zero), None)
