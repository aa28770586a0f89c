"""`TelemetrySettings`: the plain, validated values a telemetry publisher is built from.

The daemon maps its `telemetry` config section onto them (`TelemetrySettings.from_config`); the SITL,
the benchmarks and the tests build them directly. Construction validates every value (ValueError naming
the config key); nothing here does I/O except `check_files()`, which reads the security files
(`session.ZenohSecurity`) so that a caller can refuse them before opening anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from attctl.telemetry.channels import check_key_prefix
from attctl.telemetry.session import DEFAULT_ENDPOINT, MODES, ZenohSecurity


@dataclass(frozen=True)
class TelemetrySettings:
    """Plain values for the telemetry session (the daemon maps its config onto these).

    mode: "peer" or "client"; listen/connect: zenoh endpoints ("tcp/127.0.0.1:7447"), listen is ignored in
    client mode, and an empty listen in peer mode means an OS-chosen loopback port (zenoh peers do not
    relay for each other, so a peer must be reachable to be seen by peers that learn of it by gossip);
    multicast_scouting: UDP multicast discovery (off: nothing leaves the host unless an endpoint says so);
    gossip: peers tell each other about peers; key_prefix: e.g. "attctl/1";
    state_hz: state decimation in Hz of the tick time t (0 = publish every call);
    user, password_file, users_file, zenoh_config: zenoh authentication and access control from files
    (`session.ZenohSecurity`; read by `open()`, checked by `check_files()`).
    """

    enabled: bool = True
    mode: str = "peer"
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = True
    key_prefix: str = "attctl/1"
    state_hz: float = 100.0
    user: str | None = None
    password_file: str | None = None
    users_file: str | None = None
    zenoh_config: str | None = None

    @classmethod
    def from_config(cls, tc: Any, sysid: int = 1) -> TelemetrySettings:
        """The settings of a `telemetry` config section (attctl.config.sections.TelemetryConfig), with
        {sysid} substituted in its key prefix."""
        return cls(enabled=tc.enabled, mode=tc.mode, listen=tuple(tc.listen), connect=tuple(tc.connect),
                   multicast_scouting=tc.multicast_scouting, gossip=tc.gossip,
                   key_prefix=tc.key_prefix.format(sysid=sysid), state_hz=tc.state_hz,
                   user=getattr(tc, "user", None), password_file=getattr(tc, "password_file", None),
                   users_file=getattr(tc, "users_file", None), zenoh_config=getattr(tc, "zenoh_config", None))

    @property
    def security(self) -> ZenohSecurity:
        """The authentication and access-control settings (config keys telemetry.*)."""
        return ZenohSecurity(self.user, self.password_file, self.users_file, self.zenoh_config)

    def check_files(self) -> None:
        """Raise ValueError (session.SecretFileError) naming the setting and the fix when a file the
        security settings name is missing, malformed or accessible by others; never shows a secret."""
        if self.enabled:
            self.security.check()

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):
            value = getattr(self, name)
            if isinstance(value, str):
                value = (value,)
            value = tuple(value)
            if not all(isinstance(ep, str) and ep.strip() for ep in value):
                raise ValueError(f"telemetry.{name}: endpoints must be non-empty strings, got {value!r}")
            object.__setattr__(self, name, value)
        for name in ("user", "password_file", "users_file", "zenoh_config"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value):
                raise ValueError(f"telemetry.{name}: expected a non-empty string or null, got {type(value).__name__}")
        if self.mode not in MODES:
            raise ValueError(f"telemetry.mode: {self.mode!r} is not one of {', '.join(MODES)}")
        hz = self.state_hz
        if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not math.isfinite(hz) or hz < 0:
            raise ValueError(f"telemetry.state_hz: {hz!r} must be a finite number >= 0 (0 = every tick)")
        check_key_prefix(self.key_prefix)
