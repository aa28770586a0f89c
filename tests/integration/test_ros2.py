"""`attctl ros2` against real peers: the SITL and the daemon (lockstep, 1x), the bridge node as its own
process, and a separate real rclpy process (tests/ros2_peer.py) that subscribes to every topic, flies OFFBOARD
through the setpoint topics and the arm / mode services, changes a gain through a ROS parameter, and follows
`/clock` with use_sim_time.

Zenoh on loopback with explicit endpoints and multicast scouting off: the bridge listens on an OS-chosen
port (its ready line says which) and the daemon connects to it, so a restarted daemon finds it again.
MAVLink: the bridge binds an OS-chosen UDP port and the daemon's offboard link is pointed at it.
DDS: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID this run holds a lock on (so that parallel
runs on the host never share a domain). Every wait is bounded; the harness stops every child.

Skips, with the reason printed, only where rclpy cannot be installed here (the ros2 extra).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from ros2_peer import STEP_ROLL
from testkit import ROOT, Harness, read_state, wait_until

from attctl import procs
from attctl.ros2 import frames
from attctl.ros2.domain import DomainLock

PEER = ROOT / "tests" / "ros2_peer.py"
READY = re.compile(r"attctl ros2: ready (\{.*\})")


def _rclpy_reason() -> str:
    """Why rclpy cannot run here ("" when it can), asked of a child process (the wheels need their
    LD_LIBRARY_PATH set before a process starts)."""
    code = "from attctl.ros2.cli import rclpy_missing as m; r = m(); import rclpy; print('OK' if not r else r)"
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return "importing rclpy took over 120 s"
    return "" if out.stdout.strip().endswith("OK") else (out.stdout + out.stderr).strip()[-500:]


REASON = _rclpy_reason()
if REASON:
    print(f"\ntests/integration/test_ros2.py skipped: rclpy is not usable: {REASON}", file=sys.stderr)
pytestmark = [pytest.mark.slow, pytest.mark.skipif(bool(REASON), reason=f"rclpy not usable: {REASON}")]


@pytest.fixture(scope="module")
def ros_env() -> Iterator[dict[str, str]]:
    """A ROS_DOMAIN_ID held (flock) by this run only, and discovery on this host only."""
    lock = DomainLock()
    lock.acquire()
    try:
        yield lock.env()
    finally:
        lock.release()


def start_bridge(h: Harness, env: dict[str, str]) -> tuple[procs.Child, dict]:
    argv = procs.python_argv("attctl", "ros2", "--mavlink", "udpin:127.0.0.1:0", "--listen", "tcp/127.0.0.1:0")
    child = h.group.start("ros2", argv, cwd=ROOT, env=env)
    m = child.wait_for(READY, timeout=90.0)
    assert m is not None, "no ready line from attctl ros2:\n" + child.tail(30)
    return child, json.loads(m.group(1))


def start_vehicle(h: Harness, ready: dict, state: Path, name: str, gcs: object = None
                  ) -> tuple[procs.Child, procs.Child]:
    sitl = h.sitl("sim.speed=1.0", name=f"sitl-{name}")
    daemon = h.daemon(sitl, gcs, "mode=HOLD", "params.store=false", "record.flight_logs=false",
                      f"record.state_file={state}", "telemetry.enabled=true", "telemetry.listen=[]",
                      f"telemetry.connect=[{ready['zenoh_listen'][0]}]", "telemetry.state_hz=100",
                      f"links.offboard=udpout:127.0.0.1:{ready['mavlink_port']}", name=f"daemon-{name}")
    return sitl, daemon


def run_peer(tmp: Path, env: dict[str, str], phase: str, *extra: str) -> dict:
    out = tmp / f"peer-{phase}.json"
    proc = subprocess.run([sys.executable, str(PEER), str(out), "--phase", phase, "--timeout", "60", *extra],
                          env={**os.environ, **env}, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert out.exists(), f"peer wrote nothing (exit {proc.returncode}):\n{proc.stderr[-3000:]}"
    doc = json.loads(out.read_text())
    assert proc.returncode == 0 and "failed" not in doc, (doc.get("failed"), doc.get("steps"), proc.stderr[-2000:])
    return doc


def _xyzw(q: list[float]) -> frames.Quat:
    x, y, z, w = q
    return (w, x, y, z)


class Record:
    """The daemon's state record, its rows found by vehicle time exactly (a stamp that is no tick fails)."""

    def __init__(self, path: Path) -> None:
        self.cols = read_state(path)
        self.index = {round(t * 1e9): i for i, t in enumerate(self.cols["t"])}

    def row(self, t_ns: int) -> int:
        assert t_ns in self.index, f"stamp {t_ns} ns is no tick of the daemon's state record"
        return self.index[t_ns]

    def at(self, t_ns: int, *names: str) -> list[float]:
        i = self.row(t_ns)
        return [self.cols[n][i] for n in names]


