"""GCS streams on the stream clock: in lockstep a ground station sees each stream at its rate per *sim* second.

A real SITL (`python -m sitl`) at `sim.speed` 0.5 and at `max` (as fast as possible), a real `attctl run` in
lockstep, and a pymavlink ground station on loopback UDP that attaches with a HEARTBEAT. It counts the ATTITUDE
messages by the sim time they carry (time_boot_ms, the sim time of the tick they report) over a few sim
seconds: ≈ ATC_SR_ATT (50 Hz) per sim second at either speed. Before the fix the schedule ran on the wall clock:
~100 per sim second at 0.5×, 50 / speed at max.

The other fast streams are off (they are not what is measured, and at max speed a Python reader of every default
stream could fall behind its socket); the links' data rate is raised so that the byte budget (wall time) never
limits ATTITUDE however fast the plant runs. Every wait is bounded; no fixed sleeps.
"""

from __future__ import annotations

import time

import pytest
from testkit import Harness, recv

RATE_HZ = 50.0  # ATC_SR_ATT's default
WINDOW_S = 3.0  # sim seconds counted
SETTLE_S = 1.0  # sim seconds skipped after the first ATTITUDE of the run (start-up)
#: ATTITUDE per sim second accepted: wide enough for a loaded 2-core machine, tight enough that the wall-clock
#: schedule fails (100 per sim second at 0.5x).
LOW, HIGH = 35.0, 65.0
QUIET = ("attitude_target", "attitude_quaternion", "debug_vect", "servo_output_raw", "actuator_output_status",
         "lyapunov")


def _attitude_stamps(harness: Harness, speed: str, duration: float) -> list[int]:
    sitl = harness.sitl(f"sim.speed={speed}", f"sim.duration={duration}", "initial.attitude=[0,0,0]",
                        "initial.rates=[0,0,0]")
    gcs = harness.gcs()
    d = harness.daemon(sitl, gcs, "mode=HOLD", "safety.auto_arm=true", "links.data_rate=10000000",
                       *(f"streams.{n}=0" for n in QUIET))
    assert recv(gcs, "HEARTBEAT", 15) is not None, d.text()[-1500:]
    gcs.mav.heartbeat_send(6, 8, 0, 0, 4)  # a ground station (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) attaches
    stamps: list[int] = []
    end = time.monotonic() + 120.0
    while sitl.alive() and time.monotonic() < end:  # the plant stops at sim.duration (the streams go on)
        m = recv(gcs, "ATTITUDE", timeout=0.5)
        if m is not None:
            stamps.append(int(m.time_boot_ms))
    assert sitl.wait(10) == 0, sitl.text()[-1500:]
    assert d.stop() == 0, d.text()[-1500:]
    return stamps


def _per_sim_second(stamps: list[int]) -> tuple[float, list[int], tuple[float, float]]:
    """ATTITUDE per sim second over WINDOW_S sim seconds starting SETTLE_S after the first stamp of the run,
    the count of each sim second of that window, and the window (sim s)."""
    running = [s for s in stamps if s > 0]  # 0: before the first tick (the plant not there yet)
    assert running, f"no ATTITUDE with sim time: {stamps[:20]}"
    t0 = running[0] / 1000.0 + SETTLE_S
    t1 = t0 + WINDOW_S
    assert running[-1] / 1000.0 >= t1, (f"the run ended at sim time {running[-1] / 1000.0:.3f} s, before the "
                                        f"window [{t0:.3f}, {t1:.3f}) s")
    inside = [s / 1000.0 for s in running if t0 <= s / 1000.0 < t1]
    bins = [sum(1 for t in inside if t0 + k <= t < t0 + k + 1) for k in range(int(WINDOW_S))]
    return len(inside) / WINDOW_S, bins, (t0, t1)


@pytest.mark.parametrize("speed, duration", [("0.5", 6.0), ("max", 8.0)])
def test_attitude_per_sim_second_is_its_rate_at_any_plant_speed(harness: Harness, speed: str,
                                                                duration: float) -> None:
    stamps = _attitude_stamps(harness, speed, duration)
    rate, bins, (t0, t1) = _per_sim_second(stamps)
    print(f"\nsim.speed={speed}: {rate:.1f} ATTITUDE per sim second over [{t0:.2f}, {t1:.2f}) s "
          f"(per sim second: {bins}; ATC_SR_ATT {RATE_HZ:g} Hz)")
    assert LOW <= rate <= HIGH, (speed, rate, bins)
    assert stamps == sorted(stamps)  # sim time never goes backwards within one run
