"""Opening zenoh sessions: the one module of attctl that imports zenoh.

Shared by the publisher (`publisher.Telemetry`) and the `attctl telemetry` command (`cli`): the JSON5
configuration built from plain values, opening a session (with the publisher's listen-in-use fallback),
declaring a JSON publisher, reading back the locators a session really listens on, and error texts
without zenoh's Rust source locations. Everything else in the package handles zenoh objects only through
their methods (`put`, `get`, `declare_subscriber`, ...).

Access control and authentication (`ZenohSecurity`, from files only): zenoh's own user/password
authentication (`transport.auth.usrpwd`: the user this session presents, its password read from a private
file, and the dictionary of users it accepts from peers that connect to it) and any further zenoh
settings from a JSON5 file (`access_control`, `transport.link.tls`, ...) merged under attctl's own
(`zenoh_config_json(..., base=secure_base(security))`). A file that holds a secret must not be
accessible by group or others (as ssh refuses such a key): `SecretFileError` names the file and the
`chmod` that fixes it. The files are checked and read by `secret_files` (its names are re-exported here);
passwords read there are kept out of error texts (`error_text` masks them).

Bound ports: a listen endpoint with port 0 gets an OS-chosen port. zenoh-python (1.x) has no
`SessionInfo.locators()`, so a session that listens has its admin space enabled, read-only, and
`listen_locators` asks it (`@/<zid>/<mode>`, answered in-process) for the locators it listens on, with
the real ports. Whoever reaches the session can read the same (its zid, version, locators, the peers
it is connected to and link state; nothing is writable); gossip already tells them the locators.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from attctl.config.files import check_trusted
from attctl.telemetry.secret_files import MASK as MASK  # re-exported, as the names below
from attctl.telemetry.secret_files import PASSWORD_FILE_MAX as PASSWORD_FILE_MAX
from attctl.telemetry.secret_files import PASSWORD_MIN as PASSWORD_MIN
from attctl.telemetry.secret_files import (  # also re-exported: callers and tests import them from here
    USER_RE,
    USERS_FILE_MAX,
    ZENOH_CONFIG_MAX,
    SecretFileError,
    check_private_file,
    check_users_file,
    mask_secrets,
    read_password,
    read_text,
)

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


#: Settings attctl writes over a `base` configuration (`zenoh_config_json`), as zenoh config paths.
OWN_KEYS = ("mode", "listen/endpoints", "connect/endpoints", "scouting/multicast/enabled", "scouting/gossip/enabled")
#: Secrets a zenoh configuration may hold inline; attctl refuses them there (they belong in private files).
INLINE_SECRETS = ("transport/auth/usrpwd/password", "transport/auth/pubkey/private_key_pem",
                  "transport/link/tls/listen_private_key_base64", "transport/link/tls/connect_private_key_base64")
#: Files a zenoh configuration may name that hold secrets: they must be private like the password file.
SECRET_PATHS = ("transport/auth/usrpwd/dictionary_file", "transport/auth/pubkey/private_key_file",
                "transport/link/tls/listen_private_key", "transport/link/tls/connect_private_key")


@dataclass(frozen=True)
class ZenohSecurity:
    """Zenoh authentication and access control, all from files (nothing secret on a command line).

    user: the name this session authenticates as when it connects (`transport.auth.usrpwd.user`; needs
    password_file); password_file: a private file whose first line is that user's password; users_file:
    a private file of `user:password` lines, the peers allowed to connect to this session (zenoh's
    `dictionary_file`: with one, a peer that does not authenticate is refused); zenoh_config: a zenoh
    JSON5 configuration merged under attctl's own settings (e.g. `access_control`, `transport.link.tls`;
    attctl's mode, endpoints and scouting win, and it must not hold a password or a private key inline).
    Each `what_*` names the setting in messages (a config key or a command-line option).
    """

    user: str | None = None
    password_file: str | None = None
    users_file: str | None = None
    zenoh_config: str | None = None
    what_user: str = "telemetry.user"
    what_password_file: str = "telemetry.password_file"
    what_users_file: str = "telemetry.users_file"
    what_zenoh_config: str = "telemetry.zenoh_config"

    @property
    def enabled(self) -> bool:
        """Whether any of the settings is given."""
        return any((self.user, self.password_file, self.users_file, self.zenoh_config))

    def files(self) -> tuple[str, ...]:
        """The paths given (what a published document must not show)."""
        return tuple(p for p in (self.password_file, self.users_file, self.zenoh_config) if p)

    def check(self) -> None:
        """Raise SecretFileError (or ValueError) for settings that cannot work: a user without a password
        file or the reverse, a malformed user name, or any file `secure_base` would refuse. Reads the
        files; never shows a secret."""
        secure_base(self)


def _get(doc: Mapping[str, Any], path: str) -> Any:
    node: Any = doc
    for part in path.split("/"):
        if not isinstance(node, Mapping):
            return None
        node = node.get(part)
    return node


def _put(doc: dict[str, Any], path: str, value: Any) -> None:
    parts = path.split("/")
    node = doc
    for part in parts[:-1]:
        nxt = node.get(part)
        if not isinstance(nxt, dict):
            nxt = node[part] = {}
        node = nxt
    node[parts[-1]] = value


def read_zenoh_config(path: str, what: str = "telemetry.zenoh_config") -> dict[str, Any]:
    """The zenoh configuration in the JSON5 file `path`, as zenoh reads it (every field, defaults
    filled in). Refused (SecretFileError): a file group or others may write (they could rewrite the
    access control), one that holds a password or a private key inline (put those in private files), one
    naming a dictionary or private-key file that others may access, or what zenoh rejects."""
    _require()
    try:
        check_trusted(path)
    except ValueError as exc:
        raise SecretFileError(f"{what}: {exc}") from None
    text = read_text(path, what, ZENOH_CONFIG_MAX)
    try:
        doc = json.loads(str(zenoh.Config.from_json5(text)))
    except Exception as exc:
        raise SecretFileError(f"{what}: zenoh rejects {path}: {_parse_error(str(exc))}") from None
    for key in INLINE_SECRETS:
        if _get(doc, key) not in (None, ""):
            raise SecretFileError(f"{what}: {path} holds {key.replace('/', '.')} inline: keep secrets in private "
                                  "files (telemetry.password_file, a key file) instead")
    for key in SECRET_PATHS:
        named = _get(doc, key)
        if named:
            check_private_file(str(named), f"{what} ({key.replace('/', '.')})", USERS_FILE_MAX)
    return doc


def _parse_error(message: str) -> str:
    """A zenoh parse error without the source line it quotes (which may hold a secret): its position and
    what was expected ("line 3, column 5: expected boolean or null"), or the message when it quotes none."""
    where = re.search(r"-->\s*(\d+):(\d+)", message)
    if not where:
        return error_text(message)
    expected = [ln.strip()[1:].strip() for ln in message.splitlines() if ln.strip().startswith("= ")]
    return f"line {where.group(1)}, column {where.group(2)}: {'; '.join(expected) or 'syntax error'}"


def secure_base(security: ZenohSecurity | None) -> dict[str, Any] | None:
    """The zenoh configuration `security` asks for, as a `base` for `zenoh_config_json` (None when it
    asks for nothing): the zenoh_config file's settings, then the user, its password (read from
    password_file, held only in the returned dict) and the users_file as `transport.auth.usrpwd`. Raises
    SecretFileError / ValueError naming the setting (see `read_password`, `check_users_file`,
    `read_zenoh_config`)."""
    if security is None or not security.enabled:
        return None
    s = security
    if bool(s.user) != bool(s.password_file):
        given, missing = ((s.what_user, s.what_password_file) if s.user else (s.what_password_file, s.what_user))
        raise ValueError(f"{given} needs {missing} (zenoh authenticates a user with its password)")
    if s.user and not USER_RE.fullmatch(s.user):
        raise ValueError(f"{s.what_user}: {s.user!r} is not a user name (1-64 characters, no blanks, ':', ';', "
                         "',', '=', '#' or control characters)")
    doc = read_zenoh_config(s.zenoh_config, s.what_zenoh_config) if s.zenoh_config else {}
    if s.user and s.password_file:
        _put(doc, "transport/auth/usrpwd/user", s.user)
        _put(doc, "transport/auth/usrpwd/password", read_password(s.password_file, s.what_password_file))
    if s.users_file:
        check_users_file(s.users_file, s.what_users_file)
        _put(doc, "transport/auth/usrpwd/dictionary_file", os.path.abspath(s.users_file))
    return doc


def zenoh_missing() -> str:
    """Why zenoh cannot be used ("" when it can)."""
    if zenoh is None:
        return f"eclipse-zenoh is not installed ({ZENOH_IMPORT_ERROR})"
    return ""


def zenoh_config_json(mode: str, listen: Sequence[str], connect: Sequence[str], multicast_scouting: bool,
                      gossip: bool, base: Mapping[str, Any] | None = None) -> str:
    """The zenoh JSON5 configuration for these settings (client mode never listens), written over `base`
    (a zenoh configuration as a dict, e.g. `secure_base(security)`: access control, authentication, TLS).

    A configuration that listens also enables the admin space, read-only, so that `listen_locators` can
    tell which ports the session got (see the module docstring). With a password in `base` the returned
    text holds it: hand it to zenoh, never to a log."""
    listen = list(listen) if mode == "peer" else []
    doc: dict[str, Any] = json.loads(json.dumps(base)) if base else {}
    for key, value in zip(OWN_KEYS, (mode, listen, list(connect), bool(multicast_scouting), bool(gossip)),
                          strict=True):
        _put(doc, key, value)
    if listen:
        _put(doc, "adminspace/enabled", True)
        _put(doc, "adminspace/permissions", {"read": True, "write": False})
    return json.dumps(doc)


def error_text(exc: BaseException | str) -> str:
    """The error text without zenoh's Rust source locations (" at /root/.cargo/...rs:61.") and with every
    password this process read (`read_password`, `check_users_file`) masked as "***"."""
    text = re.sub(r"\s*at /\S+?\.rs:\d+\.?", "", str(exc))
    text = re.sub(r"\s+", " ", text).strip() or type(exc).__name__
    return mask_secrets(text)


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
              log: Callable[[str], None],
              base: Mapping[str, Any] | None = None) -> tuple[Any, dict[str, list[str]]]:
    """Open the publisher's session; returns (session, {"listen": [...], "connect": [...]}): the locators
    it really listens on (`listen_locators`: bound ports, never port 0) and the endpoints it connects to.

    In peer mode a listen endpoint already in use (another vehicle on the host) is connected to instead,
    and its address with port 0 listened on (said once through `log`); an empty listen list means an
    OS-chosen loopback port, since zenoh peers do not relay for one another: a peer that does not listen
    is invisible to the peers that learn of it by gossip (e.g. `attctl telemetry` connecting to the first
    vehicle). `base`: see `zenoh_config_json`. Raises on any other failure.
    """
    _require()
    asked = list(listen)
    listen = list(listen) if mode == "peer" else []
    if mode == "peer" and not listen:
        listen = [EPHEMERAL_LOOPBACK]
    connect = list(connect)
    for _attempt in range(len(listen) + 1):
        try:
            session = open_session(zenoh_config_json(mode, listen, connect, multicast_scouting, gossip, base))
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