def close(a: tuple | list, b: tuple | list, tol: float) -> bool:
    return all(math.isclose(x, y, rel_tol=1e-6, abs_tol=tol) for x, y in zip(a, b, strict=True))


def check_against_record(seen: dict, rec: Record) -> int:
    """Every message seen equals the daemon's state-record row of its stamp, frames converted back (ENU/FLU →
    NED/FRD with attctl.ros2.frames, mavros' conversions); returns how many messages were checked."""
    n = 0
    for t_ns, frame, q, w in seen["imu"]:
        assert frame == "base_link"
        phi, theta, psi = frames.enu_flu_to_euler_ned_frd(_xyzw(q))
        roll, pitch, yaw = rec.at(t_ns, "roll", "pitch", "yaw")
        assert close((phi, theta), (roll, pitch), 1e-5) and abs(math.remainder(psi - yaw, 2 * math.pi)) < 1e-5
        assert close(frames.flu_to_frd(tuple(w)), rec.at(t_ns, "p", "q", "r"), 1e-6)
        n += 1
    for key, cols in (("torque_commanded", ("torque_cmd_roll", "torque_cmd_pitch", "torque_cmd_yaw")),
                      ("torque_applied", ("torque_applied_roll", "torque_applied_pitch", "torque_applied_yaw"))):
        for t_ns, frame, v in seen[key]:
            assert frame == "base_link"
            assert close(frames.flu_to_frd(tuple(v)), rec.at(t_ns, *cols), 1e-9), (key, t_ns)
            n += 1
    for t_ns, names, vel in seen["rotor_speeds"]:
        assert names == ["rotor_1", "rotor_2", "rotor_3", "rotor_4"]
        assert close(vel, rec.at(t_ns, "w1", "w2", "w3", "w4"), 1e-6)
        n += 1
    for t_ns, frame, q in seen["attitude_target"]:
        assert frame == "map"
        phi, theta, psi = frames.enu_flu_to_euler_ned_frd(_xyzw(q))
        ref = rec.at(t_ns, "ref_roll", "ref_pitch", "ref_yaw")
        assert close((phi, theta), ref[:2], 1e-5) and abs(math.remainder(psi - ref[2], 2 * math.pi)) < 1e-5
        n += 1
    return n


def gcs_param(m: object, name: str) -> float | None:
    """The vehicle's value of `name`, asked over MAVLink by a ground station (PARAM_REQUEST_READ)."""
    from testkit import recv

    while m.recv_match(blocking=False) is not None:  # what was queued before (e.g. earlier PARAM_VALUEs)
        pass
    for _ in range(5):
        m.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID: admitted as a ground station
        m.mav.param_request_read_send(1, 1, name.encode(), -1)
        pv = recv(m, "PARAM_VALUE", timeout=2.0, cond=lambda p: p.param_id.rstrip("\x00") == name)
        if pv is not None:
            return float(pv.param_value)
    return None


