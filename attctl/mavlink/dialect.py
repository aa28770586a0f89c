"""The MAVLink dialect attctl speaks: pymavlink's common dialect (`MAV`, for constants) and what a PX4-like vehicle
needs that it lacks — PROTOCOL_VERSION, SET_ATTITUDE_TARGET's `thrust_body`, a byte-wise uint32 PARAM_VALUE
(PX4's `_HASH_CHECK`), the standard-modes messages, COMPONENT_METADATA — registered with the dialect when this
module is imported, so that `attctl.mavlink.codec.MavCodec` encodes and decodes them like any other. Re-exported by
attctl.mavlink.codec (the names the rest of attctl uses).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.dialects.v20 import development as _development

#: The dialect module, for constants (mavlink.MAV_CMD_..., mavlink.MAV_RESULT_...).
MAV = mavlink
MAVLinkMessage = mavlink.MAVLink_message


# --- dialect additions ---------------------------------------------------------
# pymavlink's bundled common dialect lacks two things a PX4-like vehicle must speak:
# PROTOCOL_VERSION (id 300; QGC and MAVSDK ask for it with MAV_CMD_REQUEST_MESSAGE and
# MAV_CMD_REQUEST_PROTOCOL_VERSION, and QGC stays on MAVLink 1 without an answer) and the
# `thrust_body` extension of SET_ATTITUDE_TARGET (ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET).
# Both are defined here as the mavlink.io common.xml defines them and registered with the
# dialect, so `decode()` and `encode("protocol_version", ...)` handle them like any other.

PROTOCOL_VERSION_ID = 300
ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET = 32


#: HEARTBEAT.type by rotor count (MAV_TYPE: a tricopter, quadrotor, hexarotor, octorotor; others generic).
_ROTOR_TYPES = {3: mavlink.MAV_TYPE_TRICOPTER, 4: mavlink.MAV_TYPE_QUADROTOR, 6: mavlink.MAV_TYPE_HEXAROTOR,
                8: mavlink.MAV_TYPE_OCTOROTOR}


def vehicle_type(n_rotors: int) -> int:
    """The MAV_TYPE a HEARTBEAT gives a multirotor of `n_rotors` rotors (ground stations pick icons and
    mixers from it): MAV_TYPE_QUADROTOR for 4, HEXAROTOR for 6, ...; MAV_TYPE_GENERIC_MULTIROTOR otherwise."""
    return _ROTOR_TYPES.get(n_rotors, mavlink.MAV_TYPE_GENERIC_MULTIROTOR)


class ProtocolVersionMessage(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (300): version, min_version, max_version (uint16), spec_version_hash and
    library_version_hash (uint8[8])."""

    id = PROTOCOL_VERSION_ID
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {}
    native_format = bytearray(b"<HHHBB")
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int, min_version: int, max_version: int, spec_version_hash: Any,
                 library_version_hash: Any) -> None:
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field, self._instance_offset = None, -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = list(spec_version_hash)
        self.library_version_hash = list(library_version_hash)

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(
            self.version, self.min_version, self.max_version, *self.spec_version_hash, *self.library_version_hash),
            force_mavlink1=force_mavlink1)


_SAT = mavlink.MAVLink_set_attitude_target_message


class SetAttitudeTargetMessage(_SAT):
    """SET_ATTITUDE_TARGET (82) with its MAVLink 2 extension `thrust_body` (float[3], body FRD, normalised)."""

    fieldnames = [*_SAT.fieldnames, "thrust_body"]
    ordered_fieldnames = [*_SAT.ordered_fieldnames, "thrust_body"]
    fieldtypes = [*_SAT.fieldtypes, "float"]
    native_format = bytearray(bytes(_SAT.native_format) + b"f")
    orders = [*_SAT.orders, len(_SAT.orders)]
    lengths = [*_SAT.lengths, 3]
    array_lengths = [*_SAT.array_lengths, 3]
    unpacker = struct.Struct(_SAT.unpacker.format + "3f")

    def __init__(self, time_boot_ms: int, target_system: int, target_component: int, type_mask: int, q: Any,
                 body_roll_rate: float, body_pitch_rate: float, body_yaw_rate: float, thrust: float,
                 thrust_body: Any = (0.0, 0.0, 0.0)) -> None:
        super().__init__(time_boot_ms, target_system, target_component, type_mask, q, body_roll_rate,
                         body_pitch_rate, body_yaw_rate, thrust)
        self._fieldnames = self.fieldnames
        self.thrust_body = list(thrust_body)

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(
            self.time_boot_ms, *self.q, self.body_roll_rate, self.body_pitch_rate, self.body_yaw_rate, self.thrust,
            self.target_system, self.target_component, self.type_mask, *self.thrust_body),
            force_mavlink1=force_mavlink1)


_PV = mavlink.MAVLink_param_value_message


