"""Component metadata (mavlink.io services/component_information.html): the files a ground station downloads
over MAVLink FTP to describe our parameters, generated from the parameter table (attctl.params.table.PARAMS).

- `general.json` (COMP_METADATA_TYPE_GENERAL, schema component_metadata/general.schema.json): version 1 and one
  metadata type, the parameters (COMP_METADATA_TYPE_PARAMETER), with the URI and CRC of `parameter.json`, as
  PX4's src/lib/component_information/generate_component_general.py writes it.
- `parameter.json` (COMP_METADATA_TYPE_PARAMETER, schema component_metadata/parameter.schema.json): one entry
  per parameter: name, type "Float" (every PARAM_VALUE we send is MAV_PARAM_TYPE_REAL32), shortDesc, longDesc,
  units, min, max, increment, decimalPlaces (0 for integers), rebootRequired, readOnly, group, values /
  bitmask. `version` is 1: QGC's CompInfoParam::setJson (and CompInfoGeneral::setJson) drop a file whose
  version is not 1, as PX4's Tools/px4params/jsonout.py writes it, although the schema's newest revision asks
  for 3 (see docs/component_metadata.md).

COMPONENT_METADATA (397) carries `general.json`'s URI and CRC (`MetadataFiles.general_uri/general_crc`); the
FTP server (attctl.gcs.ftp) serves `MetadataFiles.files` and nothing else. CRCs are MAVLink's CRC32
(`mavlink_crc32`), as PX4's generate_crc.py and crc32part compute it. Pure: bytes in memory, no I/O.
"""

from __future__ import annotations

import functools
import json
import zlib
from dataclasses import dataclass
from importlib import resources
from typing import Any

from attctl.params.table import PARAMS, ParamSpec

GENERAL_FILE, PARAMETER_FILE = "general.json", "parameter.json"
#: MAVLink FTP URIs (mavlink.io services/ftp.html, "mftp://[;comp=<id>]<path>"), in PX4's form "mftp://<path>" (its
#: "mftp://etc/extras/component_general.json.xz"): MAVSDK's MavlinkComponentMetadata::uri_is_mavlinkftp downloads
#: "<path>", QGC's FTPManager::_parseURI "/<path>" (it keeps the scheme's last '/'); the FTP server takes both.
#: Without a component id, both download from the component that sent COMPONENT_METADATA.
URI_PREFIX = "mftp://"
COMP_METADATA_TYPE_GENERAL, COMP_METADATA_TYPE_PARAMETER = 0, 1
#: COMPONENT_METADATA.uri is char[100].
URI_MAX = 100
#: Parameter groups by name prefix (a GCS's parameter tree); the stream rates are ATC_SR_*.
_GROUPS = (("ATC_SR_", "Telemetry streams"), ("ATC_", "Attitude control"), ("CA_", "Control allocation"),
           ("MC_", "Multicopter"))


def mavlink_crc32(data: bytes, crc: int = 0) -> int:
    """MAVLink's CRC32 of `data` continuing from `crc`: the reflected CRC-32 (polynomial 0xEDB88320) with
    initial value 0 and no final inversion, as PX4's crc32part and generate_crc.py compute it (zlib's crc32
    inverts before and after: undone here)."""
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


def _group(name: str) -> str:
    return next((g for prefix, g in _GROUPS if name.startswith(prefix)), "Other")


def _short(spec: ParamSpec) -> str:
    """`spec.short`, else `doc` without its trailing ", unit" and capitalised."""
    if spec.short:
        return spec.short
    text = spec.doc
    if spec.units and text.endswith(f", {spec.units}"):
        text = text[: -len(spec.units) - 2]
    return text[:1].upper() + text[1:] if text else spec.name


def _number(v: float) -> float | int:
    return int(v) if float(v).is_integer() and abs(v) < 2**53 else float(v)


def parameter_entry(spec: ParamSpec) -> dict[str, Any]:
    """The parameter.json entry of `spec`."""
    entry: dict[str, Any] = {"name": spec.name, "type": "Float", "shortDesc": _short(spec),
                             "longDesc": spec.doc or _short(spec), "min": _number(spec.lo), "max": _number(spec.hi),
                             "rebootRequired": spec.reboot_required, "group": _group(spec.name)}
    if spec.units:
        entry["units"] = spec.units
    increment = spec.increment if spec.increment is not None else (1 if spec.integer else None)
    if increment is not None:
        entry["increment"] = _number(increment)
    if spec.integer:
        entry["decimalPlaces"] = 0
    if spec.readonly:
        entry["readOnly"] = True
    if spec.values:
        entry["values"] = [{"value": _number(v), "description": d} for v, d in spec.values]
    if spec.bitmask:
        entry["bitmask"] = [{"index": i, "description": d} for i, d in enumerate(spec.bitmask)]
    return entry


def _dump(doc: dict[str, Any]) -> bytes:
    return json.dumps(doc, ensure_ascii=False, separators=(",", ":")).encode("utf-8")


def parameter_json(params: tuple[ParamSpec, ...] = PARAMS) -> bytes:
    """parameter.json (UTF-8) for `params`."""
    return _dump({"version": 1, "parameters": [parameter_entry(p) for p in params]})


def general_json(parameter_bytes: bytes) -> bytes:
    """general.json (UTF-8) pointing at parameter.json (`parameter_bytes`, for its CRC)."""
    return _dump({"version": 1, "metadataTypes": [
        {"type": COMP_METADATA_TYPE_PARAMETER, "uri": uri(PARAMETER_FILE), "fileCrc": mavlink_crc32(parameter_bytes)}]})


def uri(name: str) -> str:
    """The MAVLink FTP URI of served file `name`."""
    return f"{URI_PREFIX}{name}"


@dataclass(frozen=True)
class MetadataFiles:
    """The served files (name without a leading '/' → bytes) and what COMPONENT_METADATA says of general.json."""

    files: dict[str, bytes]
    general_uri: str
    general_crc: int


def build(params: tuple[ParamSpec, ...] = PARAMS) -> MetadataFiles:
    """general.json and parameter.json for `params`."""
    param_bytes = parameter_json(params)
    general = general_json(param_bytes)
    general_uri = uri(GENERAL_FILE)
    if len(general_uri) >= URI_MAX:
        raise ValueError(f"general.json URI {general_uri!r} does not fit COMPONENT_METADATA.uri (char[{URI_MAX}])")
    return MetadataFiles({GENERAL_FILE: general, PARAMETER_FILE: param_bytes}, general_uri, mavlink_crc32(general))


@functools.cache
def served() -> MetadataFiles:
    """The daemon's metadata files (PARAMS is fixed at import: built once, on first use)."""
    return build()


def schema(name: str) -> dict[str, Any]:
    """MAVLink's schema for `name` ("general", "parameter"), vendored as package data in attctl/gcs/schemas."""
    path = resources.files("attctl.gcs").joinpath("schemas").joinpath(f"{name}.schema.json")
    doc: dict[str, Any] = json.loads(path.read_text("utf-8"))
    return doc
