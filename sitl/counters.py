"""The SITL server's counters (`SitlCounters`): what it counted, printed at exit, on SIGUSR1 and in the status line.

Every counter is a number of events (datagrams, messages, steps, clients...) since the server started; the
line is `name=value ...` in field order (the order below), which the tests and whoever reads the log rely on.
"""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass
class SitlCounters:
    """What the server counted; printed at exit, on SIGUSR1 and in the status line."""

    datagrams: int = 0
    malformed: int = 0
    wrong_type: int = 0
    heartbeats_in: int = 0
    actuator_in: int = 0
    stale_actuator: int = 0
    nonfinite_controls: int = 0
    out_of_range_controls: int = 0
    lost_state: int = 0
    lost_actuator: int = 0
    steps: int = 0
    states_sent: int = 0
    resends: int = 0
    clients: int = 0
    send_errors: int = 0
    command_timeouts: int = 0
    state_clamped: int = 0
    overruns: int = 0
    foreign: int = 0
    unsigned_refused: int = 0
    bad_signature: int = 0
    client_gone: int = 0

    def line(self) -> str:
        """`name=value ...` of every counter."""
        return " ".join(f"{f.name}={getattr(self, f.name)}" for f in fields(self))
