"""How `attctl telemetry` prints a sample: `format_sample` (one readable line) and `json_line` (--json).

Both are safe for a terminal whatever came from the wire (`terminal.safe_text`: control characters and
ESC sequences shown as escapes): `format_sample` at most `terminal.LINE_MAX` characters, `json_line`
with every unsafe character as a JSON escape (the line means the same). Pure: no I/O.
"""

from __future__ import annotations

import json
from typing import Any

from attctl.telemetry.tool.terminal import LINE_MAX, safe_text


def _num(v: Any, fmt: str = "{:.3f}") -> str:
    if isinstance(v, bool) or v is None:
        return "-" if v is None else str(v)
    if isinstance(v, (int, float)):
        return fmt.format(v)
    return str(v)


def _vec(v: Any, fmt: str = "{:+.3f}") -> str:
    if isinstance(v, list):
        return "[" + " ".join(_num(x, fmt) for x in v) + "]"
    return _num(v, fmt)


def _pct(d: Any) -> str:
    if isinstance(d, dict):
        return "/".join(_num(d.get(k), "{:.0f}") for k in ("p50", "p99", "max"))
    return _num(d)


def _compact(v: Any, limit: int = 160) -> str:
    text = json.dumps(v, separators=(",", ":"), allow_nan=True)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def format_sample(key: str, payload: Any) -> str:
    """One readable line for a telemetry sample (state, loop, status, events; compact JSON otherwise),
    safe for a terminal (`terminal.safe_text`: no control character or ESC sequence from the wire, at
    most LINE_MAX characters)."""
    return safe_text(_format(key, payload), LINE_MAX)


def _format(key: str, payload: Any) -> str:
    kind = key.rsplit("/", 1)[-1]
    if not isinstance(payload, dict):
        return f"{key} {_compact(payload)}"
    g = payload.get
    if kind == "state":
        parts = [f"t={_num(g('t'))}", f"seq={_num(g('seq'), '{}')}", f"law={_num(g('law'))}", f"mode={_num(g('mode'))}",
                 "ARMED" if g("armed") else "disarmed",
                 f"att={_vec(g('attitude'))}", f"ref={_vec(g('ref'))}", f"z1={_vec(g('z1'))}",
                 f"z2={_vec(g('z2'))}", f"torque={_vec(g('torque'), '{:+.4f}')}",
                 f"thrust={_num(g('thrust'), '{:.2f}')}", f"rotor={_vec(g('rotor_speed'), '{:.0f}')}"]
        if g("saturated"):
            parts.append("SAT")
        return f"{key} " + " ".join(parts)
    if kind == "loop":
        return (f"{key} rate={_num(g('rate_hz'), '{:.1f}')}Hz ticks={_num(g('ticks'), '{}')} "
                f"overruns={_num(g('overruns'), '{}')} lateness_us(p50/p99/max)={_pct(g('lateness_us'))} "
                f"compute_us(p50/p99/max)={_pct(g('compute_us'))} state_age={_num(g('state_age_ms'), '{:.1f}')}ms")
    if kind == "status":
        fs = g("failsafe")
        return (f"{key} {'ARMED' if g('armed') else 'disarmed'} mode={_num(g('mode'))} "
                f"failsafe={'-' if fs is None else fs} links={_compact(g('links'), 100)}")
    if kind == "events":
        return f"{key} [{g('severity', 'info')}] {g('text')}"
    fields = []
    for k, v in payload.items():
        if isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            fields.append(f"{k}={_vec(v)}")
        elif isinstance(v, (dict, list)):
            fields.append(f"{k}={_compact(v, 60)}")
        else:
            fields.append(f"{k}={_num(v)}")
    line = f"{key} " + " ".join(fields)
    return line if len(line) <= 300 else line[:297] + "..."


def json_line(key: str, raw: bytes) -> str:
    """{"key": ..., "payload": <the payload's JSON>} on one line (a payload that is not JSON is carried as
    a string), with every unsafe character as a JSON escape: the line means the same and cannot drive a
    terminal (`terminal.safe_text`)."""
    text = raw.decode("utf-8", "replace")
    try:
        json.loads(text)
    except ValueError:
        text = json.dumps(text)  # not JSON: carry it as a string
    return safe_text('{"key":' + json.dumps(key) + ',"payload":' + text + "}")