def test_ros2_bridge_with_a_real_rclpy_peer(harness: Harness, ros_env: dict[str, str], tmp_path: Path) -> None:
    bridge, ready = start_bridge(harness, ros_env)
    state = tmp_path / "state.csv"
    gcs = harness.gcs()
    sitl, daemon = start_vehicle(harness, ready, state, "1", gcs)

    doc = run_peer(tmp_path, ros_env, "fly")
    seen = doc["seen"]
    rec = Record(state)
    assert check_against_record(seen, rec) >= 500
    # the messages covered the flight: armed OFFBOARD ticks with the roll step among their stamps
    flying = [t for t, *_ in seen["imu"] if rec.at(t, "armed")[0] == 1.0 and rec.cols["mode"][rec.row(t)] == "OFFBOARD"]
    assert flying, "no imu message of an armed OFFBOARD tick"

    # the daemon flew the step it was sent: in OFFBOARD, armed, its (filtered) reference went to the setpoint's
    # roll with pitch 0 (ENU/FLU → NED/FRD), and the vehicle followed it
    cols = rec.cols
    offboard = [i for i, m in enumerate(cols["mode"]) if m == "OFFBOARD" and cols["armed"][i] == 1.0]
    assert offboard, "the daemon never flew OFFBOARD armed"
    assert max(cols["ref_roll"][i] for i in offboard) == pytest.approx(STEP_ROLL, abs=0.02)
    assert max(abs(cols["ref_pitch"][i]) for i in offboard) < 1e-3
    assert any(abs(cols["roll"][i] - STEP_ROLL) < 0.02 for i in offboard)
    # the peer has stopped streaming: the daemon's setpoint-loss rule takes it to HOLD (as PX4's COM_OF_LOSS_T)
    assert wait_until(lambda: read_state(state)["mode"][-1] == "HOLD", 60.0), read_state(state)["mode"][-1]

    # /clock: every value is a tick of the vehicle's (sim) time, in order, advancing; a use_sim_time node follows
    clocks = [c for c, _ in seen["clock"]]
    assert len(clocks) >= 50 and clocks == sorted(clocks) and clocks[-1] - clocks[0] >= 1_000_000_000
    for c in clocks:
        rec.row(c)
    now_ns, last_clock = doc["sim_now_ns"]  # the peer's ROS clock (use_sim_time) and the last /clock it had seen
    rec.row(now_ns)
    assert abs(now_ns - last_clock) < 1_000_000_000

    # the gain: set through the ROS parameter, the vehicle has it (asked over MAVLink by a ground station) and
    # the parameter reads it back; an out-of-range value is refused and changes nothing
    p = doc["params"]
    assert p["set"][0] is True and math.isclose(p["after"], p["new"], rel_tol=1e-6), p
    assert p["bad"][0] is False and "refused" in p["bad"][1] and math.isclose(p["after_bad"], p["new"], rel_tol=1e-6)
    vehicle_k1 = gcs_param(gcs, "ATC_K1")
    assert vehicle_k1 is not None and math.isclose(vehicle_k1, p["new"], rel_tol=1e-6), (vehicle_k1, p)

    # flew OFFBOARD: both services accepted, the status topic said so, the roll step was reached
    assert doc["offboard"][0] and doc["arm"][0], (doc["offboard"], doc["arm"])
    assert doc["status_last"]["mode"] == "OFFBOARD" and doc["status_last"]["armed"] == "true"
    assert "rolled" in doc["steps"]
    text = bridge.text()
    assert "setpoint/attitude refused (not forwarded): quaternion" in text, text[-2000:]

    # the daemon restarts (a new SITL and daemon on new ports): the same bridge serves it again
    daemon.stop()
    sitl.stop()
    gcs2 = harness.gcs()
    start_vehicle(harness, ready, tmp_path / "state2.csv", "2", gcs2)
    k1_now = gcs_param(gcs2, "ATC_K1")  # the new daemon's own value (its defaults: the gain before the change)
    assert k1_now is not None and math.isclose(k1_now, p["before"], rel_tol=1e-6), k1_now
    again = run_peer(tmp_path, ros_env, "again", "--k1", str(k1_now))
    assert again["hold"][0] is True, again["hold"]
    assert math.isclose(again["k1"], k1_now, rel_tol=1e-6)
    assert bridge.alive(), bridge.tail(30)