class ParamValueUint32Message(_PV):
    """PARAM_VALUE (22) whose value is the 4 bytes of a uint32 (MAV_PARAM_TYPE_UINT32, byte-wise as PX4's
    `memcpy`), not a float: PX4's `_HASH_CHECK`. A float field would quiet a hash whose bytes are a signalling NaN."""

    def __init__(self, param_id: bytes, value_u32: int, param_type: int, param_count: int, param_index: int) -> None:
        super().__init__(param_id, 0.0, param_type, param_count, param_index)
        self.value_u32 = int(value_u32) & 0xFFFFFFFF

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, _PARAM_VALUE_U32.pack(
            self.value_u32, self.param_count, self.param_index, self._param_id_raw, self.param_type),
            force_mavlink1=force_mavlink1)


_PARAM_VALUE_U32 = struct.Struct("<IHH16sB")


#: The standard-modes messages (mavlink.io services/standard_modes; common.xml since 2024), which this pymavlink's
#: common dialect lacks and its development dialect defines as common.xml does (same fields, CRC extra 134 / 193):
#: AVAILABLE_MODES (435), CURRENT_MODE (436), AVAILABLE_MODES_MONITOR (437).
AvailableModesMessage = _development.MAVLink_available_modes_message
CurrentModeMessage = _development.MAVLink_current_mode_message
AvailableModesMonitorMessage = _development.MAVLink_available_modes_monitor_message
STANDARD_MODES_MESSAGES = {"available_modes": AvailableModesMessage, "current_mode": CurrentModeMessage,
                           "available_modes_monitor": AvailableModesMonitorMessage}


def _register_standard_modes() -> None:
    for name, cls in STANDARD_MODES_MESSAGES.items():
        mavlink.mavlink_map[cls.id] = cls
        setattr(mavlink, f"MAVLink_{name}_message", cls)
        setattr(mavlink, f"MAVLINK_MSG_ID_{name.upper()}", cls.id)
        setattr(mavlink.MAVLink, f"{name}_encode", lambda self, *a, _cls=cls: _cls(*a))
    for const in ("MAV_MODE_PROPERTY_ADVANCED", "MAV_MODE_PROPERTY_NOT_USER_SELECTABLE"):
        setattr(mavlink, const, getattr(_development, const))


#: COMPONENT_METADATA (397; mavlink.io services/component_information), which this pymavlink's dialects lack:
#: the MAVLink FTP URI and CRC32 of the component's general metadata file (common.xml; CRC extra 182).
COMPONENT_METADATA_ID = 397


class ComponentMetadataMessage(mavlink.MAVLink_message):
    """COMPONENT_METADATA (397): time_boot_ms (uint32, ms), file_crc (uint32), uri (char[100])."""

    id = COMPONENT_METADATA_ID
    msgname = "COMPONENT_METADATA"
    fieldnames = ["time_boot_ms", "file_crc", "uri"]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint32_t", "uint32_t", "char"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {"time_boot_ms": "ms"}
    native_format = bytearray(b"<IIc")
    orders = [0, 1, 2]
    lengths = [1, 1, 1]
    array_lengths = [0, 0, 100]
    crc_extra = 182
    unpacker = struct.Struct("<II100s")
    instance_field = None
    instance_offset = -1

    def __init__(self, time_boot_ms: int, file_crc: int, uri: bytes) -> None:
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field, self._instance_offset = None, -1
        self.time_boot_ms, self.file_crc = time_boot_ms, file_crc
        self._uri_raw = bytes(uri)
        self.uri = self._uri_raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(self.time_boot_ms, self.file_crc, self._uri_raw),
                          force_mavlink1=force_mavlink1)


def _register_component_metadata() -> None:
    mavlink.mavlink_map[COMPONENT_METADATA_ID] = ComponentMetadataMessage
    mavlink.MAVLINK_MSG_ID_COMPONENT_METADATA = COMPONENT_METADATA_ID
    mavlink.MAVLink_component_metadata_message = ComponentMetadataMessage
    mavlink.MAVLink.component_metadata_encode = lambda self, *a: ComponentMetadataMessage(*a)


def _register_dialect_additions() -> None:
    _register_standard_modes()
    _register_component_metadata()
    mavlink.mavlink_map[PROTOCOL_VERSION_ID] = ProtocolVersionMessage
    mavlink.mavlink_map[mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET] = SetAttitudeTargetMessage
    mavlink.MAVLink.protocol_version_encode = lambda self, *a: ProtocolVersionMessage(*a)
    mavlink.MAVLink.param_value_uint32_encode = lambda self, *a: ParamValueUint32Message(*a)
    mavlink.MAVLink.set_attitude_target_encode = lambda self, *a, **k: SetAttitudeTargetMessage(*a, **k)
    mavlink.MAVLINK_MSG_ID_PROTOCOL_VERSION = PROTOCOL_VERSION_ID


_register_dialect_additions()
