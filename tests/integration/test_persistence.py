"""Parameters survive restarts (issue 14): the per-vehicle parameter file with a real daemon, a real SIGKILL,
MAV_CMD_PREFLIGHT_STORAGE, broken files; and records that survive a SIGKILL."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import yaml
from pymavlink import mavutil
from testkit import PY, ROOT, Harness, recv

MAV = mavutil.mavlink
PREFLIGHT_STORAGE = 245


def _wait_file(path: Path, cond, timeout: float = 10.0) -> dict:
    """The parsed parameter file once `cond(doc)` holds (the daemon writes it on its own thread)."""
    end = time.monotonic() + timeout
    doc: dict = {}
    while time.monotonic() < end:
        try:
            doc = yaml.safe_load(path.read_text()) or {}
        except (OSError, yaml.YAMLError):
            doc = {}
        if cond(doc):
            return doc
        time.sleep(0.02)
    raise AssertionError(f"{path} never reached the expected content; last: {doc}")


def _heard(gcs) -> None:
    """Wait until the ground station has heard the daemon (a pymavlink udpin answers only whom it heard)."""
    assert recv(gcs, "HEARTBEAT", timeout=10) is not None


def _read_param(gcs, name: str) -> float:
    gcs.mav.param_request_read_send(1, 1, name.encode(), -1)
    pv = recv(gcs, "PARAM_VALUE", timeout=5, cond=lambda m: m.param_id == name)
    assert pv is not None, name
    return float(pv.param_value)


def test_param_set_survives_sigkill_and_reset_brings_defaults_back(harness: Harness, tmp_path: Path) -> None:
    pfile = tmp_path / "vehicle1.yaml"
    sitl = harness.sitl("sim.speed=1.0")
    gcs = harness.gcs()
    d = harness.daemon(sitl, gcs, extra=["--params", str(pfile)])
    assert "parameters: no file at" in d.text()
    _heard(gcs)
    gcs.mav.param_set_send(1, 1, b"ATC_K1", 3.25, MAV.MAV_PARAM_TYPE_REAL32)
    pv = recv(gcs, "PARAM_VALUE", timeout=5, cond=lambda m: m.param_id == "ATC_K1")
    assert pv is not None and pv.param_value == 3.25
    # a rate set by command is not a parameter write: it is never persisted (as in PX4)
    gcs.mav.command_long_send(1, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, MAV.MAVLINK_MSG_ID_ATTITUDE, 100000,
                              0, 0, 0, 0, 0)
    assert recv(gcs, "COMMAND_ACK", timeout=5, cond=lambda m: m.command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL)
    doc = _wait_file(pfile, lambda doc: doc.get("params", {}).get("ATC_K1") == 3.25)
    assert doc["version"] == 1 and doc["sysid"] == 1 and doc["params"] == {"ATC_K1": 3.25}
    d.kill()  # SIGKILL: no shutdown, no chance to save anything more
    d2 = harness.daemon(sitl, gcs, extra=["--params", str(pfile)], name="daemon2")
    assert f"parameters: 1 value(s) from {pfile}" in d2.text()
    _heard(gcs)
    assert _read_param(gcs, "ATC_K1") == 3.25
    # QGC's "Reset all to defaults": MAV_CMD_PREFLIGHT_STORAGE param1 = 2
    gcs.mav.command_long_send(1, 1, PREFLIGHT_STORAGE, 0, 2, 0, 0, 0, 0, 0, 0)
    got = []
    end = time.monotonic() + 5
    while time.monotonic() < end and not (any(m.get_type() == "COMMAND_ACK" for m in got)
                                          and any(m.get_type() == "PARAM_VALUE" for m in got)):
        m = gcs.recv_match(type=["COMMAND_ACK", "PARAM_VALUE"], blocking=True, timeout=0.5)
        if m is not None and (m.get_type() == "PARAM_VALUE" and m.param_id == "ATC_K1" or
                              m.get_type() == "COMMAND_ACK" and m.command == PREFLIGHT_STORAGE):
            got.append(m)
    ack = [m for m in got if m.get_type() == "COMMAND_ACK"]
    pvs = [m for m in got if m.get_type() == "PARAM_VALUE"]
    assert ack and ack[0].result == MAV.MAV_RESULT_ACCEPTED
    assert pvs and pvs[0].param_value == 2.0  # every changed parameter announced with its default
    _wait_file(pfile, lambda doc: doc.get("params") == {})
    assert d2.stop() == 0


def test_storage_commands_reload_and_write(harness: Harness, tmp_path: Path) -> None:
    pfile = tmp_path / "p.yaml"
    gcs = harness.gcs()
    sitl = harness.sitl("sim.speed=1.0")
    d = harness.daemon(sitl, gcs, extra=["--params", str(pfile)])
    _heard(gcs)
    pfile.write_text("version: 1\nparams:\n  ATC_K2: 0.75\n")  # edited by hand while flying
    gcs.mav.command_long_send(1, 1, PREFLIGHT_STORAGE, 0, 0, 0, 0, 0, 0, 0, 0)  # reload
    ack = recv(gcs, "COMMAND_ACK", timeout=5, cond=lambda m: m.command == PREFLIGHT_STORAGE)
    assert ack is not None and ack.result == MAV.MAV_RESULT_ACCEPTED
    assert _read_param(gcs, "ATC_K2") == 0.75
    pfile.write_text("version: 1\nparams: {ATC_K2: 0.75\n")  # broken: the reload fails, nothing changes
    gcs.mav.command_long_send(1, 1, PREFLIGHT_STORAGE, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = recv(gcs, "COMMAND_ACK", timeout=5, cond=lambda m: m.command == PREFLIGHT_STORAGE)
    assert ack is not None and ack.result == MAV.MAV_RESULT_FAILED
    assert _read_param(gcs, "ATC_K2") == 0.75
    gcs.mav.command_long_send(1, 1, PREFLIGHT_STORAGE, 0, 1, 0, 0, 0, 0, 0, 0)  # write the current values
    ack = recv(gcs, "COMMAND_ACK", timeout=5, cond=lambda m: m.command == PREFLIGHT_STORAGE)
    assert ack is not None and ack.result == MAV.MAV_RESULT_ACCEPTED
    _wait_file(pfile, lambda doc: doc.get("params") == {"ATC_K2": 0.75})
    assert d.stop() == 0


def test_without_storage_the_storage_commands_are_denied(harness: Harness) -> None:
    gcs = harness.gcs()
    d = harness.daemon(harness.sitl("sim.speed=1.0"), gcs, extra=["--no-params"])
    assert "parameter storage off" in d.text()
    _heard(gcs)
    gcs.mav.command_long_send(1, 1, PREFLIGHT_STORAGE, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = recv(gcs, "COMMAND_ACK", timeout=5, cond=lambda m: m.command == PREFLIGHT_STORAGE)
    assert ack is not None and ack.result == MAV.MAV_RESULT_DENIED
    assert d.stop() == 0


def test_a_broken_parameter_file_is_exit_2_naming_it(tmp_path: Path) -> None:
    for text, problem in [("version: 1\nparams: {ATC_K1: 3.0\n", "not valid YAML"), ("", "empty or truncated"),
                          ("version: 1\nparams: {ATC_K1: 5000}\n", "ATC_K1"), ("version: 7\n", "version 7")]:
        p = tmp_path / "broken.yaml"
        p.write_text(text)
        out = subprocess.run([PY, "-m", "attctl", "run", "--params", str(p), "--set", "telemetry.enabled=false",
                              "--set", "links.gcs_local_port=0", "--set", "links.offboard_local_port=0",
                              "--set", "links.sim=udpout:127.0.0.1:9", "--duration", "5"],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, (text, out.stderr[-1500:])
        assert str(p) in out.stderr and problem in out.stderr, out.stderr[-1500:]
        check = subprocess.run([PY, "-m", "attctl", "run", "--params", str(p), "--check-config"],
                               cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert check.returncode == 2 and str(p) in check.stderr


def test_records_survive_a_sigkill_to_the_last_complete_entry(harness: Harness, tmp_path: Path) -> None:
    state, tlog = tmp_path / "state.csv", tmp_path / "flight.tlog"
    sitl = harness.sitl("sim.speed=1.0")
    d = harness.daemon(sitl, None, "mode=TRAJECTORY", "safety.auto_arm=true", f"record.state_file={state}",
                       extra=["--tlog", str(tlog)])
    end = time.monotonic() + 20  # the records are flushed every second: wait for a few flushes
    while time.monotonic() < end and (not state.exists() or state.stat().st_size < 200_000):
        time.sleep(0.05)
    d.kill()
    lines = state.read_bytes().split(b"\n")
    complete = lines[:-1]  # the last piece may be cut mid-row
    assert complete[0].decode().startswith("t,mode,armed,")
    ncols = complete[0].count(b",") + 1
    assert len(complete) > 500 and all(row.count(b",") + 1 == ncols for row in complete[1:])
    ts = [float(row.split(b",")[0]) for row in complete[1:]]
    assert all(b > a for a, b in zip(ts, ts[1:], strict=False))
    mlog = mavutil.mavlink_connection(str(tlog))
    n, types = 0, set()
    while True:
        m = mlog.recv_match()
        if m is None:
            break
        n += 1
        types.add(m.get_type())
    assert n > 500 and {"HEARTBEAT", "HIL_ACTUATOR_CONTROLS", "ATTITUDE"} <= types, (n, types)
    assert os.path.getsize(tlog) > 0
