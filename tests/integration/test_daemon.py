"""The daemon against the real SITL over loopback UDP, driven by a pymavlink ground station.

Real subprocesses (`python -m sitl`, `python -m attctl run`), real sockets, bounded waits.
"""

from __future__ import annotations

import math
import re
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from testkit import PY, ROOT, Harness, final_stats, latest, main_mode, read_state, recv, wait_sim_time

from attctl.config.sections import AttctlConfig
from attctl.core.metrics import metrics_from_arrays
from sitl.experiments import simulate_paper

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
ARMED = 128


def _z1_u(cols: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.array(cols["t"])
    z1 = np.stack([cols["z1_roll"], cols["z1_pitch"], cols["z1_yaw"]], axis=1)
    u = np.stack([cols["torque_cmd_roll"], cols["torque_cmd_pitch"], cols["torque_cmd_yaw"]], axis=1)
    return t, z1, u


@pytest.mark.parametrize("law", ["nftbsc", "cbsc"])
def test_lockstep_trajectory_matches_offline(tmp_path: Path, harness: Harness, law: str) -> None:
    """Daemon + SITL in lockstep flying TRAJECTORY track as the offline run does."""
    duration = 5.0
    state = tmp_path / "state.csv"
    sitl = harness.sitl("sim.speed=max", f"sim.duration={duration}", "initial.preset=paper")
    d = harness.daemon(sitl, None, "mode=TRAJECTORY", "safety.auto_arm=true",
                       f"controller.law={law}", f"record.state_file={state}")
    try:
        assert sitl.wait(60) == 0, sitl.text()[-1000:]
        assert wait_sim_time(state, duration - 1.5e-3, 10)  # the daemon ticked the last state
        assert d.stop() == 0, d.text()
        stats = final_stats(d.text())
        assert stats["ticks"] >= duration * 1000
        cols = read_state(state)
        t, z1, u = _z1_u(cols)
        n = int(duration * 1000)
        assert len(t) >= n
        t, z1, u = t[:n], z1[:n], u[:n]
        assert np.allclose(np.diff(t), 1e-3, atol=1e-6)
        assert all(v == 1.0 for v in cols["armed"][:n])
        assert max(cols["saturated"][:n]) == 0.0
        cfg = AttctlConfig()
        off = simulate_paper(law, cfg.controller.law_params(), cfg.airframe.model(), 1e-3, duration)
        live = metrics_from_arrays(t, z1, u, 1e-3, duration).result()
        ref = off.metrics.result()
        # after the transient the tracking error equals the offline one within a few percent
        np.testing.assert_allclose(live["final_error"], ref["final_error"], rtol=0.05)
        np.testing.assert_allclose(live["iae"], ref["iae"], rtol=0.02)
        assert np.max(np.abs(z1 - off.z1)) < 5e-3
    finally:
        d.close()
        sitl.close()


def _stream_setpoint(m, q, seconds: float, thrust: float = 0.5, type_mask: int = 0,
                     collect: list | None = None) -> None:
    """SET_ATTITUDE_TARGET at 50 Hz for `seconds`, reading what comes meanwhile (into `collect` when given): the
    daemon's ~350 messages/s would otherwise overflow the socket's buffer and drop the newest."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m.mav.set_attitude_target_send(0, 1, 1, type_mask, q, 0.0, 0.0, 0.0, thrust)
        time.sleep(0.02)
        for x in iter(lambda: m.recv_match(blocking=False), None):
            if collect is not None:
                collect.append(x)


def _q_roll(phi: float) -> list[float]:
    return [math.cos(phi / 2), math.sin(phi / 2), 0.0, 0.0]


def test_gcs_session(tmp_path: Path, harness: Harness) -> None:
    """Heartbeat, parameters, arming, OFFBOARD step, setpoint loss → HOLD → recovery, commands."""
    state = tmp_path / "state.csv"
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=HOLD", f"record.state_file={state}")
    try:
        hb = recv(m, "HEARTBEAT", 10, lambda h: h.system_status == 3)  # STANDBY: vehicle state flowing
        assert hb is not None and hb.type == 2 and hb.autopilot == 12  # MAV_AUTOPILOT_PX4 (mavlink.autopilot)
        assert main_mode(hb) == (4, 3)
        assert not hb.base_mode & ARMED
        # parameter protocol
        m.mav.param_request_list_send(1, 1)
        params: dict[str, float] = {}
        while True:
            p = recv(m, "PARAM_VALUE", 3)
            assert p is not None, f"only {len(params)} params"
            if p.param_id == "_HASH_CHECK":  # PX4's cache check first (index -1, uint32): not a parameter
                assert p.param_index == 65535 and not params
                continue
            params[p.param_id] = p.param_value
            assert p.param_type == 9
            if len(params) == p.param_count:
                break
        for name in ("ATC_LAW", "ATC_K1", "ATC_K2", "ATC_SMOOTH_L", "ATC_EXP_NUM", "ATC_EXP_DEN",
                     "ATC_SP_TIMEOUT", "ATC_REF_BW", "ATC_MAX_TILT"):
            assert name in params
        assert params["ATC_LAW"] == 2.0 and params["ATC_K1"] == 2.0
        m.mav.param_set_send(1, 1, b"ATC_K1", 3.0, 9)
        p = recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1")
        assert p is not None and p.param_value == 3.0
        m.mav.param_set_send(1, 1, b"ATC_K1", -1.0, 9)
        p = recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1")
        assert p is not None and p.param_value == 3.0  # refused: unchanged
        m.mav.param_set_send(1, 1, b"ATC_EXP_NUM", 2.0, 9)
        p = recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_EXP_NUM")
        assert p is not None and p.param_value == 1.0  # 2/7 is not a ratio of odd integers
        m.mav.param_request_read_send(1, 1, b"ATC_K1", -1)
        p = recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1")
        assert p is not None and p.param_value == 3.0
        m.mav.param_set_send(1, 1, b"ATC_K1", 2.0, 9)
        assert recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1" and x.param_value == 2.0)

        # arming
        m.mav.command_long_send(1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = recv(m, "COMMAND_ACK", 3, lambda a: a.command == MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack is not None and ack.result == 0
        assert ack.target_system == 255 and ack.target_component == 190
        assert recv(m, "HEARTBEAT", 3, lambda h: h.base_mode & ARMED and h.system_status == 4)

        # OFFBOARD is refused without a setpoint stream, accepted with one
        m.mav.command_long_send(1, 1, MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        ack = recv(m, "COMMAND_ACK", 3, lambda a: a.command == MAV_CMD_DO_SET_MODE)
        assert ack is not None and ack.result != 0
        q = _q_roll(0.3)
        _stream_setpoint(m, q, 0.3)
        m.mav.command_long_send(1, 1, MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        ack = recv(m, "COMMAND_ACK", 3, lambda a: a.command == MAV_CMD_DO_SET_MODE)
        assert ack is not None and ack.result == 0
        _stream_setpoint(m, q, 2.5)
        while m.recv_match(blocking=False) is not None:  # forget the stream so far
            pass
        msgs: list = []
        _stream_setpoint(m, q, 1.2, collect=msgs)
        msgs += [x for x in iter(lambda: m.recv_match(blocking=False), None)]
        att = [x for x in msgs if x.get_type() == "ATTITUDE"][-1]
        assert abs(att.roll - 0.3) < 0.02, att
        hbs = [x for x in msgs if x.get_type() == "HEARTBEAT"]
        assert hbs and all(main_mode(h) == (6, 0) for h in hbs)

        # setpoint loss → HOLD (level) within one tick of the timeout; OFFBOARD requested again → recovery
        time.sleep(1.5)
        assert recv(m, "HEARTBEAT", 3, lambda h: main_mode(h) == (4, 3)) is not None
        att = latest(m, "ATTITUDE")
        assert att is not None and abs(att.roll) < 0.1, att
        txt = d.text()
        mt = re.search(r"setpoint loss detected at t=([\d.]+) s \(last setpoint t=([\d.]+) s, timeout ([\d.]+)", txt)
        assert mt, txt[-2000:]
        t_det, t_last, timeout = map(float, mt.groups())
        assert timeout < t_det - t_last <= timeout + 1e-3 + 1e-9
        _stream_setpoint(m, _q_roll(-0.2), 0.3)
        m.mav.command_long_send(1, 1, MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        assert recv(m, "COMMAND_ACK", 3, lambda a: a.command == MAV_CMD_DO_SET_MODE and a.result == 0)
        _stream_setpoint(m, _q_roll(-0.2), 1.7)
        while m.recv_match(blocking=False) is not None:
            pass
        msgs = []
        _stream_setpoint(m, _q_roll(-0.2), 1.2, collect=msgs)
        msgs += [x for x in iter(lambda: m.recv_match(blocking=False), None)]
        assert any(main_mode(h) == (6, 0) for h in msgs if h.get_type() == "HEARTBEAT")
        att = [x for x in msgs if x.get_type() == "ATTITUDE"][-1]
        assert abs(att.roll + 0.2) < 0.03, att

        # back to HOLD by command
        m.mav.command_long_send(1, 1, MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0)
        assert recv(m, "COMMAND_ACK", 3, lambda a: a.command == MAV_CMD_DO_SET_MODE and a.result == 0)
        assert recv(m, "HEARTBEAT", 3, lambda h: main_mode(h) == (4, 3)) is not None

        # streams and commands
        m.mav.command_long_send(1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, -1, 0, 0, 0, 0, 0)
        assert recv(m, "COMMAND_ACK", 3, lambda a: a.command == MAV_CMD_SET_MESSAGE_INTERVAL and a.result == 0)
        time.sleep(0.2)
        assert recv(m, "ATTITUDE", 1.0) is None  # ATTITUDE stream disabled
        m.mav.command_long_send(1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 100000, 0, 0, 0, 0, 0)
        assert recv(m, "COMMAND_ACK", 3, lambda a: a.command == MAV_CMD_SET_MESSAGE_INTERVAL and a.result == 0)
        assert recv(m, "ATTITUDE", 1.0) is not None
        m.mav.command_long_send(1, 1, MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        assert recv(m, "AUTOPILOT_VERSION", 3) is not None
        m.mav.command_long_send(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = recv(m, "COMMAND_ACK", 3, lambda a: a.command == 31337)
        assert ack is not None and ack.result == 3  # MAV_RESULT_UNSUPPORTED
        m.mav.file_transfer_protocol_send(0, 1, 1, bytes([5, 0, 0, 3] + [0] * 247))  # ListDirectory of the root
        ftp = recv(m, "FILE_TRANSFER_PROTOCOL", 3)
        assert ftp is not None and ftp.payload[3] == 128  # ACK: the read-only metadata files (attctl.gcs.ftp)
        assert bytes(ftp.payload[12:12 + ftp.payload[4]]).split(b"\t")[0] == b"Fgeneral.json"
        rm = bytes([7, 0, 0, 8, 13] + [0] * 7) + b"/general.json".ljust(239, b"\0")  # RemoveFile /general.json
        m.mav.file_transfer_protocol_send(0, 1, 1, rm)
        ftp = recv(m, "FILE_TRANSFER_PROTOCOL", 3)
        assert ftp is not None and ftp.payload[3] == 129 and ftp.payload[12] == 9  # RemoveFile: NAK FileProtected
        for mtype in ("SYS_STATUS", "SERVO_OUTPUT_RAW", "ATTITUDE_TARGET", "ACTUATOR_OUTPUT_STATUS"):
            assert recv(m, mtype, 3) is not None, mtype
        dv = recv(m, "DEBUG_VECT", 3, lambda v: v.name == "TORQUE")
        assert dv is not None and all(math.isfinite(x) for x in (dv.x, dv.y, dv.z))
        servo = recv(m, "SERVO_OUTPUT_RAW", 3)
        assert all(1000 <= s <= 2000 for s in (servo.servo1_raw, servo.servo2_raw, servo.servo3_raw,
                                                servo.servo4_raw))
        # disarm
        m.mav.command_long_send(1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = recv(m, "COMMAND_ACK", 3, lambda a: a.command == MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack is not None and ack.result == 0
        assert recv(m, "HEARTBEAT", 3, lambda h: not h.base_mode & ARMED) is not None
        assert d.stop() == 0
        cols = read_state(state)
        for k in ("w1", "w2", "w3", "w4"):
            assert all(0.0 <= w <= 400.0 for w in cols[k])
        stats = final_stats(d.text())
        assert stats["counters"]["param_refused"] == 2
    finally:
        m.close()
        d.close()
        sitl.close()


def test_gain_change_changes_response(tmp_path: Path, harness: Harness) -> None:
    """ATC_K1/ATC_K2 set over MAVLink take effect without a restart: under a constant disturbance
    torque δ the CBSC equilibrium error is z1 = δ/J / (1 + k1 k2), so k = 2 → 0.5 quadruples it."""
    state = tmp_path / "state.csv"
    sitl = harness.sitl("sim.speed=max", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]",
                        "faults.torque.kind=constant", "faults.torque.magnitude=[0.001,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=HOLD", "safety.auto_arm=true", "controller.law=cbsc",
                       f"record.state_file={state}")
    try:
        assert m.wait_heartbeat(timeout=10)
        assert wait_sim_time(state, 3.0)
        while m.recv_match(blocking=False) is not None:  # a GCS reads its socket; so do we
            pass
        m.mav.param_set_send(1, 1, b"ATC_K1", 0.5, 9)
        m.mav.param_set_send(1, 1, b"ATC_K2", 0.5, 9)
        assert recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K2" and x.param_value == 0.5)
        mt = re.search(r"parameter ATC_K2 set at t=([\d.]+) s", d.text())
        assert mt, d.text()[-1500:]
        assert wait_sim_time(state, float(mt.group(1)) + 8.0)
        assert d.stop() == 0
        cols = read_state(state)
        t, z1, _ = _z1_u(cols)
        t_change = float(mt.group(1))
        assert t_change >= 3.0
        delta = 0.001 / 3.83e-3
        before = z1[(t > t_change - 0.5) & (t < t_change), 0]
        after = z1[t > t.max() - 0.5, 0]
        np.testing.assert_allclose(before, delta / 5.0, rtol=0.05)
        np.testing.assert_allclose(after, delta / 1.25, rtol=0.05)
    finally:
        m.close()
        d.close()
        sitl.close()


def test_sitl_restart_state_loss_failsafe(tmp_path: Path, harness: Harness) -> None:
    """Killing the SITL → CRITICAL, rotors idle; restarting it → recovery without a daemon restart."""
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=HOLD", "safety.auto_arm=true")
    sitl2 = None
    try:
        assert recv(m, "HEARTBEAT", 10, lambda h: h.system_status == 4) is not None  # ACTIVE
        sitl.kill()
        hb = recv(m, "HEARTBEAT", 5, lambda h: h.system_status == 5)  # CRITICAL
        assert hb is not None
        assert recv(m, "STATUSTEXT", 3, lambda s: "FAILSAFE" in s.text) is not None or "FAILSAFE" in d.text()
        # the same port again: the daemon sends there (the one port a test reuses, freed by the kill)
        sitl2 = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]",
                             name="sitl2", port=sitl.ready["port"])
        hb = recv(m, "HEARTBEAT", 10, lambda h: h.system_status == 4)
        assert hb is not None, d.text()[-2000:]
        assert "Failsafe cleared" in d.text()
        assert d.alive()
        assert d.stop() == 0
    finally:
        m.close()
        d.close()
        sitl.close()
        if sitl2:
            sitl2.close()


def test_bad_input_refused_loop_unaffected(tmp_path: Path, harness: Harness) -> None:
    """Malformed datagrams, NaN/Inf, non-unit quaternions, unknown params, out-of-range values."""
    state = tmp_path / "state.csv"
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=HOLD", "safety.auto_arm=true",
                       f"record.state_file={state}")
    try:
        assert recv(m, "HEARTBEAT", 10, lambda h: h.system_status == 4) is not None
        daemon_addr = next(iter(m.clients))  # where the daemon's GCS link sends from
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rng = np.random.default_rng(1)
        for _ in range(300):
            raw.sendto(rng.bytes(int(rng.integers(1, 300))), daemon_addr)
        raw.sendto(b"\xfd\x09\x00\x00\x00\xff\xbe\x00\x00", daemon_addr)  # truncated header
        nan = float("nan")
        for q in ([nan, 0, 0, 0], [0, 0, 0, 0], [2.0, 0, 0, 0], [float("inf"), 0, 0, 0]):
            m.mav.set_attitude_target_send(0, 1, 1, 0, q, 0, 0, 0, 0.5)
        m.mav.set_attitude_target_send(0, 1, 1, 0, [1, 0, 0, 0], nan, 0, 0, 0.5)
        m.mav.set_attitude_target_send(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 7.0)  # thrust out of range
        m.mav.set_attitude_target_send(0, 1, 1, 0, _q_roll(3.0), 0, 0, 0, 0.5)  # beyond max tilt
        m.mav.set_attitude_target_send(0, 9, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5)  # another vehicle
        m.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, 9)
        m.mav.param_set_send(1, 1, b"ATC_K2", float("inf"), 9)
        m.mav.param_set_send(1, 1, b"ATC_LAW", 7.0, 9)
        m.mav.param_set_send(1, 1, b"ATC_LAW", 1.5, 9)
        m.mav.command_long_send(1, 1, MAV_CMD_DO_SET_MODE, 0, 1, nan, 0, 0, 0, 0, 0)
        m.mav.command_long_send(1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, nan, 0, 0, 0, 0, 0, 0)
        time.sleep(1.0)
        assert recv(m, "HEARTBEAT", 3, lambda h: h.system_status == 4 and h.base_mode & ARMED) is not None
        m.mav.param_request_read_send(1, 1, b"ATC_LAW", -1)
        p = recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_LAW")
        assert p is not None and p.param_value == 2.0
        assert d.stop() == 0
        stats = final_stats(d.text())
        c = stats["counters"]
        assert c.get("setpoint_rejected", 0) >= 6, c
        assert c.get("setpoint_tilt_clamped", 0) >= 1, c  # beyond ATC_MAX_TILT: clamped, not refused
        assert c.get("wrong_target", 0) >= 1, c
        assert c.get("param_refused", 0) >= 4, c
        assert c.get("gcs_malformed", 0) >= 250, c
        assert c.get("gcs_handler_errors", 0) == 0, c
        assert stats["ticks"] > 500
        cols = read_state(state)
        for k in ("w1", "w2", "w3", "w4", "torque_applied_roll", "torque_applied_pitch", "torque_applied_yaw"):
            assert all(math.isfinite(v) for v in cols[k])
        assert max(abs(v) for v in cols["roll"][-100:]) < 0.05  # kept level (HOLD) throughout
        raw.close()
        assert sitl.stop() == 0
        sitl_text = sitl.text()
        assert "nonfinite_controls=0" in sitl_text and "out_of_range_controls=0" in sitl_text, sitl_text[-800:]
    finally:
        m.close()
        d.close()
        sitl.close()


def test_signing(tmp_path: Path, harness: Harness) -> None:
    """With a key, unsigned/wrongly-signed writes are refused; correctly signed ones accepted; telemetry flows."""
    key = bytes(range(32))
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(key)
    key_file.chmod(0o600)  # a signing key must be private (exit 2 otherwise)
    sitl = harness.sitl("sim.speed=1.0")
    m = harness.gcs()
    d = harness.daemon(sitl, m, f"signing.key_file={key_file}")
    try:
        assert m.wait_heartbeat(timeout=10)
        m.mav.param_set_send(1, 1, b"ATC_K1", 5.0, 9)  # unsigned
        time.sleep(0.3)
        m.setup_signing(bytes(32), sign_outgoing=True)  # wrong key
        m.mav.param_set_send(1, 1, b"ATC_K1", 6.0, 9)
        time.sleep(0.3)
        m.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)
        m.mav.param_request_read_send(1, 1, b"ATC_K1", -1)
        p = recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1")
        assert p is not None and p.param_value == 2.0
        m.mav.param_set_send(1, 1, b"ATC_K1", 4.0, 9)
        p = recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1" and x.param_value == 4.0)
        assert p is not None
        assert recv(m, "ATTITUDE", 2) is not None
        assert d.stop() == 0
        c = final_stats(d.text())["counters"]
        assert c.get("unsigned_refused", 0) >= 1 and c.get("bad_signature_refused", 0) >= 1, c
    finally:
        m.close()
        d.close()
        sitl.close()


@pytest.mark.parametrize("spin_us", [0, 300])
def test_realtime_mode(tmp_path: Path, harness: Harness, spin_us: int) -> None:
    """Real-time loop at 250 Hz against the real-time SITL: ticks at the rate, loop statistics reported."""
    sitl = harness.sitl("sim.mode=realtime", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    d = harness.daemon(sitl, None, "controller.lockstep=false", "controller.rate_hz=250",
                       f"controller.spin_us={spin_us}", "mode=HOLD", "safety.auto_arm=true", extra=["--duration", "3"])
    try:
        assert d.wait(20) == 0, d.text()
        stats = final_stats(d.text())
        assert 600 <= stats["ticks"] + stats["overruns"] <= 800, stats
        assert stats["lateness_us"]["p50"] >= 0
        assert "FAILSAFE" not in d.text().split("Armed", 1)[-1], d.text()
    finally:
        d.close()
        sitl.close()


def test_step_mismatch_detected(tmp_path: Path, harness: Harness) -> None:
    """A SITL stepping 2 ms against a 1 kHz controller is reported and not flown."""
    sitl = harness.sitl("sim.speed=max", "sim.dt=0.002")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=TRAJECTORY", "safety.auto_arm=true")
    try:
        assert recv(m, "HEARTBEAT", 10, lambda h: h.system_status == 5) is not None
        assert d.wait_for("Sim step 2000 us != control period 1000 us", 5), d.text()
    finally:
        m.close()
        d.close()
        sitl.close()


def test_tlog_readable_by_mavlogdump(tmp_path: Path, harness: Harness) -> None:
    tlog = tmp_path / "flight.tlog"
    sitl = harness.sitl("sim.speed=max", "sim.duration=1")
    d = harness.daemon(sitl, None, "mode=TRAJECTORY", "safety.auto_arm=true",
                       extra=["--tlog", str(tlog)])
    try:
        sitl.wait(30)
        assert d.stop() == 0
        out = subprocess.run([str(Path(PY).parent / "mavlogdump.py"), "--types",
                              "HIL_ACTUATOR_CONTROLS,ATTITUDE,HEARTBEAT", str(tlog)],
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert out.returncode == 0, out.stderr
        assert out.stdout.count("HIL_ACTUATOR_CONTROLS") >= 1000
        assert out.stdout.count("ATTITUDE") >= 1000
    finally:
        d.close()
        sitl.close()


def test_startup_errors_exit_2(tmp_path: Path) -> None:
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    port = busy.getsockname()[1]
    try:
        out = subprocess.run([PY, "-m", "attctl", "run", "--set", f"links.gcs_local_port={port}",
                              "--set", "telemetry.enabled=false", "--duration", "2"],
                             capture_output=True, text=True, timeout=30, cwd=ROOT)
        assert out.returncode == 2
        assert f"UDP port {port} is already in use" in out.stderr
    finally:
        busy.close()
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller:\n  k1: [oops\n")
    out = subprocess.run([PY, "-m", "attctl", "run", "-c", str(bad)], capture_output=True, text=True,
                         timeout=30, cwd=ROOT)
    assert out.returncode == 2 and "not valid YAML" in out.stderr
    out = subprocess.run([PY, "-m", "attctl", "run", "--set", "controller.gain=3"], capture_output=True,
                         text=True, timeout=30, cwd=ROOT)
    assert out.returncode == 2 and "controller.gain" in out.stderr
    out = subprocess.run([PY, "-m", "attctl", "run", "--set", "links.sim=tcp:1.2.3.4:70000"], capture_output=True,
                         text=True, timeout=30, cwd=ROOT)
    assert out.returncode == 2 and "links" in out.stderr


def test_open_freezes_the_start_up_heap_and_shutdown_thaws_it(tmp_path: Path) -> None:
    """Once open, the daemon's start-up objects are out of the cyclic collector's sight (gc.freeze: a
    collection in flight scans only what the loop allocated); shutdown gives them back (in-process users)."""
    import gc

    from attctl import procs
    from attctl.config.schema import load_config
    from attctl.daemon.service import Daemon

    with procs.udp_socket() as sim, procs.udp_socket() as gcs, procs.udp_socket() as off:
        links = [f"links.{n}=udpout:127.0.0.1:{procs.port_of(s)}" for n, s in
                 (("sim", sim), ("gcs", gcs), ("offboard", off))]
        d = Daemon(load_config(AttctlConfig, None, [*links, "links.gcs_local_port=0", "links.offboard_local_port=0",
                                                    "telemetry.enabled=false", "params.store=false"]))
        assert gc.get_freeze_count() == 0
        try:
            d.open()
            assert gc.get_freeze_count() > 1000
        finally:
            d.shutdown()
        assert gc.get_freeze_count() == 0
