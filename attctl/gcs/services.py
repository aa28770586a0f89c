"""Small MAVLink sub-protocols a ground station expects answered (PX4's mavlink_ftp / mavlink_timesync /
mission manager counterparts, reduced to what attctl offers).

- FTP: every request gets a NAK (UnknownCommand), so ground stations fall back to the
  parameter protocol at once instead of waiting for a timeout.
- TIMESYNC: a request (tc1 = 0) is answered with our time in ns, as PX4 does.
- Missions: MISSION_REQUEST_LIST is answered with a count of 0 (no missions here).
- AUTOPILOT_VERSION: capabilities (MAVLink 2, float params, SET_ATTITUDE_TARGET, COMMAND_INT).
"""

from __future__ import annotations

from attctl import mavlink_io as mio
from attctl.gcs.links import Peer

MAV = mio.MAV

FTP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 7
CAPABILITIES = (MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | MAV.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
FLIGHT_SW_VERSION = 0x00010000


def ftp_nak(payload: bytes) -> bytes:
    """The 251-byte FTP NAK payload answering request `payload` (seq + 1, same session, its opcode)."""
    pl = bytes(payload)
    seq = int.from_bytes(pl[0:2], "little") if len(pl) >= 2 else 0
    nak = bytearray(251)
    nak[0:2] = ((seq + 1) % 65536).to_bytes(2, "little")
    nak[2] = pl[2] if len(pl) > 2 else 0  # session
    nak[3] = FTP_NAK
    nak[4] = 1  # size of the data: one error byte
    nak[5] = pl[3] if len(pl) > 3 else 0  # the request's opcode
    nak[12] = FTP_ERR_UNKNOWN_COMMAND
    return bytes(nak)


def on_ftp(now: float, peer: Peer, payload: bytes) -> None:
    peer.reply(now, "file_transfer_protocol", 0, peer.system, peer.component, ftp_nak(payload))


def on_timesync(now: float, peer: Peer, tc1: int, ts1: int, our_time_ns: int) -> None:
    if tc1 == 0:  # a request: answer with our time (ns)
        peer.reply(now, "timesync", our_time_ns, ts1)


def on_mission_request_list(now: float, peer: Peer, mission_type: int) -> None:
    peer.reply(now, "mission_count", peer.system, peer.component, 0, mission_type)


def send_autopilot_version(now: float, peer: Peer, sysid: int) -> None:
    peer.reply(now, "autopilot_version", CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, bytes(8), bytes(8), bytes(8),
               0, 0, sysid)
