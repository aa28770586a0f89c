"""PX4's `_HASH_CHECK` and the parameters QGroundControl needs, on the unit-level GCS stack (real loopback UDP).

From the sources: PX4 src/modules/mavlink/mavlink_parameters.cpp, `MavlinkParametersManager::send_one` (the hash is
the first PARAM_VALUE of a list: index −1, MAV_PARAM_TYPE_UINT32, the value's bytes the hash's) and
`handle_message` (PARAM_SET `_HASH_CHECK` stops the list, unanswered; a PARAM_REQUEST_LIST while a list is under
way restarts it without the hash; PARAM_REQUEST_READ `_HASH_CHECK` with index −1 answers the hash);
src/lib/parameters/parameters.cpp `param_hash_check` (crc32part over name and value bytes); QGC
src/FactSystem/ParameterManager.cc `_tryCacheHashLoad` (the same CRC over its cache, a QMap sorted by name,
`QGC::crc32` — no inversion). QGC's setup checks: src/AutoPilotPlugins/PX4/{AirframeComponent,SensorsComponent,
PX4RadioComponent,FlightModesComponent}.cc `setupComplete`."""

from __future__ import annotations

import struct

from gcs_stack import decode, drain, pack, packer, stack
from testkit import crc32part_reference

from attctl.config.schema import load_config
from attctl.config.sections import AttctlConfig
from attctl.gcs.metadata import mavlink_crc32 as crc32_part
from attctl.gcs.params import hash_check
from attctl.params.px4_compat import autostart
from attctl.params.table import PARAMS, LiveSettings, ParamError, get_param, set_param


def test_the_crc_is_px4s_crc32part() -> None:
    for data, seed in ((b"", 0), (b"SYS_AUTOSTART", 0), (b"123456789", 0), (bytes(range(256)), 0xDEADBEEF)):
        assert crc32_part(data, seed) == crc32part_reference(data, seed)
    assert crc32_part(b"ab", 7) == crc32_part(b"b", crc32_part(b"a", 7))


def test_the_hash_walks_the_names_in_sorted_order_over_float32_bytes() -> None:
    values = {"B_PARAM": 2.0, "A_PARAM": 1.5}
    crc = 0
    for name in ("A_PARAM", "B_PARAM"):  # QGC's QMap order, whatever order the set came in
        crc = crc32part_reference(name.encode() + struct.pack("<f", values[name]), crc)
    assert hash_check(values) == crc
    assert hash_check({**values, "B_PARAM": 2.5}) != crc  # a changed value changes it


def _hash_of(values: list) -> int:
    return struct.unpack("<I", struct.pack("<f", values[0].param_value))[0] if values else -1


def test_a_list_starts_with_the_hash_and_a_matching_cache_stops_it() -> None:
    s = stack()
    try:
        pp = packer(255)
        gcs = s.remotes["gcs"]
        s.send(gcs, [pack(pp, pp.param_request_list_encode(1, 1))])
        s.pump(0.05)
        got = [m for m in decode(drain(gcs)) if m.get_type() == "PARAM_VALUE"]
        first = got[0]
        assert (first.param_id, first.param_index, first.param_type, first.param_count) == \
            ("_HASH_CHECK", 65535, 5, len(PARAMS))  # 5 = MAV_PARAM_TYPE_UINT32
        raw = first.get_msgbuf()[10:14]  # MAVLink 2 header is 10 bytes: the value field's own bytes
        expected = hash_check({p.name: get_param(s.params.live, p.name) for p in PARAMS})
        assert struct.unpack("<I", raw)[0] == expected
        # what QGC does when its cache matches: PARAM_SET _HASH_CHECK; the list stops, nothing is answered
        s.send(gcs, [pack(pp, pp.param_request_list_encode(1, 1))])  # restart: no hash this time
        s.send(gcs, [pack(pp, pp.param_set_encode(1, 1, b"_HASH_CHECK", first.param_value, 5))])
        s.pump(0.3)
        rest = decode(drain(gcs))
        assert not [m for m in rest if m.get_type() == "PARAM_VALUE" and m.param_id == "_HASH_CHECK"]
        assert len([m for m in rest if m.get_type() == "PARAM_VALUE"]) < len(PARAMS)  # stopped early
        assert not [m for m in rest if m.get_type() == "STATUSTEXT"]  # not an "unknown parameter"
        assert not s.links.by_name["gcs"].param_out.lists
        # the read PX4 also answers (older QGCs): index -1, name _HASH_CHECK
        s.send(gcs, [pack(pp, pp.param_request_read_encode(1, 1, b"_HASH_CHECK", -1))])
        one = [m for m in decode(drain(gcs)) if m.get_type() == "PARAM_VALUE"]
        assert [m.param_id for m in one] == ["_HASH_CHECK"] and struct.unpack(
            "<I", one[0].get_msgbuf()[10:14])[0] == expected
        # a parameter change changes the hash QGC is given next time
        s.send(gcs, [pack(pp, pp.param_set_encode(1, 1, b"ATC_K1", 3.0, 9))])
        s.send(gcs, [pack(pp, pp.param_request_read_encode(1, 1, b"_HASH_CHECK", -1))])
        again = [m for m in decode(drain(gcs)) if m.get_type() == "PARAM_VALUE" and m.param_id == "_HASH_CHECK"]
        assert again and struct.unpack("<I", again[0].get_msgbuf()[10:14])[0] != expected
    finally:
        s.close()


def test_qgcs_setup_checks_find_what_they_read() -> None:
    """Each value QGC's PX4 components read at connect exists and passes their setupComplete."""
    live = LiveSettings.from_config(load_config(AttctlConfig, None))
    names = {p.name for p in PARAMS}
    assert get_param(live, "SYS_AUTOSTART") != 0  # AirframeComponent
    assert get_param(live, "CAL_GYRO0_ID") != 0 and get_param(live, "CAL_ACC0_ID") != 0  # SensorsComponent
    assert get_param(live, "SYS_HAS_MAG") == 0 and "CAL_MAG0_ID" in names  # no magnetometer: not required
    assert get_param(live, "COM_RC_IN_MODE") == 1  # Radio/FlightModes: no RC, RC_MAP_* never read
    assert "SYS_AUTOCONFIG" in names and not any(n.startswith("BAT1_") for n in names)  # PowerComponent: none
    for name in ("SYS_AUTOSTART", "COM_RC_IN_MODE"):
        try:
            set_param(live, name, 0.0)
        except ParamError as exc:
            assert "read-only" in str(exc)
        else:
            raise AssertionError(f"{name} was writable")


def test_sys_autostart_is_the_px4_generic_airframe_of_the_layout() -> None:
    ids = {preset: autostart(load_config(AttctlConfig, None, [f"airframe.preset={preset}"]).airframe.geometry())
           for preset in ("paper_plus", "quad_plus", "quad_x", "hexa_x")}
    assert ids == {"paper_plus": 5001, "quad_plus": 5001, "quad_x": 4001, "hexa_x": 6001}
