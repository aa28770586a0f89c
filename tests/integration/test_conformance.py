"""MAVLink conformance (issue 12): the daemon as a real client sees it, over loopback UDP.

Real `python -m attctl run` (and `python -m sitl` where the vehicle must fly) started through the test
harness (tests/testkit.py), real pymavlink clients; bounded waits on messages, no fixed sleeps for what
can be waited on. Each test names the finding it covers.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from pathlib import Path

import pytest
from testkit import Harness, final_stats, gcs_port, main_mode, read_state, recv, wait_sim_time

from attctl import procs

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import common

from attctl.mavlink import codec as mio

# the test clients' dialect (mavutil's) learns PROTOCOL_VERSION as attctl's does (pymavlink's lacks it)
mavutil.mavlink.mavlink_map.setdefault(300, mio.ProtocolVersionMessage)

KEY = bytes(range(32))
ARM, SET_MODE, SET_INTERVAL, GET_INTERVAL, REQ_MSG = 400, 176, 511, 510, 512
REQ_PROTOCOL_VERSION, REQ_CAPABILITIES = 519, 520
HOLD, OFFBOARD, TRAJECTORY = (4, 3), (6, 0), (4, 4)
ARMED = 128


def _q_roll(phi: float) -> list[float]:
    return [math.cos(phi / 2), math.sin(phi / 2), 0.0, 0.0]


def _ack(m, command: int, timeout: float = 3.0):
    return recv(m, "COMMAND_ACK", timeout, lambda a: a.command == command)


def _ack_and_text(m, command: int, needle: str, timeout: float = 3.0):
    """(COMMAND_ACK of `command`, whether a STATUSTEXT containing `needle` came), in either order."""
    ack, text = None, False
    end = time.monotonic() + timeout
    while time.monotonic() < end and (ack is None or not text):
        msg = m.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=max(0.01, end - time.monotonic()))
        if msg is None:
            continue
        if msg.get_type() == "COMMAND_ACK" and msg.command == command:
            ack = msg
        elif msg.get_type() == "STATUSTEXT" and needle in msg.text:
            text = True
    return ack, text


def _accepted(m, command: int) -> None:
    ack = _ack(m, command, 8.0)
    assert ack is not None and ack.result == 0, ack


def _drain(m) -> None:
    while m.recv_match(blocking=False) is not None:
        pass


def _read_for(m, seconds: float) -> None:
    """Keep reading (and dropping) for `seconds`: ~200 telemetry datagrams a second fill a UDP receive buffer
    in about a second, after which the kernel would drop the very answer a test waits for."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m.recv_match(blocking=True, timeout=0.05)


# ------------------------------------------------------------------ a daemon without a vehicle, shared
@pytest.fixture(scope="module")
def bare(tmp_path_factory):
    """One daemon (no SITL: the GCS protocol only) and a pymavlink ground station on its GCS link, plus a
    second client that talks to the offboard link (the daemon answers whoever talks to it)."""
    h = Harness(tmp_path_factory.mktemp("bare"))
    try:
        m = h.gcs()
        d = h.daemon(procs.port_of(h.udp_socket()), m)
        assert m.wait_heartbeat(timeout=15), d.text()[-1500:]
        off = h.gcs(source_system=254, talk_to=d.ready["offboard_local_port"])
        yield d, m, off
    finally:
        h.close()


def test_protocol_version_answered(bare) -> None:
    """Finding 5: REQUEST_MESSAGE(300) and REQUEST_PROTOCOL_VERSION (also broadcast) → PROTOCOL_VERSION 2."""
    _, m, _ = bare
    _drain(m)
    m.mav.command_long_send(1, 1, REQ_MSG, 0, 300, 0, 0, 0, 0, 0, 0)
    ack = _ack(m, REQ_MSG)
    assert ack is not None and ack.result == 0
    pv = recv(m, "PROTOCOL_VERSION", 3)
    assert pv is not None and (pv.version, pv.min_version, pv.max_version) == (200, 100, 200)
    m.mav.command_long_send(0, 0, REQ_PROTOCOL_VERSION, 0, 1, 0, 0, 0, 0, 0, 0)  # QGC sends it broadcast
    ack = _ack(m, REQ_PROTOCOL_VERSION)
    assert ack is not None and ack.result == 0
    assert recv(m, "PROTOCOL_VERSION", 3) is not None


