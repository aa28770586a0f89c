"""Issue 27: QGroundControl and mavros as their users see them.

QGroundControl cannot run here, so each test is a pymavlink client doing what the named QGC / mavros / PX4
source does (file and function in its docstring), against a real `python -m attctl run` (and `python -m sitl`
where the vehicle must fly) started through tests/testkit.py; bounded waits on messages, no fixed sleeps.
"""

from __future__ import annotations

import os
import time

import pytest
from testkit import Harness, crc32part_reference, recv

from attctl import procs

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from attctl.mavlink import codec as mio

# the test clients' dialect learns what attctl's does: PROTOCOL_VERSION and the standard-modes messages
mavutil.mavlink.mavlink_map.setdefault(300, mio.ProtocolVersionMessage)
for _cls in mio.STANDARD_MODES_MESSAGES.values():
    mavutil.mavlink.mavlink_map.setdefault(_cls.id, _cls)

MAV = mio.MAV
ARM, SET_MODE, REQ_MSG, REQ_CAPABILITIES = 400, 176, 512, 520
AVAILABLE_MODES, CURRENT_MODE = 435, 436
CUSTOM, AUTO, GUIDED, STABILIZE, ARMED = 1, 4, 8, 16, 128
OFFBOARD, HOLD, TRAJECTORY = 6 << 16, (4 << 16) | (3 << 24), (4 << 16) | (4 << 24)


def _ack(m, command: int, timeout: float = 5.0):
    return recv(m, "COMMAND_ACK", timeout, lambda a: a.command == command)


def _drain(m) -> None:
    while m.recv_match(blocking=False) is not None:
        pass


@pytest.fixture(scope="module")
def bare(tmp_path_factory):
    """One daemon without a vehicle (the GCS protocol only) and a pymavlink ground station on its GCS link."""
    h = Harness(tmp_path_factory.mktemp("qgc"))
    try:
        m = h.gcs()
        d = h.daemon(procs.port_of(h.udp_socket()), m)
        assert m.wait_heartbeat(timeout=15), d.text()[-1500:]
        yield d, m
    finally:
        h.close()


