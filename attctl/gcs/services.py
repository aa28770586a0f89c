"""Small MAVLink sub-protocols a ground station expects answered (PX4's mavlink_ftp / mavlink_timesync /
mission manager counterparts, reduced to what attctl offers).

- FTP (PX4's mavlink_ftp.cpp checks, the mavlink.io FTP protocol): a request for another system or
  component is ignored; the rest goes to the read-only server of the component-metadata files
  (attctl.gcs.ftp: opcode 0 ACKed, ACK/NAK frames never answered, reads of general.json / parameter.json,
  every write refused).
- TIMESYNC: a request (tc1 = 0) is answered with our time in ns on the clock that time_boot_ms and
  time_usec count (the daemon's start), as PX4 answers on its boot clock.
- Missions: MISSION_REQUEST_LIST is answered with a count of 0; an upload (MISSION_COUNT) or
  MISSION_CLEAR_ALL with MISSION_ACK MAV_MISSION_UNSUPPORTED for that mission type, so ground stations
  stop at once instead of retrying until they time out.
- AUTOPILOT_VERSION: capabilities (MAVLink 2, float parameters encoded C-cast — every PARAM_VALUE is
  MAV_PARAM_TYPE_REAL32 sent as its float —, SET_ATTITUDE_TARGET, COMMAND_INT, FTP (the read-only metadata
  server): what we do, no missions);
  flight_sw_version the PX4 release whose MAVLink behaviour attctl follows (`PX4_RELEASE`), middleware_sw_version
  attctl's own version, both as major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL.
  PROTOCOL_VERSION: MAVLink 2 (200), from 1 (100).
"""

from __future__ import annotations

from attctl import __version__
from attctl.gcs import ftp
from attctl.gcs.links import Peer
from attctl.mavlink import codec as mio

MAV = mio.MAV

FTP_ACK, FTP_NAK = ftp.ACK, ftp.NAK
CAPABILITIES = (MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | MAV.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | MAV.MAV_PROTOCOL_CAPABILITY_FTP)
#: FIRMWARE_VERSION_TYPE_OFFICIAL, the low byte of a version (PX4's `version_tag_to_number`).
FIRMWARE_VERSION_TYPE_OFFICIAL = 0xFF
#: The PX4 release whose MAVLink behaviour attctl follows (modes, flags, streams, COM_OF_LOSS_T).
PX4_RELEASE = (1, 15, 4)


def encode_version(major: int, minor: int, patch: int) -> int:
    """A version as AUTOPILOT_VERSION carries it: major << 24 | minor << 16 | patch << 8 | type (official),
    as QGC's PX4FirmwarePlugin::_handleAutopilotVersion decodes it."""
    return (major << 24) | (minor << 16) | (patch << 8) | FIRMWARE_VERSION_TYPE_OFFICIAL


def _own_version() -> tuple[int, int, int]:
    parts = [int(p) if p.isdigit() else 0 for p in __version__.split(".")[:3]] + [0, 0, 0]
    return parts[0], parts[1], parts[2]


#: flight_sw_version: PX4_RELEASE (QGC warns below PX4 1.4.1 and reads the version from here);
#: middleware_sw_version: attctl's own version.
FLIGHT_SW_VERSION = encode_version(*PX4_RELEASE)
MIDDLEWARE_SW_VERSION = encode_version(*_own_version())
PROTOCOL_VERSION = (200, 100, 200)  # version, min_version, max_version (MAVLink 2, from MAVLink 1)


def on_ftp(now: float, peer: Peer, target_system: int, target_component: int, payload: bytes,
           sysid: int, compid: int, server: ftp.FtpServer) -> bool:
    """Answer one FILE_TRANSFER_PROTOCOL frame with `server`; False when it was not for us (ignored)."""
    if target_system not in (0, sysid) or target_component not in (0, compid):
        return False
    server.handle(now, peer, bytes(payload))
    return True


def on_timesync(now: float, peer: Peer, tc1: int, ts1: int, our_time_ns: int) -> None:
    if tc1 == 0:  # a request: answer with our time (ns since the daemon's start)
        peer.reply(now, "timesync", our_time_ns, ts1)


def on_mission_request_list(now: float, peer: Peer, mission_type: int) -> None:
    peer.reply(now, "mission_count", peer.system, peer.component, 0, mission_type)


def on_mission_unsupported(now: float, peer: Peer, mission_type: int) -> None:
    """MISSION_COUNT (an upload) or MISSION_CLEAR_ALL: attctl flies no missions."""
    peer.reply(now, "mission_ack", peer.system, peer.component, MAV.MAV_MISSION_UNSUPPORTED, mission_type)


def send_autopilot_version(now: float, peer: Peer, sysid: int) -> None:
    peer.reply(now, "autopilot_version", CAPABILITIES, FLIGHT_SW_VERSION, MIDDLEWARE_SW_VERSION, 0, 0, bytes(8),
               bytes(8), bytes(8), 0, 0, sysid)


def send_protocol_version(now: float, peer: Peer) -> None:
    peer.reply(now, "protocol_version", *PROTOCOL_VERSION, bytes(8), bytes(8))


STATUSTEXT_LEN = 50
STATUSTEXT_MAX_CHUNKS = 8


def statustext_chunks(text: str, chunk_id: int) -> list[tuple[bytes, int, int]]:
    """STATUSTEXT (text, id, chunk_seq) for `text`, as the STATUSTEXT definition chunks a long text: one
    message with id 0 when the UTF-8 text fits in 50 bytes; else chunks of at most 50 bytes, cut only
    between characters, sharing `chunk_id` (1…65535), the last one shorter than 50 bytes (an empty one
    is added when needed: a NUL ends the text). At most STATUSTEXT_MAX_CHUNKS chunks (longer text is cut)."""
    raw = text.encode("utf-8")
    if len(raw) <= STATUSTEXT_LEN:
        return [(raw, 0, 0)]
    chunks: list[bytes] = []
    rest = text
    while rest and len(chunks) < STATUSTEXT_MAX_CHUNKS:
        part, used = b"", 0
        for ch in rest:
            b = ch.encode("utf-8")
            if len(part) + len(b) > STATUSTEXT_LEN:
                break
            part += b
            used += 1
        chunks.append(part)
        rest = rest[used:]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    cid = (chunk_id - 1) % 65535 + 1
    return [(c, cid, i) for i, c in enumerate(chunks)]