def test_px4_identity_by_default(bare, harness: Harness) -> None:
    """Finding 6: HEARTBEAT autopilot MAV_AUTOPILOT_PX4 (QGC's PX4 plugin, mavros, MAVProxy name the modes);
    `mavlink.autopilot: generic` keeps the old identity."""
    _, m, _ = bare
    hb = recv(m, "HEARTBEAT", 3)
    assert hb is not None and hb.autopilot == common.MAV_AUTOPILOT_PX4 and hb.type == common.MAV_TYPE_QUADROTOR
    assert mavutil.mode_string_v10(hb) == "LOITER"  # HOLD = PX4 AUTO.LOITER
    m2 = harness.gcs()
    harness.daemon(procs.port_of(harness.udp_socket()), m2, "mavlink.autopilot=generic", name="generic")
    hb2 = recv(m2, "HEARTBEAT", 15)
    assert hb2 is not None and hb2.autopilot == common.MAV_AUTOPILOT_GENERIC


def test_timesync_on_the_clock_of_time_boot_ms(bare) -> None:
    """Finding 7: TIMESYNC tc1 counts from the daemon's start, as time_boot_ms does (not the host's uptime)."""
    _, m, _ = bare
    _drain(m)
    m.mav.timesync_send(0, 424242)
    ts = recv(m, "TIMESYNC", 3, lambda t: t.ts1 == 424242)
    att = recv(m, "ATTITUDE", 3)
    assert ts is not None and att is not None
    assert abs(ts.tc1 / 1e6 - att.time_boot_ms) < 1000.0, (ts.tc1, att.time_boot_ms)


def test_message_interval_as_px4(bare) -> None:
    """Finding 11: HEARTBEAT cannot be changed; rates clamped to ATC_SR_*; the parameter's PARAM_VALUE is
    broadcast; MAV_CMD_GET_MESSAGE_INTERVAL answers MESSAGE_INTERVAL."""
    _, m, _ = bare
    _drain(m)
    for interval in (-1, 1000):  # off, 1 kHz
        m.mav.command_long_send(1, 1, SET_INTERVAL, 0, 0, interval, 0, 0, 0, 0, 0)
        ack = _ack(m, SET_INTERVAL)
        assert ack is not None and ack.result == common.MAV_RESULT_FAILED
    m.mav.command_long_send(1, 1, SET_INTERVAL, 0, 30, 100, 0, 0, 0, 0, 0)  # ATTITUDE at 10 kHz: clamped
    ack = _ack(m, SET_INTERVAL)
    assert ack is not None and ack.result == 0
    pv = recv(m, "PARAM_VALUE", 3, lambda p: p.param_id == "ATC_SR_ATT")
    assert pv is not None and pv.param_value == 1000.0
    m.mav.command_long_send(1, 1, GET_INTERVAL, 0, 30, 0, 0, 0, 0, 0, 0)
    mi = recv(m, "MESSAGE_INTERVAL", 3, lambda x: x.message_id == 30)
    assert mi is not None and mi.interval_us == 1000
    m.mav.command_long_send(1, 1, SET_INTERVAL, 0, 30, -1, 0, 0, 0, 0, 0)
    assert recv(m, "PARAM_VALUE", 3, lambda p: p.param_id == "ATC_SR_ATT" and p.param_value == 0.0)
    m.mav.command_long_send(1, 1, GET_INTERVAL, 0, 30, 0, 0, 0, 0, 0, 0)
    assert recv(m, "MESSAGE_INTERVAL", 3, lambda x: x.message_id == 30 and x.interval_us == -1)
    m.mav.command_long_send(1, 1, GET_INTERVAL, 0, 33, 0, 0, 0, 0, 0, 0)  # not a stream of ours
    assert recv(m, "MESSAGE_INTERVAL", 3, lambda x: x.message_id == 33 and x.interval_us == 0)
    m.mav.command_long_send(1, 1, SET_INTERVAL, 0, 30, 0, 0, 0, 0, 0, 0)  # back to the default
    assert recv(m, "PARAM_VALUE", 3, lambda p: p.param_id == "ATC_SR_ATT" and p.param_value == 50.0)
    hbs = 0
    end = time.monotonic() + 2.5
    while time.monotonic() < end:
        hbs += recv(m, "HEARTBEAT", max(0.05, end - time.monotonic())) is not None
    assert 1 <= hbs <= 4  # still 1 Hz