def test_autopilot_version_as_qgc_reads_it(bare) -> None:
    """QGC src/FirmwarePlugin/PX4/PX4FirmwarePlugin.cc, PX4FirmwarePlugin::_handleAutopilotVersion: major =
    flight_sw_version >> 24, minor >> 16, patch >> 8, a warning below 1.4.1 (and for 0, our old value). We report
    the PX4 release we follow (v1.15.4, FIRMWARE_VERSION_TYPE_OFFICIAL), attctl's version as middleware, and the
    capabilities we honour (QGC's Vehicle::_handleAutopilotVersion reads MAVLINK2, COMMAND_INT, FTP: the read-only
    component-metadata server, attctl.gcs.ftp)."""
    d, m = bare
    _drain(m)
    m.mav.command_long_send(1, 1, REQ_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0)  # QGC's first request
    av = recv(m, "AUTOPILOT_VERSION", 5)
    assert av is not None
    v = av.flight_sw_version
    assert ((v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF) == (1, 15, 4, 0xFF)
    assert (v >> 24, (v >> 16) & 0xFF, (v >> 8) & 0xFF) >= (1, 4, 1)  # QGC's supported minimum: no warning
    mw = av.middleware_sw_version
    assert ((mw >> 24) & 0xFF, (mw >> 16) & 0xFF, (mw >> 8) & 0xFF, mw & 0xFF) == (0, 1, 0, 0xFF)  # attctl 0.1.0
    want = (MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | MAV.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | MAV.MAV_PROTOCOL_CAPABILITY_FTP)
    assert av.capabilities == want


def test_heartbeat_flags_as_px4_sets_them(bare) -> None:
    """PX4 src/modules/mavlink/mavlink_messages.cpp, get_mavlink_navigation_mode: CUSTOM_MODE_ENABLED always and
    `auto_mode_flags` (AUTO | STABILIZE | GUIDED) for AUTO_LOITER (our HOLD); QGC's Vehicle::_handleHeartbeat
    reads the armed flag from the same byte. mavutil.mode_string_v10 still names the mode LOITER."""
    _, m = bare
    hb = recv(m, "HEARTBEAT", 5)
    assert hb is not None and hb.custom_mode == HOLD
    assert hb.base_mode == CUSTOM | AUTO | GUIDED | STABILIZE, hb  # disarmed
    assert mavutil.mode_string_v10(hb) == "LOITER"


def test_extended_sys_state_and_system_time_at_1hz(bare) -> None:
    """PX4 streams/EXTENDED_SYS_STATE.hpp (vtol_state UNDEFINED for a vehicle that is not a VTOL, landed_state
    from the land detector: disarmed → ON_GROUND) and streams/SYSTEM_TIME.hpp, at 1 Hz as mavlink_main.cpp
    configures them; mavros sys_status.cpp SystemStatusPlugin::handle_extended_sys_state publishes the landed
    state, sys_time.cpp SystemTimePlugin::handle_system_time compares time_unix_usec with its clock."""
    _, m = bare
    _drain(m)
    got: dict[str, list] = {"EXTENDED_SYS_STATE": [], "SYSTEM_TIME": []}
    end = time.monotonic() + 6.0
    while time.monotonic() < end and min(len(v) for v in got.values()) < 3:
        msg = m.recv_match(type=list(got), blocking=True, timeout=0.5)
        if msg is not None:
            got[msg.get_type()].append((time.monotonic(), msg))
    assert all(len(v) >= 3 for v in got.values()), {k: len(v) for k, v in got.items()}
    for k, v in got.items():
        gaps = [b[0] - a[0] for a, b in zip(v, v[1:], strict=False)]
        assert all(0.5 < g < 1.6 for g in gaps), (k, gaps)  # 1 Hz
    es = got["EXTENDED_SYS_STATE"][-1][1]
    assert es.vtol_state == MAV.MAV_VTOL_STATE_UNDEFINED and es.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND
    st = got["SYSTEM_TIME"][-1][1]
    assert abs(st.time_unix_usec / 1e6 - time.time()) < 5.0
    assert st.time_boot_ms == 0  # lockstep without a vehicle yet: sim time 0, as every time_boot_ms then


def test_available_modes_as_qgc_requests_them(bare) -> None:
    """QGC src/Vehicle/StandardModes.cc, StandardModes::request → requestMode(1) → gotMessage → requestMode(index
    + 1) until mode_index >= number_modes; its menu (StandardModes::flightModes) is the mode_name of each mode
    without MAV_MODE_PROPERTY_NOT_USER_SELECTABLE, and StandardModes::flightMode(custom_mode) names the heartbeat's
    mode. So: exactly OFFBOARD, HOLD, TRAJECTORY with our HEARTBEAT custom_mode; param2 = 0 sends them all."""
    _, m = bare
    _drain(m)
    modes: dict[str, object] = {}
    index = 1
    while True:  # QGC's loop
        m.mav.command_long_send(1, 1, REQ_MSG, 0, AVAILABLE_MODES, index, 0, 0, 0, 0, 0)
        ack = _ack(m, REQ_MSG)
        assert ack is not None and ack.result == 0, ack
        am = recv(m, "AVAILABLE_MODES", 5, lambda a, i=index: a.mode_index == i)
        assert am is not None, index
        modes[am.mode_name] = am
        if am.mode_index >= am.number_modes:
            break
        index += 1
        assert index <= 10
    menu = [n for n, a in modes.items() if not a.properties & MAV.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE]
    assert menu == ["OFFBOARD", "HOLD", "TRAJECTORY"]
    assert {n: a.custom_mode for n, a in modes.items()} == {"OFFBOARD": OFFBOARD, "HOLD": HOLD,
                                                            "TRAJECTORY": TRAJECTORY}
    assert all(a.standard_mode == MAV.MAV_STANDARD_MODE_NON_STANDARD for a in modes.values())
    hb = recv(m, "HEARTBEAT", 5)
    assert {a.custom_mode: n for n, a in modes.items()}[hb.custom_mode] == "HOLD"
    _drain(m)
    m.mav.command_long_send(1, 1, REQ_MSG, 0, AVAILABLE_MODES, 0, 0, 0, 0, 0, 0)  # all at once
    assert _ack(m, REQ_MSG).result == 0
    seen = set()
    end = time.monotonic() + 5
    while time.monotonic() < end and len(seen) < 3:
        am = recv(m, "AVAILABLE_MODES", 1)
        if am is not None:
            seen.add((am.mode_index, am.mode_name))
    assert seen == {(1, "OFFBOARD"), (2, "HOLD"), (3, "TRAJECTORY")}
    m.mav.command_long_send(1, 1, REQ_MSG, 0, AVAILABLE_MODES, 4, 0, 0, 0, 0, 0)  # no fourth mode
    assert _ack(m, REQ_MSG).result == MAV.MAV_RESULT_DENIED


def test_current_mode_on_request(bare) -> None:
    """The standard-modes protocol (mavlink.io services/standard_modes): CURRENT_MODE on request; QGC's
    Vehicle::_handleCurrentMode takes custom_mode as the mode flown."""
    _, m = bare
    _drain(m)
    m.mav.command_long_send(1, 1, REQ_MSG, 0, CURRENT_MODE, 0, 0, 0, 0, 0, 0)
    assert _ack(m, REQ_MSG).result == 0
    cm = recv(m, "CURRENT_MODE", 5)
    assert cm is not None and (cm.standard_mode, cm.custom_mode, cm.intended_custom_mode) == (0, HOLD, HOLD)


def test_mode_refusals_name_the_mode_in_one_statustext(bare) -> None:
    """QGC PX4FirmwarePlugin::setFlightMode sends custom_mode in the PX4 layout (SET_MODE / DO_SET_MODE, as
    Vehicle::setFlightMode); mavros sys_status.cpp SystemStatusPlugin::set_mode_cb sends SET_MODE with PX4's
    AUTO.RTL. The refusal names the PX4 mode in words and what we fly, in one STATUSTEXT (id 0), and is
    rate-limited per requested mode: a second mode is told at once (its own key)."""
    d, m = bare
    _drain(m)
    m.mav.set_mode_send(1, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (4 << 16) | (5 << 24))  # AUTO.RTL
    st = recv(m, "STATUSTEXT", 5, lambda s: "AUTO.RTL" in s.text)
    assert st is not None and st.id == 0 and st.text == "AUTO.RTL unsupported: OFFBOARD/HOLD/TRAJECTORY"
    m.mav.command_long_send(1, 1, SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0)  # POSCTL, at once: its own key
    st = recv(m, "STATUSTEXT", 5, lambda s: "POSCTL" in s.text)
    assert st is not None and st.text == "Mode POSCTL unsupported: OFFBOARD/HOLD/TRAJECTORY"
    assert _ack(m, SET_MODE).result == MAV.MAV_RESULT_UNSUPPORTED
    m.mav.command_long_send(1, 1, SET_MODE, 0, 1, 4, 9, 0, 0, 0, 0)  # AUTO.PRECLAND: too long with the list
    st = recv(m, "STATUSTEXT", 5, lambda s: "PRECLAND" in s.text)
    assert st is not None and len(st.text.encode()) <= 50 and st.id == 0, st
    assert d.wait_for("mode AUTO.PRECLAND refused (MAV_RESULT_UNSUPPORTED): attctl flies OFFBOARD, HOLD, TRAJECTORY",
                      5)


def test_flying_flags_landed_state_and_current_mode_on_change(harness: Harness) -> None:
    """With the vehicle: arming sets SAFETY_ARMED beside the mode flags (get_mavlink_navigation_mode);
    EXTENDED_SYS_STATE says IN_AIR while armed at hover thrust (attctl.gcs.streams.landed_state: no land detector,
    armed above PX4's MPC_THR_MIN 0.12 → IN_AIR); a mode change (DO_SET_MODE as QGC's Vehicle::setFlightMode)
    brings CURRENT_MODE at once; SYSTEM_TIME's time_boot_ms runs on the sim clock as ATTITUDE's."""
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=HOLD")
    assert recv(m, "HEARTBEAT", 15, lambda h: h.system_status == 3) is not None, d.text()[-1500:]
    m.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert _ack(m, ARM).result == 0
    hb = recv(m, "HEARTBEAT", 5, lambda h: h.base_mode & ARMED)
    assert hb is not None and hb.base_mode == CUSTOM | AUTO | GUIDED | STABILIZE | ARMED, hb
    es = recv(m, "EXTENDED_SYS_STATE", 5, lambda e: e.landed_state == MAV.MAV_LANDED_STATE_IN_AIR)
    assert es is not None, d.text()[-1500:]
    _drain(m)
    m.mav.command_long_send(1, 1, SET_MODE, 0, 1, 4, 4, 0, 0, 0, 0)  # TRAJECTORY (PX4 AUTO.MISSION)
    cm = recv(m, "CURRENT_MODE", 5)
    assert cm is not None and cm.custom_mode == TRAJECTORY and cm.intended_custom_mode == TRAJECTORY, cm
    st = recv(m, "SYSTEM_TIME", 5)
    att = recv(m, "ATTITUDE", 5)
    assert st is not None and att is not None and abs(int(att.time_boot_ms) - int(st.time_boot_ms)) < 1500
    m.mav.command_long_send(1, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0)
    assert recv(m, "EXTENDED_SYS_STATE", 5, lambda e: e.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND)
    assert d.stop() == 0


def _mavros_setpoints(m, seconds: float, q: list[float], seen: list) -> float:
    """SET_ATTITUDE_TARGET at 20 Hz for `seconds` as mavros's setpoint_raw plugin sends a user's attitude
    target (mavros/src/plugins/setpoint_raw.cpp, `SetpointRawPlugin::attitude_cb` → `set_attitude_target`:
    body rates ignored, thrust given), reading what comes meanwhile into `seen`; the monotonic time of the last
    setpoint sent."""
    end = time.monotonic() + seconds
    last = time.monotonic()
    while time.monotonic() < end:
        m.mav.set_attitude_target_send(0, 1, 1, 0b00000111, q, 0.0, 0.0, 0.0, 0.5)
        last = time.monotonic()
        stop = last + 0.05
        while (left := stop - time.monotonic()) > 0:
            x = m.recv_match(blocking=True, timeout=left)
            if x is not None:
                seen.append(x)
    return last


def test_offboard_survives_a_0_8_s_setpoint_gap_as_on_px4(harness: Harness) -> None:
    """mavros's offboard recipe against PX4 (PX4 docs, "MAVROS Offboard control example"; mavros
    src/plugins/sys_status.cpp `SystemStatusPlugin::set_mode_cb` sends SET_MODE with PX4's custom mode, the
    command plugin arms with COMMAND_LONG 400): setpoints stream first, then OFFBOARD, then arm; mavros speaks as
    system 1, component 240 (MAV_COMP_ID_UDP_BRIDGE) on the offboard link. A 0.8 s pause in the setpoints —
    a ROS node's hiccup — keeps OFFBOARD, as PX4's COM_OF_LOSS_T (1.0 s) does; a 1.5 s one falls to HOLD."""
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    ros = harness.gcs(source_system=1)
    ros.mav.srcComponent = 240
    d = harness.daemon(sitl, None, "mode=HOLD", f"links.offboard=udpout:127.0.0.1:{procs.port_of(ros.port)}")
    assert recv(ros, "HEARTBEAT", 15, lambda h: h.system_status == 3) is not None, d.text()[-1500:]
    q = [1.0, 0.0, 0.0, 0.0]
    seen: list = []
    _mavros_setpoints(ros, 1.0, q, seen)
    ros.mav.set_mode_send(1, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD)
    ros.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    _mavros_setpoints(ros, 1.0, q, seen)
    assert any(x.get_type() == "HEARTBEAT" and x.custom_mode == OFFBOARD and x.base_mode & ARMED for x in seen), \
        d.text()[-1500:]
    for _attempt in range(3):  # a wall-clock gap that overran (a descheduled test process) is tried again
        ros.mav.set_mode_send(1, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD)
        last = _mavros_setpoints(ros, 0.5, q, seen)
        losses = d.text().count("setpoint loss detected")
        seen.clear()
        while (left := last + 0.8 - time.monotonic()) > 0:  # the gap: nothing sent, everything read
            x = ros.recv_match(blocking=True, timeout=left)
            if x is not None:
                seen.append(x)
        gap = time.monotonic() - last
        _mavros_setpoints(ros, 0.5, q, seen)
        if gap < 0.95:
            break
    assert gap < 0.95, f"the test process could not keep a 0.8 s gap: {gap:.3f} s"
    hbs = [x for x in seen if x.get_type() == "HEARTBEAT"]
    assert hbs and all(h.custom_mode == OFFBOARD for h in hbs), [h.custom_mode for h in hbs]
    assert d.text().count("setpoint loss detected") == losses, d.text()[-1500:]
    # a longer pause than COM_OF_LOSS_T: HOLD (PX4's default offboard-loss action is position hold)
    assert recv(ros, "HEARTBEAT", 10, lambda h: h.custom_mode == HOLD) is not None, d.text()[-1500:]
    assert "setpoint loss detected" in d.text()
    assert d.stop() == 0


def _param_list(m) -> tuple[int | None, dict[str, float], int]:
    """PARAM_REQUEST_LIST as QGC's ParameterManager::refreshAllParameters; (the _HASH_CHECK value, {name: value},
    param_count)."""
    import struct

    _drain(m)
    m.mav.param_request_list_send(1, 1)
    hash_value, params, count = None, {}, -1
    while count < 0 or len(params) < count:
        p = recv(m, "PARAM_VALUE", 5)
        assert p is not None, f"{len(params)} of {count} parameters"
        if p.param_id == "_HASH_CHECK":
            hash_value = struct.unpack("<I", p.get_msgbuf()[10:14])[0]
        else:
            params[p.param_id] = p.param_value
        count = p.param_count
    return hash_value, params, count


def test_qgc_parameter_load_finds_its_parameters_and_its_cache_hash(bare) -> None:
    """QGC's initial parameter load (src/FactSystem/ParameterManager.cc): the parameters its PX4 setup
    components read exist and pass (src/AutoPilotPlugins/PX4/AirframeComponent.cc, SensorsComponent.cc,
    PX4RadioComponent.cc, FlightModesComponent.cc, PowerComponent.cc `setupComplete`), so neither "Parameters are
    missing from firmware" nor "...require setup prior to flight"; `_HASH_CHECK` comes first and equals the CRC
    QGC computes over the values it received (`_tryCacheHashLoad`: its cache is a QMap, walked in name order,
    name bytes then the float's 4 bytes), so on the next connect QGC loads its cache and tells us to stop
    (PARAM_SET _HASH_CHECK), which we do, silently, as PX4's mavlink_parameters.cpp."""
    import struct

    _d, m = bare
    hash_value, params, _count = _param_list(m)
    assert params["SYS_AUTOSTART"] != 0  # AirframeComponent
    assert params["CAL_GYRO0_ID"] != 0 and params["CAL_ACC0_ID"] != 0  # SensorsComponent
    assert params["SYS_HAS_MAG"] == 0 or params["CAL_MAG0_ID"] != 0
    assert params["COM_RC_IN_MODE"] == 1  # Radio and Flight Modes need no RC_MAP_*
    assert not any(n.startswith("BAT1_") for n in params)  # PowerComponent: nothing to set up
    crc = 0
    for name in sorted(params):
        crc = crc32part_reference(name.encode(), crc)
        crc = crc32part_reference(struct.pack("<f", params[name]), crc)
    assert hash_value == crc
    # the next connect: the cache matches, QGC says so, the list stops without another word
    _drain(m)
    m.mav.param_request_list_send(1, 1)
    first = recv(m, "PARAM_VALUE", 5)
    assert first is not None and first.param_id == "_HASH_CHECK"
    m.mav.param_set_send(1, 1, b"_HASH_CHECK", first.param_value, 5)
    after = []
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        x = m.recv_match(blocking=True, timeout=0.1)
        if x is not None and x.get_type() in ("PARAM_VALUE", "STATUSTEXT"):
            after.append(x)
    assert len([x for x in after if x.get_type() == "PARAM_VALUE"]) < len(params)
    assert not [x for x in after if x.get_type() == "STATUSTEXT"], [x.text for x in after]
