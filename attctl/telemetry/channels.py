"""The publisher's keys and their zenoh declarations: the key layout under a prefix, and `Channels`,
the session with one JSON publisher per key and the `<prefix>/config` queryable.

Layout (the package docstring, `attctl.telemetry`, lists what each key carries): `<prefix>/state`,
`/loop`, `/status`, `/events` are declared when the session opens (`PUBLISHED`); any other suffix a
caller publishes on (e.g. the SITL's "truth") is declared the first time it is used; `<prefix>/config`
is a queryable (`CONFIG`). A prefix is a plain key (`check_key_prefix`).

`Channels` touches zenoh only through `session` (`open_peer`, `declare_json_publisher`) and the objects'
own methods; it never logs and never swallows an error of `open()` or `put()`: the publisher
(`publisher.Telemetry`) decides what a failure means. `close()` never raises.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from attctl.telemetry.session import declare_json_publisher, open_peer, secure_base

if TYPE_CHECKING:
    from attctl.telemetry.settings import TelemetrySettings

#: The keys (suffixes of the prefix) declared when the session opens.
PUBLISHED = ("state", "loop", "status", "events")
#: The suffix of the config queryable.
CONFIG = "config"


def check_key_prefix(p: Any) -> None:
    """Raise ValueError unless `p` is a plain key such as "attctl/1" (no wildcards, no empty chunk, no
    leading or trailing '/')."""
    if (not isinstance(p, str) or not p or p.startswith("/") or p.endswith("/") or "//" in p
            or any(c in p for c in "*$?#")):
        raise ValueError(f"telemetry.key_prefix: {p!r} must be a plain key like 'attctl/1' "
                         "(no wildcards, no leading/trailing '/')")


class Channels:
    """One zenoh session and what is declared on it under `prefix` (module docstring)."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.session: Any = None
        self._pubs: dict[str, Any] = {}
        self._queryable: Any = None

    def key(self, suffix: str) -> str:
        """The full key of `suffix`: f"{prefix}/{suffix}"."""
        return f"{self.prefix}/{suffix}"

    def open(self, s: TelemetrySettings, log: Callable[[str], None],
             on_query: Callable[[Any], None]) -> dict[str, list[str]]:
        """Open the session (`session.open_peer`, with the security settings' configuration), declare the
        PUBLISHED keys and the config queryable (answered by `on_query`, on a zenoh thread). Returns the
        endpoints ({"listen": bound locators, "connect": [...]}). Raises what zenoh or the security files
        raise ("telemetry.password_file: ..."); what was declared stays for `close()`."""
        base = secure_base(s.security)
        self.session, endpoints = open_peer(s.mode, s.listen, s.connect, s.multicast_scouting, s.gossip, log, base)
        for suffix in PUBLISHED:
            self._declare(suffix)
        self._queryable = self.session.declare_queryable(self.key(CONFIG), on_query)
        return endpoints

    def _declare(self, suffix: str) -> Any:
        pub = declare_json_publisher(self.session, self.key(suffix))
        self._pubs[suffix] = pub
        return pub

    def put(self, suffix: str, data: bytes) -> None:
        """Put `data` (JSON) on `suffix`'s key, declaring its publisher first if new; raises what zenoh raises."""
        pub = self._pubs.get(suffix)
        if pub is None:
            pub = self._declare(suffix)
        pub.put(data)

    def session_closed(self) -> bool:
        """Whether the session is gone (never opened, closed, or unable to say)."""
        try:
            return bool(self.session is None or self.session.is_closed())
        except Exception:
            return True

    def close(self) -> None:
        """Undeclare the queryable and the publishers, close the session; never raises, idempotent."""
        for obj in [self._queryable, *self._pubs.values()]:
            if obj is not None:
                with contextlib.suppress(Exception):
                    obj.undeclare()
        self._queryable = None
        self._pubs = {}
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
        self.session = None
