"""The daemon's test-only fault injection (the safe-stop tests), from the environment variable FAULT_ENV.

Comma-separated: "tick:N" raises in the N-th tick, "handler:MSGTYPE" in the handler of that GCS message
type; "startup-delay:S" / "shutdown-delay:S" make open() (after binding) / shutdown() (after the rotors are
zeroed) take S seconds longer. Unset (always, outside the tests): nothing is installed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from attctl.control.events import InjectedFault
from attctl.daemon.logs import log
from attctl.daemon.tick import Tick

FAULT_ENV = "ATTCTL_TEST_FAULT"


class FaultHook:
    """The delays asked for (`delay(kind)` sleeps them); `install` also arms the tick and handler faults."""

    def __init__(self, delays: dict[str, float]) -> None:
        self.delays = delays

    @classmethod
    def install(cls, spec: str, tick: Tick, handlers: dict[str, tuple[Callable[..., Any], bool]]) -> FaultHook:
        """Arm the faults of `spec` in `tick` and the receiver's `handlers` table."""
        delays: dict[str, float] = {}
        for item in filter(None, spec.split(",")):
            kind, _, arg = item.partition(":")
            if kind == "tick" and arg.isdigit():
                tick.fault_at_tick = int(arg)
            elif kind == "handler" and arg in handlers:
                handlers[arg] = (_faulty_handler(arg), handlers[arg][1])
            elif kind in ("startup-delay", "shutdown-delay"):
                delays[kind] = float(arg)
        return cls(delays)

    def delay(self, kind: str) -> None:
        if kind in self.delays:
            log(f"test hook: {kind} {self.delays[kind]:g} s")
            time.sleep(self.delays[kind])


def _faulty_handler(msg_type: str) -> Callable[[float, Any, Any], None]:
    def faulty(now: float, peer: Any, m: Any) -> None:
        raise InjectedFault(f"test fault injected in the {msg_type} handler")

    return faulty
