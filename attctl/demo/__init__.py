"""`attctl demo`: the main job — the SITL and the daemon flying the paper's trajectories.

    attctl demo [--duration S] [--law NAME|all] [--realtime] [--out DIR] [--vehicles N]
                [--telemetry] [--gcs URL] [-c FILE] [--set KEY=VALUE]... [--sitl-set KEY=VALUE]...

What it does, per law flown (`--law all`: CBSC, SFTBSC, NFTBSC one after another):

1. starts `attctl sitl` for every vehicle i = 1..N (lockstep at speed `max`, stopping by itself at
   sim time = duration; or real time with `--realtime`) on an OS-chosen loopback UDP port, which it
   reports on its ready line;
2. then `attctl run` (mode TRAJECTORY, auto-arm, state record in DIR, Zenoh telemetry only with
   `--telemetry`) sending to that port; its GCS and offboard links send to UDP sockets the demo binds
   and holds (nobody reads them, so the demo never collides with a ground station or app on
   14550/14540; `--gcs` points the GCS link at one). Children are started through attctl.procs:
   `sys.executable -m attctl ...`, each in its own session, output in DIR/logs/, SIGTERM if the demo
   dies (PR_SET_PDEATHSIG on Linux);
3. shows a live progress line on stderr by tailing the state records: sim time / duration,
   |z1| per axis (rad), ticks per wall second, saturated fraction;
4. stops both children when sim time ≥ duration (SIGINT, wait, SIGKILL), also on Ctrl-C or
   SIGTERM of the demo (exit 130, no process left behind). A child that exits early is a failure:
   its stderr tail is printed and the demo exits 1;
5. writes DIR/metrics.json in `attctl paper`'s shape — {"dt", "duration", "laws": {law: {"roll" |
   "pitch" | "yaw": {settle_time_s, iae, u_peak, du_peak, final_error}}}} from the recorded z1 (rad)
   and commanded torques u2..u4 (N·m) through `attctl.core.metrics.MetricsAccumulator` (the one metrics
   implementation), plus "runs" (wall time, ticks, sim/wall ratio, saturation) and, with several
   vehicles, "vehicles" {sysid: {law: ...}} ("laws" is then vehicle 1's) — the plots attitude.png
   (attitude vs reference), errors.png (z1), torques.png (commanded vs applied), rotors.png
   (Ω1..Ω4), and prints the summary table.

Time in the records and metrics is the trajectory time t − t_arm (s): sim time in lockstep, the
daemon's monotonic control clock in real time. The demo never imports `sitl/` (it runs it).

Modules: orchestration (children, flying, Ctrl-C), recording (the state record), report (metrics.json,
summary table, plots), health (the Docker HEALTHCHECK), cli (arguments, main).
"""

from __future__ import annotations

from collections.abc import Sequence

from attctl.demo.health import healthcheck


def main(argv: Sequence[str] | None = None) -> int:
    """`attctl demo` (attctl.demo.cli.main; imported here lazily so that the health check stays light)."""
    from attctl.demo.cli import main as _main

    return _main(argv)


__all__ = ["healthcheck", "main"]
