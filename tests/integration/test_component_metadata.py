"""Component metadata from a running daemon, read by the real clients: MAVSDK's component_metadata and ftp
plugins (the bundled C++ library, in process) and pymavlink's mavftp. The daemon runs without a SITL (the GCS
protocol only), as the conformance tests run it."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

import pytest
from testkit import Harness, recv

from attctl import procs
from attctl.gcs import metadata
from attctl.mavlink import codec as mio

FILES = metadata.served().files
REQ_MSG = 512


def _daemon(harness: Harness):
    m = harness.gcs()
    d = harness.daemon(procs.port_of(harness.udp_socket()), m)
    assert m.wait_heartbeat(timeout=15), d.text()[-1500:]
    return d, m


def test_mavsdk_reads_our_parameter_metadata(tmp_path: Path, harness: Harness,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """MAVSDK cpp/src/mavsdk/core/mavlink_component_metadata.cpp: request_component (REQUEST_MESSAGE
    COMPONENT_METADATA), receive_component_metadata (uri, file_crc), retrieve_metadata → uri_is_mavlinkftp →
    MavlinkFtpClient::download_async with burst (download_burst_continue), parse_component_metadata_general
    (version 1, metadataTypes), then the parameter file; MetadataUpdate PARAMETER carries its JSON. HOME is a
    fresh directory: MAVSDK caches files by CRC under ~/.cache/mavsdk (get_cache_directory), and a cached copy
    would hide the download."""
    pytest.importorskip("mavsdk")
    jsonschema = pytest.importorskip("jsonschema")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.component_metadata import ComponentMetadataAsync, MetadataType

    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    d, _ = _daemon(harness)

    async def session() -> dict[int, str]:
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            await sdk.add_any_connection(f"udpout://127.0.0.1:{d.ready['offboard_local_port']}")
            drone = await sdk.first_autopilot(timeout_s=30.0)
            assert drone is not None
            cm = ComponentMetadataAsync(drone)
            await cm.request_autopilot_component()
            got: dict[int, str] = {}
            async for update in cm.subscribe_metadata_available():
                if update.type == MetadataType.ALL_COMPLETED:
                    break
                got[int(update.type)] = update.json_metadata
            return got

    got = asyncio.run(asyncio.wait_for(session(), 120))
    assert set(got) == {int(MetadataType.PARAMETER)}, d.text()[-1500:]
    doc = json.loads(got[int(MetadataType.PARAMETER)])
    assert doc == json.loads(FILES["parameter.json"])
    # "version": 1 for QGC, the schema wants 3: the one deviation (tests/unit/gcs/test_metadata.py)
    jsonschema.validate({**doc, "version": 3}, metadata.schema("parameter"))
    k1 = next(p for p in doc["parameters"] if p["name"] == "ATC_K1")
    assert k1["units"] == "1/s" and k1["shortDesc"] and (k1["min"], k1["max"]) == (1e-3, 1000)


def test_mavsdk_ftp_plugin_reads_lists_and_cannot_write(tmp_path: Path, harness: Harness) -> None:
    """MAVSDK cpp/src/mavsdk/plugins/ftp/ftp_impl.cpp over MavlinkFtpClient: download (burst and plain
    ReadFile, download_continue), list_directory (CMD_LIST_DIRECTORY_WITH_TIME, then the fallback to
    CMD_LIST_DIRECTORY on ERR_UNKOWN_COMMAND), are_files_identical (CMD_CALC_FILE_CRC32), and remove_file /
    create_directory refused (the server is read-only)."""
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.ftp import FtpAsync, FtpError

    d, _ = _daemon(harness)
    out = tmp_path / "dl"
    out.mkdir()

    async def session() -> tuple[dict[str, int], bool, list[str]]:
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            await sdk.add_any_connection(f"udpout://127.0.0.1:{d.ready['offboard_local_port']}")
            drone = await sdk.first_autopilot(timeout_s=30.0)
            assert drone is not None
            f = FtpAsync(drone)
            for name, burst in (("parameter.json", True), ("general.json", False)):
                async for _result, _progress in f.download(f"/{name}", str(out), burst):
                    pass
            listing = await f.list_directory("/")
            same = await f.are_files_identical(str(out / "general.json"), "/general.json")
            refused = []
            for call in (lambda: f.remove_file("/general.json"), lambda: f.create_directory("/x")):
                try:
                    await call()
                except FtpError as exc:
                    refused.append(str(exc))
            return {e.name: e.size_bytes for e in listing.entries}, same, refused

    listed, same, refused = asyncio.run(asyncio.wait_for(session(), 120))
    for name in FILES:
        assert (out / name).read_bytes() == FILES[name], name
    assert listed == {name: len(data) for name, data in FILES.items()}, listed
    assert same is True
    assert len(refused) == 2, refused


def _register_component_metadata(m) -> None:
    """pymavlink 2.4.50's dialects lack COMPONENT_METADATA (397): give the client's dialect attctl's definition
    (common.xml's), as a client built from the current message set has it."""
    sys.modules[type(m.mav).__module__].mavlink_map[mio.COMPONENT_METADATA_ID] = mio.ComponentMetadataMessage


def test_pymavlink_mavftp_downloads_what_component_metadata_names(tmp_path: Path, harness: Harness) -> None:
    """pymavlink/mavftp.py: MAVFTP.__init__ (ResetSessions), cmd_get + process_ftp_reply (OpenFileRO,
    __handle_burst_read: burst_complete / NAK EOF, __check_read_finished, __terminate_session), cmd_list,
    cmd_crc and cmd_rm (refused: FileProtected). The CRCs chain as QGC's ComponentInformationManager and MAVSDK
    use them: COMPONENT_METADATA.file_crc is general.json's, whose fileCrc is parameter.json's."""
    from pymavlink import mavftp

    d, m = _daemon(harness)
    _register_component_metadata(m)
    m.mav.command_long_send(1, 1, REQ_MSG, 0, mio.COMPONENT_METADATA_ID, 0, 0, 0, 0, 0, 0)
    cm = recv(m, "COMPONENT_METADATA", 5)
    assert cm is not None and cm.uri == "mftp://general.json"
    client = mavftp.MAVFTP(m, 1, 1)
    got = {}
    for name in ("general.json", "parameter.json"):
        local = tmp_path / name
        assert client.cmd_get([f"/{name}", str(local)]).error_code == mavftp.FtpError.Success
        ret = client.process_ftp_reply("get", timeout=60)
        assert ret.error_code == mavftp.FtpError.Success, (name, ret.error_code, d.text()[-1500:])
        got[name] = local.read_bytes()
    assert got == FILES
    assert metadata.mavlink_crc32(got["general.json"]) == cm.file_crc
    assert json.loads(got["general.json"])["metadataTypes"][0]["fileCrc"] == metadata.mavlink_crc32(
        got["parameter.json"])
    assert client.cmd_list(["/"]).error_code == mavftp.FtpError.Success
    assert sorted(e.name for e in client.list_result) == sorted(FILES)
    assert client.cmd_rm(["/general.json"]).error_code == mavftp.FtpError.FileProtected
