"""The guaranteed safe stop (issues 11 and 14): an exception in a tick or in a GCS handler → rotors commanded to
zero, a CRITICAL STATUSTEXT, the traceback in the log, exit 1; SIGTERM during start-up; a second Ctrl-C forces
the exit. Faults are injected with the daemon's test-only hook (ATTCTL_TEST_FAULT)."""

from __future__ import annotations

import csv
import os
import signal
import time
from pathlib import Path

from pymavlink import mavutil
from testkit import Harness, recv

from attctl import procs

MAV = mavutil.mavlink


def _daemon_with_fault(harness: Harness, sitl: procs.Child, gcs, fault: str, *sets: str) -> procs.Child:
    os.environ["ATTCTL_TEST_FAULT"] = fault
    try:
        return harness.daemon(sitl, gcs, "mode=TRAJECTORY", "safety.auto_arm=true", *sets)
    finally:
        del os.environ["ATTCTL_TEST_FAULT"]


def _last_truth_row(path: Path) -> dict[str, float]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: float(v) for k, v in rows[-1].items()}


def _wait_exit(child: procs.Child, timeout: float = 20.0) -> int:
    end = time.monotonic() + timeout
    while child.alive() and time.monotonic() < end:
        time.sleep(0.02)
    assert not child.alive(), f"{child.name} did not exit:\n{child.text()[-1500:]}"
    return child.wait()


def test_exception_in_a_tick_stops_safely(harness: Harness, tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    sitl = harness.sitl("sim.speed=1.0", f"truth.file={truth}")
    gcs = harness.gcs()
    d = _daemon_with_fault(harness, sitl, gcs, "tick:1500")
    assert recv(gcs, "HEARTBEAT", timeout=10, cond=lambda h: h.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
    st = recv(gcs, "STATUSTEXT", timeout=20, cond=lambda m: "CRITICAL internal error" in m.text)
    assert st is not None and st.severity == MAV.MAV_SEVERITY_CRITICAL
    assert _wait_exit(d) == 1
    text = d.text()
    assert "Traceback" in text and "InjectedFault: test fault injected at tick 1500" in text
    assert "stopped: rotors commanded to zero" in text
    assert sitl.stop() == 0  # the SITL writes its truth record at exit
    last = _last_truth_row(truth)
    assert last["armed"] == 0.0 and all(last[f"c{i}"] == 0.0 for i in (1, 2, 3, 4)), last
    assert last["t"] >= 1.4  # it flew (armed) until the fault


def test_exception_in_a_gcs_handler_stops_safely(harness: Harness, tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    sitl = harness.sitl("sim.speed=1.0", f"truth.file={truth}")
    gcs = harness.gcs()
    d = _daemon_with_fault(harness, sitl, gcs, "handler:PARAM_REQUEST_LIST")
    assert recv(gcs, "HEARTBEAT", timeout=10, cond=lambda h: h.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
    gcs.mav.param_request_list_send(1, 1)
    st = recv(gcs, "STATUSTEXT", timeout=20, cond=lambda m: "CRITICAL internal error" in m.text)
    assert st is not None
    assert _wait_exit(d) == 1
    assert "InjectedFault: test fault injected in the PARAM_REQUEST_LIST handler" in d.text()
    assert sitl.stop() == 0
    last = _last_truth_row(truth)
    assert last["armed"] == 0.0 and all(last[f"c{i}"] == 0.0 for i in (1, 2, 3, 4)), last


def test_sigterm_during_start_up_is_a_clean_stop(harness: Harness) -> None:
    sitl = harness.sitl("sim.speed=1.0")
    os.environ["ATTCTL_TEST_FAULT"] = "startup-delay:3"
    try:
        d = harness.daemon(sitl, None, ready=False)
    finally:
        del os.environ["ATTCTL_TEST_FAULT"]
    assert d.wait_for("test hook: startup-delay", 20)  # links bound, still starting
    os.kill(d.pid, signal.SIGTERM)
    assert _wait_exit(d) == 0
    assert "stopped: rotors commanded to zero" in d.text() and "Traceback" not in d.text()


def test_a_second_ctrl_c_forces_the_exit(harness: Harness) -> None:
    sitl = harness.sitl("sim.speed=1.0")
    os.environ["ATTCTL_TEST_FAULT"] = "shutdown-delay:60"
    try:
        d = harness.daemon(sitl, None, "mode=TRAJECTORY", "safety.auto_arm=true")
    finally:
        del os.environ["ATTCTL_TEST_FAULT"]
    os.kill(d.pid, signal.SIGINT)
    assert d.wait_for("test hook: shutdown-delay", 20)  # rotors already zeroed, a slow shutdown under way
    t0 = time.monotonic()
    os.kill(d.pid, signal.SIGINT)
    assert _wait_exit(d, 10) == 130
    assert time.monotonic() - t0 < 5
