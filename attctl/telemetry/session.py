"""Opening zenoh sessions: the one module of attctl that imports zenoh.

Shared by the publisher (`publisher.Telemetry`) and the `attctl telemetry` command (`cli`): the JSON5
configuration built from plain values, opening a session (with the publisher's listen-in-use fallback),
declaring a JSON publisher, reading back the locators a session really listens on, and error texts
without zenoh's Rust source locations. Everything else in the package handles zenoh objects only through
their methods (`put`, `get`, `declare_subscriber`, ...).

Bound ports: a listen endpoint with port 0 gets an OS-chosen port. zenoh-python (1.x) has no
`SessionInfo.locators()`, so a session that listens has its admin space enabled, read-only, and
`listen_locators` asks it (`@/<zid>/<mode>`, answered in-process) for the locators it listens on, with
the real ports. Whoever reaches the session can read the same (its zid, version, locators, the peers
it is connected to and link state; nothing is writable); gossip already tells them the locators.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from typing import Any

try:
    import zenoh
except ImportError as _exc:  # pragma: no cover - eclipse-zenoh is a hard dependency
    zenoh = None  # type: ignore[assignment]
    ZENOH_IMPORT_ERROR: str = str(_exc)
else:
    ZENOH_IMPORT_ERROR = ""

#: Where every vehicle of the host is reachable with default settings (DESIGN.md, "Zenoh telemetry").
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: What a peer with no listen endpoint listens on anyway (an OS-chosen loopback port), see `open_peer`.
EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"
#: The payload encoding of every telemetry key.
JSON_ENCODING = "application/json"
MODES = ("peer", "client")
#: Upper bound on reading a session's own admin space, s (an in-process query: about a millisecond).
LOCATORS_TIMEOUT_S = 5.0


def zenoh_missing() -> str:
    """Why zenoh cannot be used ("" when it can)."""
    if zenoh is None:
        return f"eclipse-zenoh is not installed ({ZENOH_IMPORT_ERROR})"
    return ""


def zenoh_config_json(mode: str, listen: Sequence[str], connect: Sequence[str], multicast_scouting: bool,
                      gossip: bool) -> str:
    """The zenoh JSON5 configuration for these settings (client mode never listens).

    A configuration that listens also enables the admin space, read-only, so that `listen_locators` can
    tell which ports the session got (see the module docstring)."""
    listen = list(listen) if mode == "peer" else []
    doc: dict[str, Any] = {
        "mode": mode,
        "listen": {"endpoints": listen},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": bool(multicast_scouting)}, "gossip": {"enabled": bool(gossip)}},
    }
    if listen:
        doc["adminspace"] = {"enabled": True, "permissions": {"read": True, "write": False}}
    return json.dumps(doc)


def error_text(exc: BaseException) -> str:
    """The error text without zenoh's Rust source locations (" at /root/.cargo/...rs:61.")."""
    text = re.sub(r"\s*at /\S+?\.rs:\d+\.?", "", str(exc))
    return re.sub(r"\s+", " ", text).strip() or type(exc).__name__


def address_in_use(message: str) -> bool:
    """Whether a zenoh error message says a listen address is taken."""
    m = message.lower()
    return "in use" in m or "os error 98" in m or "eaddrinuse" in m


def ephemeral(endpoint: str) -> str | None:
    """The same endpoint with port 0 (an OS-chosen port on the same address), or None if not host:port."""
    head, sep, tail = endpoint.partition("#")
    head, qsep, query = head.partition("?")
    addr, colon, port = head.rpartition(":")
    if not colon or not port.isdigit() or "/" not in addr or int(port) == 0:
        return None
    return f"{addr}:0{qsep}{query}{sep}{tail}"


def check_key_expr(expr: str) -> None:
    """Raise if `expr` is not a valid zenoh key expression (e.g. a trailing '/')."""
    _require()
    zenoh.KeyExpr(expr)


