"""Zenoh telemetry: the control loop's side output, and the `attctl telemetry` subscriber.

The only package of attctl that imports zenoh (DESIGN.md, "Zenoh telemetry (contract)"); within it only
`session` does. Modules:

- `session`    zenoh config JSON, opening sessions (with the listen-in-use fallback), JSON publishers,
  `ZenohSecurity` (authentication and access control); `secret_files`: private files, password masking
- `encoding`   strict JSON of payloads (non-finite → null, numpy → lists/numbers)
- `publisher`  the `Telemetry` publisher (life cycle, publish_*, its background thread), built from
  `settings` (`TelemetrySettings`), `channels` (key layout, session, publishers, config queryable),
  `decimation` (`state_hz`), `outbox` (the bounded queue to the thread) and `config_query` (the
  redacted config answer)
- `tool.cli`   the `attctl telemetry` command's entry point; `arguments` (parser, usage checks),
  `runners` (query, subscriber, sinks, ready line), `formatting` (sample lines), `rates` (rate table)
- `sinks`      `attctl telemetry --mcap/--foxglove`: bounded inbox from the zenoh callback to the sinks
- `recording`  the MCAP recorder (`mcap` package) and a reader for files cut short
- `foxglove_bridge`  the live Foxglove WebSocket server (`websockets`; bounded clients, queues, channels);
  `foxglove_client`: one client's bounded send queue and subscriptions
- `limits`     channel and schema bounds shared by the sinks; `terminal`: output safe for a terminal
- `schemas`    JSON Schemas of the keys (with units) for MCAP channels and Foxglove
- `layout`     docs/foxglove-layout.json's panels and message paths

Keys (prefix `attctl/<sysid>`, configurable), all JSON with encoding `application/json`:

- `<prefix>/state`  every tick or decimated to `state_hz` (by the tick's time t, s): t (s), seq, law, armed,
  mode, attitude [φ,θ,ψ] rad, rates [p,q,r] rad/s, ref (rad), ref_rate (rad/s), z1 (rad), z2 (rad/s),
  torque [u2,u3,u4] N·m commanded, torque_applied N·m after saturation, thrust N, rotor_speed [Ω1..Ω4]
  rad/s, saturated.
- `<prefix>/loop`   1 Hz: rate_hz, ticks, overruns, lateness_us {p50,p99,max}, compute_us {p50,p99,max},
  state_age_ms.
- `<prefix>/status` on change and 1 Hz: armed, mode, failsafe (null or reason), links.
- `<prefix>/events` on event: {"text", "severity", "wall_time"}.
- `<prefix>/config` queryable: whatever the config provider returns.

Use: `tel = Telemetry(TelemetrySettings(...), log).open()`; the constructor does no I/O, `open()` and
every publish_* never raise, `close()` is always safe.
"""

from attctl.telemetry.encoding import encode_json, to_jsonable
from attctl.telemetry.publisher import (
    CLOSE_TIMEOUT_S,
    MAX_CONSECUTIVE_ERRORS,
    QUEUE_MAX,
    Telemetry,
    TelemetrySettings,
)
from attctl.telemetry.session import DEFAULT_ENDPOINT, EPHEMERAL_LOOPBACK, JSON_ENCODING, MODES, zenoh_config_json
from attctl.telemetry.tool.cli import RateTable, format_sample, main

__all__ = [
    "CLOSE_TIMEOUT_S",
    "DEFAULT_ENDPOINT",
    "EPHEMERAL_LOOPBACK",
    "JSON_ENCODING",
    "MAX_CONSECUTIVE_ERRORS",
    "MODES",
    "QUEUE_MAX",
    "RateTable",
    "Telemetry",
    "TelemetrySettings",
    "encode_json",
    "format_sample",
    "main",
    "to_jsonable",
    "zenoh_config_json",
]
