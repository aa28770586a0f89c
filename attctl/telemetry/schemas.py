"""JSON Schemas of the telemetry keys, for MCAP channels and the Foxglove bridge (pure: no zenoh, no I/O).

One schema per key kind (the key's last segment: state, loop, status, events, config); a key of any other
kind (e.g. the SITL's `sitl/<sysid>/truth`) gets a schema inferred from its first sample. Units are in
each field's "description" as "[unit]". Every schema allows additional properties (e.g. a `lyapunov`
object in `state`).

The schemas are written for Foxglove's JSON Schema reader, which is stricter than JSON Schema: every
property has exactly one `type` (no `["number", "null"]` unions), arrays say their item type and objects
their `properties`. A number may still arrive as null — the publisher turns non-finite floats into null
(`encoding.encode_json`) — and `failsafe` is null when there is none; the descriptions say so.
"""

from __future__ import annotations

import json
from typing import Any

from attctl.control.sample import state_schema

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
DRAFT = "https://json-schema.org/draft/2020-12/schema"


def _num(desc: str, unit: str = "") -> dict:
    return {"type": "number", "description": f"{desc} [{unit}]" if unit else desc}


def _int(desc: str) -> dict:
    return {"type": "integer", "description": desc}


def _str(desc: str) -> dict:
    return {"type": "string", "description": desc}


def _bool(desc: str) -> dict:
    return {"type": "boolean", "description": desc}


def _vec(n: int, desc: str, unit: str) -> dict:
    return {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n,
            "description": f"{desc} [{unit}]; null where non-finite"}


def _obj(desc: str, props: dict, required: list[str] | None = None) -> dict:
    out: dict[str, Any] = {"type": "object", "description": desc, "properties": props,
                           "additionalProperties": True}
    if required:
        out["required"] = required
    return out


def _pct(desc: str, unit: str) -> dict:
    return _obj(f"{desc} over the recent ticks [{unit}]",
                {k: _num(f"{k} {desc}", unit) for k in ("p50", "p99", "max")}, ["p50", "p99", "max"])


_STATE = {
    **state_schema(),  # every field of the per-tick sample's table (attctl.control.sample.FIELDS)
    "lyapunov": _obj("Lyapunov view of the laws it applies to (optional)", {
        "V": _vec(3, "V = ½ z1² + ½ z2² per axis (eq. 17)", "rad² + rad²/s², as the paper adds them"),
        "V_region": _num("largest V of the Lemma 2 convergence region", "as V"),
        "in_region": {"type": "array", "items": {"type": "boolean"}, "minItems": 3, "maxItems": 3,
                      "description": "V inside the region, per axis"},
        "t_entry_s": _vec(3, "time each axis first entered the region, since the monitor started (null: not yet;"
                             " the whole field null while no axis has)", "s"),
        "T_s_bound": _vec(3, "settling-time bound per axis", "s"),
    }),
}

_LOOP = {
    "rate_hz": _num("configured control rate", "Hz"),
    "lockstep": _bool("the loop ticks on the SITL's sim time"),
    "ticks": _int("ticks since start"),
    "overruns": _int("whole periods skipped because a tick ran late"),
    "lateness_us": _pct("tick start lateness", "µs"),
    "compute_us": _pct("tick compute time", "µs"),
    "state_age_ms": _num("age of the newest vehicle state; null before the first", "ms"),
}

_STATUS = {
    "armed": _bool("rotors armed"),
    "mode": _str("effective flight mode"),
    "requested_mode": _str("mode last requested (the effective one differs in failsafe)"),
    "failsafe": _str("failsafe reason; null when none"),
    "law": _str("control law"),
    "links": _obj("link health", {
        "sim": _obj("sim link", {"state_age_ms": _num("age of the newest vehicle state", "ms"),
                                 "healthy": _bool("no failsafe and a state received")}),
        "gcs_peers": _int("ground stations heard from"),
        "offboard_peers": _int("offboard apps heard from"),
    }),
    "counters": _obj("event counters (rejections, malformed input, ...)", {}),
}

_EVENTS = {
    "text": _str("the STATUSTEXT-worthy event"),
    "severity": _str("MAVLink severity name (info, warning, error, ...)"),
    "wall_time": _num("publisher's wall clock (Unix time)", "s"),
}

_CONFIG = {
    "config": _obj("the active configuration", {}),
    "params": _obj("MAVLink parameters by name", {}),
    "law": _str("control law"),
    "mode": _str("effective flight mode"),
}

#: kind → (schema name, description, properties, required)
KINDS: dict[str, tuple[str, str, dict, list[str]]] = {
    "state": ("attctl.State", "one control tick (every tick or decimated to telemetry.state_hz)", _STATE,
              ["t", "seq", "attitude", "ref", "z1", "torque_cmd", "torque_applied", "rotor_speed"]),
    "loop": ("attctl.Loop", "loop timing, 1 Hz", _LOOP, ["ticks", "lateness_us", "compute_us"]),
    "status": ("attctl.Status", "vehicle status, on change and 1 Hz", _STATUS, ["armed", "mode"]),
    "events": ("attctl.Event", "a STATUSTEXT-worthy event", _EVENTS, ["text"]),
    "config": ("attctl.Config", "reply of the config queryable", _CONFIG, []),
}


def kind_of(key: str) -> str:
    """The key's kind: its last segment ("attctl/1/state" → "state")."""
    return key.rstrip("/").rsplit("/", 1)[-1]


def schema_for(key: str, first: Any = None) -> tuple[str, dict]:
    """(schema name, JSON Schema) for `key`; other kinds are inferred from their first payload `first`."""
    kind = kind_of(key)
    if kind in KINDS:
        name, desc, props, required = KINDS[kind]
        return name, {"$schema": DRAFT, "title": name, "description": f"{key}: {desc}", "type": "object",
                      "properties": props, "required": required, "additionalProperties": True}
    name = f"attctl.inferred.{kind}"
    inferred = infer(first if isinstance(first, dict) else {})
    return name, {"$schema": DRAFT, "title": name, "description": f"{key}: inferred from its first sample",
                  **inferred}


def infer(value: Any) -> dict:
    """A Foxglove-readable JSON Schema of `value`'s shape (objects, arrays of their first item, scalars)."""
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, (int, float)) or value is None:
        return {"type": "number"}
    if isinstance(value, str):
        return {"type": "string"}
    if isinstance(value, list):
        item = infer(value[0]) if value else {"type": "number"}
        return {"type": "array", "items": item}
    if isinstance(value, dict):
        return {"type": "object", "properties": {str(k): infer(v) for k, v in value.items()},
                "additionalProperties": True}
    return {"type": "string"}


def schema_bytes(schema: dict) -> bytes:
    """The schema as MCAP/Foxglove schema data (UTF-8 JSON)."""
    return json.dumps(schema, ensure_ascii=False, separators=(",", ":")).encode()


def as_object(payload: Any) -> dict:
    """Messages on a json channel are objects: a non-object payload is carried as {"value": payload}."""
    return payload if isinstance(payload, dict) else {"value": payload}
