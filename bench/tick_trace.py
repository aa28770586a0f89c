"""Trace one lockstep tick of the daemon as wired: which Python functions, modules and classes it passes.

    .venv/bin/python bench/tick_trace.py

Builds `attctl run`'s Daemon (HOLD, armed, no telemetry, every link to a socket held here), feeds it one
vehicle state as the sim link decodes it, and records every Python-level call (sys.setprofile) from the state
to the published sample: `Tick.on_state` (the pass: commander, controller, one send) → `Reporter.record` →
`Daemon._publish`. Prints the call count, the modules and classes passed, and the calls in order.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections import Counter

from attctl import procs
from attctl.config.schema import load_config
from attctl.config.sections import AttctlConfig
from attctl.control.vehicle import VehicleState
from attctl.daemon.service import Daemon


def main() -> int:
    with contextlib.ExitStack() as held, open(os.devnull, "w") as null:
        sim, gcs, off = (f"udpout:127.0.0.1:{procs.port_of(held.enter_context(procs.udp_socket()))}"
                         for _ in range(3))
        cfg = load_config(AttctlConfig, None, [
            "telemetry.enabled=false", "links.gcs_local_port=0", "links.offboard_local_port=0",
            f"links.sim={sim}", f"links.gcs={gcs}", f"links.offboard={off}", "mode=HOLD", "params.store=false"])
        with contextlib.redirect_stderr(null):
            d = Daemon(cfg)
            d.open()
        try:
            tick = d.tick
            tick.commander.armed = True
            now = time.monotonic()
            for k in range(3):  # warm up: the first pass anchors the mode and arms
                d.reporter.record(tick.on_state(VehicleState(k * 1e-3, (0.1, 0.2, 0.3), (0.1, 0.1, 0.1), now,
                                                             k * 1000), now))
                if tick.pending:
                    d._publish(now)
            calls: list[tuple[str, str]] = []

            def prof(frame, event, arg):
                if event == "call":
                    code = frame.f_code
                    calls.append((frame.f_globals.get("__name__", "?"), code.co_qualname))

            st = VehicleState(3e-3, (0.1, 0.2, 0.3), (0.1, 0.1, 0.1), now, 3000)
            sys.setprofile(prof)
            try:
                sample = tick.on_state(st, now)
                assert sample is not None
                d.reporter.record(sample)
                if tick.pending:
                    d._publish(now)
            finally:
                sys.setprofile(None)
        finally:
            with contextlib.redirect_stderr(null):
                d.shutdown()
    ours = [(m, q) for m, q in calls if m.startswith(("attctl", "sitl"))]
    modules = Counter(m for m, _ in ours)
    classes = sorted({f"{m}.{q.split('.')[0]}" for m, q in ours if "." in q and not q.startswith("<")})
    print(f"python calls: {len(calls)} ({len(ours)} in attctl), modules: {len(modules)}, classes: {len(classes)}")
    for m, n in modules.most_common():
        print(f"  {n:3d}  {m}")
    print("classes:", ", ".join(c.rsplit(".", 1)[-1] for c in classes))
    print("calls in order:")
    for m, q in calls:
        print(f"  {m}.{q}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
