"""What both SITL servers (attctl's UDP protocol, sitl.server; PX4's simulator interface, sitl.px4_server) do alike
beside their protocols: when they beat and report (`Housekeeping`: HEARTBEAT, status line, the counters line a
SIGUSR1 asks for) and how they step the plant (`PlantRun`: one dt, the truth row, the end of `sim.duration`).
Times are `time.monotonic()` seconds."""

from __future__ import annotations

import math
from collections.abc import Callable

from sitl.config import SitlConfig
from sitl.counters import SitlCounters
from sitl.truth import TruthOutput
from sitl.vehicle import Vehicle


class Housekeeping:
    """Calls `beat()` every 1/`sim.heartbeat_hz` s and `status(prefix)` every `sim.status_period` s (never when 0),
    and `status("sitl: counters")` once after `request_counters()` (the SIGUSR1 handler's call)."""

    def __init__(self, cfg: SitlConfig, beat: Callable[[], None], status: Callable[[str], None]) -> None:
        self.beat, self.status = beat, status
        self.hb_period = 1.0 / cfg.sim.heartbeat_hz if cfg.sim.heartbeat_hz > 0 else math.inf
        self.status_period = cfg.sim.status_period if cfg.sim.status_period > 0 else math.inf
        self._next_hb = self._next_status = math.inf
        self.counters_wanted = False

    def start(self, now: float) -> None:
        """The first HEARTBEAT at once, the first status line one period later."""
        self._next_hb, self._next_status = now, now + self.status_period

    def request_counters(self) -> None:
        self.counters_wanted = True

    def run(self, now: float) -> float:
        """Do what is due at `now`; the next monotonic time something is."""
        if now >= self._next_hb:
            self.beat()
            self._next_hb = now + self.hb_period
        if now >= self._next_status:
            self.status("sitl: status")
            self._next_status = now + self.status_period
        if self.counters_wanted:
            self.counters_wanted = False
            self.status("sitl: counters")
        return min(self._next_hb, self._next_status)


class PlantRun:
    """`step()` integrates `vehicle` one dt (its truth row to `truth` when that output is on), counts the step, and
    says whether the run's `sim.duration` is reached (never when it is 0)."""

    def __init__(self, cfg: SitlConfig, vehicle: Vehicle, truth: TruthOutput, counters: SitlCounters) -> None:
        self.vehicle, self.truth, self.counters = vehicle, truth, counters
        self.end_k = (int(round(cfg.sim.duration * 1e6)) // cfg.sim.dt_us) if cfg.sim.duration > 0 else -1

    def step(self) -> bool:
        """One step; True when it was the run's last."""
        if self.truth.active:
            self.truth.write(self.vehicle.step(True))
        else:
            self.vehicle.step(False)
        self.counters.steps += 1
        return self.vehicle.k == self.end_k
