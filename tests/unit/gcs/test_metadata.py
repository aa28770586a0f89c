"""Component metadata: general.json / parameter.json from the parameter table, valid against MAVLink's schemas
(vendored in attctl/gcs/schemas), CRC32 as PX4 computes it, and COMPONENT_METADATA on request."""

from __future__ import annotations

import json

import pytest
from gcs_stack import decode, pack, packer, stack, until_quiet

from attctl.gcs import metadata
from attctl.mavlink import codec as mio
from attctl.params.table import PARAMS, ParamSpec

jsonschema = pytest.importorskip("jsonschema")


def _px4_crc32(data: bytes) -> int:
    """PX4's src/lib/component_information/generate_crc.py, `create_table` and `crc_update` ("MAVLink's CRC32"):
    table from polynomial 0x1db710640 shifted, crc starting at 0, no final inversion."""
    table = []
    for i in range(256):
        k = i
        for _ in range(8):
            if k & 1:
                k ^= 0x1DB710640
            k >>= 1
        table.append(k)
    crc = 0
    for b in data:
        crc = (crc >> 8) ^ table[(crc & 0xFF) ^ b]
    return crc


def test_crc32_is_px4s() -> None:
    """PX4 generate_crc.py / generate_component_general.py: fileCrc is this CRC (not zlib's crc32)."""
    import zlib

    for data in (b"", b"a", b"123456789", metadata.served().files["parameter.json"]):
        assert metadata.mavlink_crc32(data) == _px4_crc32(data)
    assert metadata.mavlink_crc32(b"123456789") != zlib.crc32(b"123456789")
    parts = metadata.mavlink_crc32(b"6789", metadata.mavlink_crc32(b"12345"))  # crc32part continues a CRC
    assert parts == _px4_crc32(b"123456789")


def test_general_json_valid_and_points_at_parameter_json() -> None:
    """MAVSDK MavlinkComponentMetadata::parse_component_metadata_general: version 1, metadataTypes with type,
    uri and fileCrc; QGC CompInfoGeneral::setJson wants version 1 too."""
    md = metadata.served()
    general = json.loads(md.files["general.json"])
    jsonschema.validate(general, metadata.schema("general"))
    assert general["version"] == 1
    (entry,) = general["metadataTypes"]
    assert entry == {"type": metadata.COMP_METADATA_TYPE_PARAMETER, "uri": "mftp://parameter.json",
                     "fileCrc": metadata.mavlink_crc32(md.files["parameter.json"])}
    assert md.general_crc == metadata.mavlink_crc32(md.files["general.json"])
    assert md.general_uri == "mftp://general.json" and len(md.general_uri) < metadata.URI_MAX


def test_parameter_json_valid_against_the_schema() -> None:
    """Every field of every entry validates against MAVLink's parameter.schema.json. The one exception is
    `version`: QGC's CompInfoParam::setJson returns unless version == 1 (and PX4 writes 1), while the schema's
    newest revision asks for >= 3; the document is checked with only that value substituted."""
    doc = json.loads(metadata.served().files["parameter.json"])
    assert doc["version"] == 1
    with pytest.raises(jsonschema.ValidationError, match="version|3"):
        jsonschema.validate(doc, metadata.schema("parameter"))
    jsonschema.validate({**doc, "version": 3}, metadata.schema("parameter"))


def test_parameter_json_covers_every_parameter_with_its_table_entry() -> None:
    """One entry per PARAMS entry (the PX4-compatibility ones too), in table order, with the table's range,
    units, read-only flag and descriptions (QGC FactMetaData::createFromJsonObject reads these keys)."""
    doc = json.loads(metadata.served().files["parameter.json"])
    entries = doc["parameters"]
    assert [e["name"] for e in entries] == [p.name for p in PARAMS]
    for spec, e in zip(PARAMS, entries, strict=True):
        assert (e["min"], e["max"]) == (spec.lo, spec.hi), spec.name
        assert e["type"] == "Float" and e["shortDesc"] and e["longDesc"] == (spec.doc or e["shortDesc"])
        assert e.get("units", "") == spec.units
        assert e.get("readOnly", False) == spec.readonly and e["rebootRequired"] == spec.reboot_required
        if spec.integer:
            assert e["decimalPlaces"] == 0 and e["increment"] == (spec.increment or 1)
    by_name = {e["name"]: e for e in entries}
    assert by_name["ATC_K1"]["units"] == "1/s" and by_name["ATC_MAX_TILT"]["units"] == "rad"
    assert by_name["ATC_SP_TIMEOUT"]["units"] == "s" and by_name["ATC_SR_ATT"]["units"] == "Hz"
    assert [v["value"] for v in by_name["ATC_LAW"]["values"]] == [0, 1, 2, 3]
    assert by_name["ATC_ROT_FAIL"]["bitmask"][0] == {"index": 0, "description": "Rotor 1"}


def test_paramspec_metadata_fields_are_optional() -> None:
    """Existing positional constructor calls keep working; a spec without metadata gets a derived label."""
    spec = ParamSpec("X_TEST", "x", 0.0, 2.0, False, "a test value, rad")
    e = metadata.parameter_entry(spec)
    assert e["shortDesc"] == "A test value, rad" and "units" not in e and "increment" not in e
    e = metadata.parameter_entry(ParamSpec("X_TEST", "x", 0.0, 2.0, False, "a test value, rad", units="rad"))
    assert e["shortDesc"] == "A test value" and e["units"] == "rad"


def test_component_metadata_on_request() -> None:
    """MAVSDK MavlinkComponentMetadata::request_component asks MAV_CMD_REQUEST_MESSAGE(COMPONENT_METADATA) and
    receive_component_metadata takes uri + file_crc; PX4's streams/COMPONENT_METADATA.hpp answers it."""
    st = stack()
    try:
        s = st.socket()
        p = packer()
        st.send(s, [pack(p, p.heartbeat_encode(6, 8, 0, 0, 4)),
                    pack(p, p.command_long_encode(1, 1, 512, 0, mio.COMPONENT_METADATA_ID, 0, 0, 0, 0, 0, 0))])
        got = decode(list(until_quiet(s)))
        acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == 512]
        assert acks and acks[0].result == 0
        # pymavlink's dialect has no COMPONENT_METADATA: decode with ours
        raw = [m.get_msgbuf() for m in got if m.get_msgId() == mio.COMPONENT_METADATA_ID]
        msgs = [m for b in raw for m in mio.MavCodec(200, 190).decode(bytes(b))]
        assert len(msgs) == 1, [m.get_type() for m in got]
        md = metadata.served()
        assert msgs[0].uri == md.general_uri and msgs[0].file_crc == md.general_crc
    finally:
        st.close()
