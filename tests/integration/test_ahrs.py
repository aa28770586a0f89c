"""Attitude from the IMU: `attctl run --set estimator.kind=ahrs` flies `attctl sitl --set sim.protocol=px4` on x-io's
Fusion AHRS over HIL_SENSOR (gyro, accelerometer, magnetometer with noise and gyro bias), in lockstep over TCP.

Real subprocesses, loopback only, ports bound as 0 and read from ready lines, every wait bounded. Lockstep and
seeded noise: the record is the same bits whatever the load, so the bounds below are not timing-dependent.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from testkit import ROOT, Harness, final_stats, read_state, wait_sim_time

pytest.importorskip("imufusion")
pytestmark = pytest.mark.slow

NOISE = ("faults.noise.rate_std=[0.01,0.01,0.01]", "faults.noise.rate_bias=[0.002,-0.002,0.001]",
         "faults.noise.accel_std=0.2", "faults.noise.mag_std=0.005", "faults.seed=1")


def _fly(tmp_path: Path, harness: Harness, duration: float, *sitl_sets: str) -> tuple[dict, str]:
    """HOLD from a 0.3 rad roll on the AHRS for `duration` sim s (the SITL's rigid body: its gyro is body rates, as
    an AHRS assumes): (the state record's columns, the daemon's log)."""
    state = tmp_path / "state.csv"
    sitl = harness.sitl("sim.protocol=px4", "sim.speed=max", f"sim.duration={duration:g}", "plant.model=rigid_body",
                        "initial.attitude=[0.3,0,0]", *sitl_sets)
    port = sitl.ready["port"]
    d = harness.daemon(port, None, f"links.sim=tcp:127.0.0.1:{port}", "params.store=false", "estimator.kind=ahrs",
                       "mode=HOLD", "safety.auto_arm=true", "record.flight_logs=false", f"record.state_file={state}")
    try:
        assert sitl.wait(120) == 0, sitl.text()[-1500:]
        assert wait_sim_time(state, duration - 0.002, 60), d.text()[-1500:]
        assert d.stop() == 0, d.text()[-1500:]
        return read_state(state), d.text()
    finally:
        d.close()
        sitl.close()


def _tilt(cols: dict, suffix: str = "") -> np.ndarray:
    return np.hypot(cols[f"roll{suffix}"], cols[f"pitch{suffix}"])


def test_ahrs_levels_from_a_tilt_and_holds_on_a_noisy_imu(tmp_path: Path, harness: Harness) -> None:
    """From a true 0.3 rad roll to level and held, flown on the estimate: the record has the estimate (roll, pitch,
    yaw), the truth beside it (roll_truth..) and the error (estimate_error) — within 0.1 rad from the first tick
    (aligned on the first noisy sample), 0.02 rad after 1 s; the true tilt under 0.02 rad after 3 s."""
    cols, log = _fly(tmp_path, harness, 5.0, *NOISE)
    t = np.array(cols["t"])
    err = np.array(cols["estimate_error"])
    assert len(t) == 5000 and abs(cols["roll_truth"][0] - 0.3) < 1e-6
    assert abs(cols["roll"][0] - 0.3) < 0.1  # the estimate, aligned on the first sample
    assert np.all(np.isfinite(err)) and err.max() < 0.1, err.max()
    assert err[t >= 1.0].max() < 0.02, err[t >= 1.0].max()
    assert _tilt(cols, "_truth")[t >= 3.0].max() < 0.02, "the vehicle did not level"
    # flown on the estimate, not on the truth: the two differ by the sensor noise
    assert np.abs(np.array(cols["roll"]) - np.array(cols["roll_truth"])).max() > 1e-3
    # armed and in HOLD on every tick (the daemon's log may say FAILSAFE after the simulator exited: not checked)
    assert all(a == 1.0 for a in cols["armed"]) and set(cols["mode"]) == {"HOLD"}
    counters = final_stats(log)["counters"]
    assert counters.get("estimator_rejected", 0) == 0 and counters["hil_sensor"] >= 5000


def test_an_accelerometer_frame_bug_fails(tmp_path: Path, harness: Harness) -> None:
    """The same flight with the simulator's accelerometer in FLU (y, z negated, `sim.accel_frame=flu`): the AHRS
    believes the level vehicle upside down and the bounds of the test above fail — the estimate error is near π
    and the vehicle does not level."""
    cols, _ = _fly(tmp_path, harness, 2.0, "sim.accel_frame=flu")
    t = np.array(cols["t"])
    assert np.array(cols["estimate_error"])[t >= 1.0].max() > 1.0
    assert _tilt(cols, "_truth")[t >= 1.5].max() > 0.02


def test_ahrs_over_the_udp_sim_link_is_a_config_error() -> None:
    r = subprocess.run([sys.executable, "-m", "attctl", "run", "--set", "estimator.kind=ahrs", "--check-config"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "estimator.kind: ahrs" in r.stderr and "links.sim" in r.stderr