def check_config(cfg_json: str) -> None:
    """Raise if zenoh rejects this JSON5 configuration (e.g. a malformed endpoint)."""
    _require()
    zenoh.Config.from_json5(cfg_json)


def open_session(cfg_json: str) -> Any:
    """A zenoh session opened with this JSON5 configuration (raises what zenoh raises)."""
    _require()
    return zenoh.open(zenoh.Config.from_json5(cfg_json))


def listen_locators(session: Any, mode: str, timeout: float = LOCATORS_TIMEOUT_S) -> list[str]:
    """The locators `session` listens on, as bound (an endpoint with port 0 shows the port it got), e.g.
    ["tcp/127.0.0.1:40097"]; [] for a client. Read from the session's own admin space (enabled by
    `zenoh_config_json` when it listens). RuntimeError when the admin space gives no answer."""
    if mode != "peer":
        return []
    zid = str(session.info.zid())
    why = "no reply"
    for reply in session.get(f"@/{zid}/{mode}", timeout=timeout):
        ok = reply.ok
        if ok is None:
            why = f"error reply {reply.err.payload.to_string()!r}"
            continue
        try:
            locators = json.loads(ok.payload.to_string())["locators"]
        except (ValueError, KeyError, TypeError) as exc:
            why = f"unexpected reply ({exc})"
            continue
        if isinstance(locators, list) and all(isinstance(loc, str) for loc in locators):
            return list(locators)
        why = f"unexpected locators {locators!r}"
    raise RuntimeError(f"zenoh: cannot read the session's listen locators from @/{zid}/{mode}: {why}")


def open_peer(mode: str, listen: Sequence[str], connect: Sequence[str], multicast_scouting: bool, gossip: bool,
              log: Callable[[str], None]) -> tuple[Any, dict[str, list[str]]]:
    """Open the publisher's session; returns (session, {"listen": [...], "connect": [...]}): the locators
    it really listens on (`listen_locators`: bound ports, never port 0) and the endpoints it connects to.

    In peer mode a listen endpoint already in use (another vehicle on the host) is connected to instead,
    and its address with port 0 listened on (said once through `log`); an empty listen list means an
    OS-chosen loopback port, since zenoh peers do not relay for one another: a peer that does not listen
    is invisible to the peers that learn of it by gossip (e.g. `attctl telemetry` connecting to the first
    vehicle). Raises on any other failure.
    """
    _require()
    asked = list(listen)
    listen = list(listen) if mode == "peer" else []
    if mode == "peer" and not listen:
        listen = [EPHEMERAL_LOOPBACK]
    connect = list(connect)
    for _attempt in range(len(listen) + 1):
        try:
            session = open_session(zenoh_config_json(mode, listen, connect, multicast_scouting, gossip))
        except Exception as exc:
            msg = str(exc)
            if not (listen and address_in_use(msg)):
                raise
            busy = [ep for ep in listen if ep in msg] or [ep for ep in listen if ephemeral(ep)]
            if not busy:
                raise
            for ep in busy:
                listen.remove(ep)
                if ep not in connect:
                    connect.append(ep)
                eph = ephemeral(ep)
                if eph and eph not in listen:
                    listen.append(eph)
            log(f"telemetry: {', '.join(busy)} already in use (another vehicle?); connecting to it instead")
            continue
        try:
            bound = listen_locators(session, mode)
        except Exception as exc:  # the session works; only the report of its ports is missing
            log(f"telemetry: {error_text(exc)}; reporting the configured listen endpoints")
            bound = listen
        return session, {"listen": bound, "connect": connect}
    raise RuntimeError(f"cannot listen on {', '.join(asked)}")


def declare_json_publisher(session: Any, key: str) -> Any:
    """A publisher on `key` with encoding application/json and congestion control DROP (never blocks)."""
    return session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON,
                                     congestion_control=zenoh.CongestionControl.DROP)


def _require() -> None:
    missing = zenoh_missing()
    if missing:
        raise RuntimeError(missing)