def test_broadcast_commands_and_force_arm(bare) -> None:
    """Finding 12: a broadcast ARM is ignored (PX4 accepts broadcast only for capability / protocol-version
    requests); force-arm is named in the refusal."""
    d, m, _ = bare
    _drain(m)
    m.mav.command_long_send(0, 0, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert _ack(m, ARM, 1.5) is None
    m.mav.command_long_send(0, 0, REQ_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0)
    av = recv(m, "AUTOPILOT_VERSION", 3)
    assert av is not None and av.capabilities & common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST  # finding 18
    m.mav.command_long_send(1, 1, ARM, 0, 1, 21196, 0, 0, 0, 0, 0)
    ack, said = _ack_and_text(m, ARM, "Force-arm refused: no vehicle state")
    assert ack is not None and ack.result == common.MAV_RESULT_TEMPORARILY_REJECTED and said
    assert d.wait_for("force-arm (param2 21196) does not override this", 5)  # issue 27: the why in the log


def test_refusal_fits_one_statustext(bare) -> None:
    """Finding 15, issue 27: the SET_MODE refusal (once two chunks) now fits one STATUSTEXT (id 0) and names the
    mode in words; chunking stays for a rarer longer text (tests/unit/gcs/test_gcs_messages.py)."""
    d, m, _ = bare
    _drain(m)
    m.mav.set_mode_send(1, 1, 3 << 16)  # PX4 POSCTL
    st = recv(m, "STATUSTEXT", 3, lambda s: "POSCTL" in s.text)
    assert st is not None and st.id == 0 and st.text == "Mode POSCTL unsupported: OFFBOARD/HOLD/TRAJECTORY", st
    m.mav.set_mode_send(1, 1, 99)  # an ArduCopter number we do not fly
    st = recv(m, "STATUSTEXT", 3, lambda s: "ArduCopter 99" in s.text)
    assert st is not None and st.id == 0 and st.text == "Mode ArduCopter 99 unsupported", st
    assert d.wait_for("mode ArduCopter 99 refused (MAV_RESULT_UNSUPPORTED): attctl flies OFFBOARD, HOLD, "
                      "TRAJECTORY only", 5)


def test_mission_upload_and_clear_answered_unsupported(bare) -> None:
    """Finding 16: MISSION_COUNT and MISSION_CLEAR_ALL → MISSION_ACK MAV_MISSION_UNSUPPORTED with the type."""
    _, m, _ = bare
    _drain(m)
    m.mav.mission_count_send(1, 1, 3, 0)
    ack = recv(m, "MISSION_ACK", 3)
    assert ack is not None and ack.type == common.MAV_MISSION_UNSUPPORTED and ack.mission_type == 0
    assert ack.target_system == 255
    m.mav.mission_clear_all_send(1, 1, 1)  # the geofence
    ack = recv(m, "MISSION_ACK", 3)
    assert ack is not None and ack.type == common.MAV_MISSION_UNSUPPORTED and ack.mission_type == 1


def test_ftp_targets_none_and_responses(bare) -> None:
    """Finding 17: FTP for another system ignored; opcode 0 ACKed; an incoming ACK/NAK not answered."""
    _, m, _ = bare
    _drain(m)
    m.mav.file_transfer_protocol_send(0, 7, 1, bytes([1, 0, 0, 3] + [0] * 247))  # system 7
    m.mav.file_transfer_protocol_send(0, 1, 1, bytes([2, 0, 0, 128] + [0] * 247))  # an ACK
    m.mav.file_transfer_protocol_send(0, 1, 1, bytes([3, 0, 0, 129] + [0] * 247))  # a NAK
    m.mav.file_transfer_protocol_send(0, 1, 1, bytes([4, 0, 0, 0] + [0] * 247))  # None
    ftp = recv(m, "FILE_TRANSFER_PROTOCOL", 3)
    assert ftp is not None and ftp.payload[3] == 128 and ftp.payload[0] == 5 and ftp.payload[5] == 0
    assert recv(m, "FILE_TRANSFER_PROTOCOL", 1.0) is None  # nothing else was answered


def test_param_value_broadcast_and_attitude_quaternion(bare) -> None:
    """Finding 18: a PARAM_REQUEST_READ from the offboard link is answered on every link (broadcast); the
    ATTITUDE_QUATERNION stream flows; SYS_STATUS (finding 14) says the battery is not measured."""
    _, m, off = bare
    off.mav.heartbeat_send(6, 8, 0, 0, 4)  # speaks first: the daemon answers whoever talks to it
    assert off.wait_heartbeat(timeout=5)
    _drain(m)
    off.mav.param_request_read_send(1, 1, b"ATC_K2", -1)
    assert recv(off, "PARAM_VALUE", 3, lambda p: p.param_id == "ATC_K2") is not None
    assert recv(m, "PARAM_VALUE", 3, lambda p: p.param_id == "ATC_K2") is not None
    aq = recv(m, "ATTITUDE_QUATERNION", 3)
    assert aq is not None and abs(aq.q1 ** 2 + aq.q2 ** 2 + aq.q3 ** 2 + aq.q4 ** 2 - 1.0) < 1e-5
    ss = recv(m, "SYS_STATUS", 3)
    assert ss is not None and ss.voltage_battery == 65535 and ss.current_battery == -1 and ss.battery_remaining == -1


# ------------------------------------------------------------------ signing
def _signed_gcs(harness: Harness, key: bytes = KEY, link_id: int = 0):
    m = harness.gcs()
    m.setup_signing(key, sign_outgoing=True, link_id=link_id)
    return m


def _packer(key: bytes | None, link_id: int = 0, ts: int | None = None) -> common.MAVLink:
    p = common.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        p.signing.secret_key, p.signing.link_id, p.signing.sign_outgoing = key, link_id, True
        p.signing.timestamp = ts if ts is not None else int((time.time() - 1420070400) * 1e5)
    return p


def test_signing_forged_packet_does_not_lock_out_the_gcs(tmp_path: Path, harness: Harness) -> None:
    """Finding 2: a forged packet (no key) with timestamp 2^48 - 1 for the GCS's stream, then genuine
    signed commands: all accepted (pymavlink's check would have recorded the forged timestamp first)."""
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(KEY)
    key_file.chmod(0o600)  # a signing key must be private (exit 2 otherwise)
    m = _signed_gcs(harness, link_id=0)
    d = harness.daemon(procs.port_of(harness.udp_socket()), m, f"signing.key_file={key_file}")
    raw = harness.udp_socket()
    assert recv(m, "HEARTBEAT", 15) is not None, d.text()[-1500:]  # our signature checks out at the GCS
    target = ("127.0.0.1", d.ready["gcs_local_port"])
    forger = _packer(bytes(32), link_id=0, ts=(1 << 48) - 2)
    raw.sendto(bytes(forger.param_set_encode(1, 1, b"ATC_K1", 9.0, 9).pack(forger)), target)
    time.sleep(0.2)  # let it arrive first (UDP on loopback keeps order; this only orders the two senders)
    for value in (3.0, 4.0):
        m.mav.param_set_send(1, 1, b"ATC_K1", value, 9)
        p = recv(m, "PARAM_VALUE", 3, lambda x, v=value: x.param_id == "ATC_K1" and x.param_value == v)
        assert p is not None, d.text()[-1500:]
    assert d.stop() == 0
    c = final_stats(d.text())["counters"]
    assert c.get("signature_bad_signature", 0) == 1 and c.get("param_refused", 0) == 0, c


def test_signing_replay_on_the_other_link_and_unsigned_senders(tmp_path: Path, harness: Harness) -> None:
    """Findings 3 and 4: a signed command captured on the GCS link and replayed on the offboard link is
    refused (one stream table); each link signs with its own link id; an unsigned sender gets nothing (no
    PARAM_VALUE flood, no telemetry); the tlog holds no signatures."""
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(KEY)
    key_file.chmod(0o600)  # a signing key must be private (exit 2 otherwise)
    tlog = tmp_path / "signed.tlog"
    m = _signed_gcs(harness, link_id=0)
    off = harness.gcs(source_system=254)  # an unsigned listener where the offboard link sends
    d = harness.daemon(procs.port_of(harness.udp_socket()), m, f"signing.key_file={key_file}",
                       f"links.offboard=udpout:127.0.0.1:{gcs_port(off)}", extra=["--tlog", str(tlog)])
    stranger = harness.udp_socket()
    stranger.settimeout(0.2)
    hb = recv(m, "HEARTBEAT", 15)
    assert hb is not None, d.text()[-1500:]
    hb_off = recv(off, "HEARTBEAT", 5)
    assert hb_off is not None
    gcs_local, off_local = d.ready["gcs_local_port"], d.ready["offboard_local_port"]
    assert hb.get_msgbuf()[-13] != hb_off.get_msgbuf()[-13]  # a link id per link
    genuine = _packer(KEY, link_id=0)
    captured = bytes(genuine.param_set_encode(1, 1, b"ATC_K1", 4.0, 9).pack(genuine))
    m.write(captured)
    assert recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1" and x.param_value == 4.0)
    m.mav.param_set_send(1, 1, b"ATC_K1", 5.0, 9)
    assert recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1" and x.param_value == 5.0)
    stranger.sendto(captured, ("127.0.0.1", off_local))  # the replay, on the other link
    plain = _packer(None)
    for _ in range(3):
        stranger.sendto(bytes(plain.heartbeat_encode(6, 8, 0, 0, 4).pack(plain)), ("127.0.0.1", gcs_local))
        stranger.sendto(bytes(plain.param_request_list_encode(1, 1).pack(plain)), ("127.0.0.1", gcs_local))
    got = []
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        with contextlib.suppress(TimeoutError, BlockingIOError):
            got.append(stranger.recvfrom(65535)[0])
    assert got == []  # not a peer: no PARAM_VALUE, no heartbeat, nothing
    _drain(m)
    m.mav.param_request_read_send(1, 1, b"ATC_K1", -1)
    p = recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1")
    assert p is not None and p.param_value == 5.0  # the replay changed nothing
    assert d.stop() == 0
    c = final_stats(d.text())["counters"]
    assert c.get("signature_replayed", 0) == 1 and c.get("unsigned_refused", 0) >= 3, c
    data = tlog.read_bytes()
    frames, i = 0, 0
    while i + 8 < len(data):
        i += 8
        assert data[i] == 0xFD
        assert not data[i + 2] & 1  # signature stripped
        i += data[i + 1] + 12
        frames += 1
    assert frames > 50 and i == len(data)
    log = mavutil.mavlink_connection(str(tlog))
    assert log.recv_match(type="HEARTBEAT") is not None


@pytest.mark.slow
def test_signed_gcs_connecting_70_s_after_start_sees_the_vehicle(tmp_path: Path, harness: Harness) -> None:
    """Finding 1 with a real wait: after 70 s of uptime (≈ 190 signed packets a second) a GCS that sets up
    signing now accepts our packets (the old +1-per-packet timestamp was ~70 s behind: "too old")."""
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(KEY)
    key_file.chmod(0o600)  # a signing key must be private (exit 2 otherwise)
    t0 = time.monotonic()
    m = harness.gcs()  # listens where the daemon sends, without a key for now (a GCS not yet set up)
    d = harness.daemon(procs.port_of(harness.udp_socket()), m, f"signing.key_file={key_file}")
    while time.monotonic() - t0 < 70.0:  # the uptime is the point of this test
        assert d.alive(), d.text()[-1500:]
        _read_for(m, 0.5)
    m.setup_signing(KEY, sign_outgoing=True, link_id=0)  # the ground station connects now
    _drain(m)
    hb = recv(m, "HEARTBEAT", 5)
    assert hb is not None, "signed heartbeats refused by a GCS that connected late"
    assert m.mav.signing.goodsig_count >= 1
    m.mav.param_set_send(1, 1, b"ATC_K1", 2.5, 9)
    assert recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1" and x.param_value == 2.5)


# ------------------------------------------------------------------ with the vehicle flying
@pytest.fixture()
def flying(tmp_path: Path, harness: Harness):
    state = tmp_path / "state.csv"
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=HOLD", f"record.state_file={state}")
    assert recv(m, "HEARTBEAT", 15, lambda h: h.system_status == 3) is not None, d.text()[-1500:]
    m.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = _ack(m, ARM)
    assert ack is not None and ack.result == 0
    return d, m, state


def _stream(m, q, seconds: float, rates=(0.0, 0.0, 0.0), thrust: float = 0.5, type_mask: int = 0,
            thrust_body=(0.0, 0.0, 0.0)) -> None:
    pk = mio.SetAttitudeTargetMessage
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m.mav.send(pk(0, 1, 1, type_mask, q, *rates, thrust, thrust_body))
        _read_for(m, 0.02)  # a ground station reads its socket; so do we


def test_px4_modes_not_ours_refused_and_repeated_mode_changes_nothing(flying) -> None:
    """Findings 8 and 9: POSCTL (3,0), ACRO (5,0), (4,0) → UNSUPPORTED + STATUSTEXT, mode unchanged;
    TRAJECTORY requested twice: ACCEPTED both times, the reference does not jump back to t = 0."""
    d, m, state = flying
    for main, name in ((3, "POSCTL"), (5, "ACRO"), (4, "AUTO.0")):
        m.mav.command_long_send(1, 1, SET_MODE, 0, 1, main, 0, 0, 0, 0, 0)
        ack, said = _ack_and_text(m, SET_MODE, f"Mode {name} unsupported")
        assert ack is not None and ack.result == common.MAV_RESULT_UNSUPPORTED, (main, ack)
        assert said, name
    assert recv(m, "HEARTBEAT", 3, lambda h: main_mode(h) == HOLD) is not None
    m.mav.command_long_send(1, 1, SET_MODE, 0, 1, 4, 4, 0, 0, 0, 0)
    _accepted(m, SET_MODE)
    assert recv(m, "HEARTBEAT", 3, lambda h: main_mode(h) == TRAJECTORY) is not None
    _read_for(m, 1.0)  # fly the trajectory for a while: its reference moves away from t = 0
    m.mav.command_long_send(1, 1, SET_MODE, 0, 1, 4, 4, 0, 0, 0, 0)
    _accepted(m, SET_MODE)
    mt = d.text().count("Mode TRAJECTORY (command)")
    t_second = float(read_state(state)["t"][-1])
    assert wait_sim_time(state, t_second + 0.5, 15)
    m.mav.set_mode_send(1, 1, 3)  # ArduCopter AUTO as a SET_MODE custom_mode: TRAJECTORY already
    m.mav.set_mode_send(1, 1, 5)  # ArduCopter LOITER: HOLD
    assert recv(m, "HEARTBEAT", 3, lambda h: main_mode(h) == HOLD) is not None
    assert d.stop() == 0
    assert mt == 1, d.text()[-2000:]
    cols = read_state(state)
    t, ref = cols["t"], cols["ref_roll"]
    modes = cols["mode"]
    traj = [i for i in range(1, len(t)) if modes[i] == "TRAJECTORY" and modes[i - 1] == "TRAJECTORY"]
    assert traj and max(abs(ref[i] - ref[i - 1]) for i in traj) < 0.01  # no step in the reference


def test_setpoint_loss_replaces_offboard_with_hold(flying) -> None:
    """Finding 10: after a setpoint loss the mode is HOLD and the heartbeat says CRITICAL (the failsafe);
    setpoints coming back do not resume OFFBOARD; requesting OFFBOARD again does."""
    d, m, _ = flying
    q = _q_roll(0.2)
    _stream(m, q, 0.3)
    m.mav.command_long_send(1, 1, SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    _accepted(m, SET_MODE)
    _stream(m, q, 0.5)
    hb = recv(m, "HEARTBEAT", 5, lambda h: main_mode(h) == HOLD)  # setpoints stopped
    assert hb is not None and hb.system_status == common.MAV_STATE_CRITICAL, hb
    assert recv(m, "STATUSTEXT", 3, lambda s: "request OFFBOARD" in s.text) is not None or \
        "request OFFBOARD again" in d.text()
    _stream(m, q, 1.5)
    _drain(m)
    hb = recv(m, "HEARTBEAT", 3)
    assert hb is not None and main_mode(hb) == HOLD  # no automatic resume
    _stream(m, q, 0.2)
    m.mav.command_long_send(1, 1, SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    _accepted(m, SET_MODE)
    _stream(m, q, 0.5)
    hb = recv(m, "HEARTBEAT", 3, lambda h: main_mode(h) == OFFBOARD)
    assert hb is not None and hb.system_status == common.MAV_STATE_ACTIVE


def test_set_attitude_target_as_px4(flying) -> None:
    """Finding 13: THRUST_BODY_SET takes −thrust_body[2]; a roll beyond ATC_MAX_TILT is clamped and reported;
    roll/pitch rates beside an attitude are not a feed-forward (PX4: yaw rate only). Finding 14: the
    pre-arm bit stays healthy while armed."""
    d, m, _ = flying
    _stream(m, [1, 0, 0, 0], 0.3, thrust=0.9, type_mask=32, thrust_body=(0.0, 0.0, -0.3))
    m.mav.command_long_send(1, 1, SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    _accepted(m, SET_MODE)
    _stream(m, [1, 0, 0, 0], 1.0, rates=(1.0, 0.0, 0.0), thrust=0.9, type_mask=32, thrust_body=(0.0, 0.0, -0.3))
    _drain(m)
    _stream(m, [1, 0, 0, 0], 0.3, rates=(1.0, 0.0, 0.0), thrust=0.9, type_mask=32, thrust_body=(0.0, 0.0, -0.3))
    tgt = recv(m, "ATTITUDE_TARGET", 3)
    assert tgt is not None and abs(tgt.thrust - 0.3) < 0.02, tgt
    assert abs(tgt.body_roll_rate) < 0.05, tgt  # the roll rate beside an attitude is not used
    ss = recv(m, "SYS_STATUS", 3)
    assert ss is not None and ss.onboard_control_sensors_health & common.MAV_SYS_STATUS_PREARM_CHECK
    _stream(m, _q_roll(1.4), 2.5)  # beyond ATC_MAX_TILT = 1.0 rad
    assert d.wait_for("Setpoint tilt clamped to ATC_MAX_TILT 1.00 rad", 3)
    _drain(m)
    _stream(m, _q_roll(1.4), 0.3)
    att = recv(m, "ATTITUDE", 3)
    assert att is not None and abs(att.roll - 1.0) < 0.05, att  # flown at the limit, not refused
    assert recv(m, "HEARTBEAT", 3, lambda h: main_mode(h) == OFFBOARD) is not None
