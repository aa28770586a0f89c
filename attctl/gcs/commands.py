"""COMMAND_LONG / COMMAND_INT: one handler per MAV_CMD, every command answered with a COMMAND_ACK.

Commands that change what the vehicle does go to the commander through the flight's
`VehiclePort` (arming, modes); stream commands go to the scheduler and the live
settings; unknown commands are answered MAV_RESULT_UNSUPPORTED. Which commands a
broadcast (target_system 0) may carry is the receiver's check (PX4's rule).

Refusal notices are rate-limited (`attctl.gcs.notices.NoticeGate`: once a second per requested mode,
a few a second in all, as PX4's commander's printRejectMode). As PX4's mavlink_receiver / commander:
- ARM_DISARM: param1 1 arms, 0 disarms, anything else DENIED; param2 21196 is force-arm
  (named in the notices; it overrides none of our refusals, see `Commander.arm`).
- DO_SET_MODE: param1 must have MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and param2/param3 be
  integers 0…255 (else DENIED); they are PX4 main/sub numbers, and only ours are accepted
  (modes that are not ours: UNSUPPORTED with a STATUSTEXT naming the PX4 mode).
- SET_MESSAGE_INTERVAL: HEARTBEAT cannot be changed (FAILED, as PX4); an unknown message
  FAILED; from a stranger DENIED (it receives no streams: only the link's configured remote and
  its admitted peers do); interval −1 stops the stream, 0 gives it back its default (the ATC_SR_*
  parameter's rate), otherwise 1e6/interval Hz clamped to the stream's ATC_SR_* range. The rate is
  the requester's link's own (as PX4's streams are per mavlink instance): the other link keeps its
  rates, and the link's data rate still bounds what it sends. The requester gets the PARAM_VALUE of
  the stream's ATC_SR_* parameter as its link now reports it.
- GET_MESSAGE_INTERVAL → MESSAGE_INTERVAL (µs; −1 stopped, 0 not available) of the requester's link.
- REQUEST_MESSAGE: a stream message, AUTOPILOT_VERSION, PROTOCOL_VERSION or MESSAGE_INTERVAL
  (param2 = the message id); AVAILABLE_MODES (param2 0 = all our modes, else the mode's index 1…3; another
  index DENIED) and CURRENT_MODE (attctl.gcs.modes); REQUEST_PROTOCOL_VERSION and REQUEST_AUTOPILOT_CAPABILITIES;
  COMPONENT_METADATA (397): the MAVLink FTP URI and CRC32 of general.json (attctl.gcs.metadata), as PX4's
  streams/COMPONENT_METADATA.hpp answers it and MAVSDK's / QGC's component-metadata clients ask for it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

from attctl.control.commander import MODES, decode_mode_numbers, px4_mode_name
from attctl.control.events import EventSink, Result
from attctl.gcs import metadata, modes, services
from attctl.gcs.links import GcsLink, Peer
from attctl.gcs.notices import NoticeGate, fit
from attctl.gcs.params import STREAM_PARAM, ParamService
from attctl.gcs.streams import STREAM_BY_ID, STREAM_SPEC, StreamScheduler
from attctl.mavlink import codec as mio

MAV = mio.MAV
FORCE_ARM_MAGIC = 21196
MESSAGE_INTERVAL_ID = MAV.MAVLINK_MSG_ID_MESSAGE_INTERVAL
AVAILABLE_MODES_ID, CURRENT_MODE_ID = mio.AvailableModesMessage.id, mio.CurrentModeMessage.id


class VehiclePort(Protocol):
    """What the GCS side may ask of the vehicle (attctl.daemon.tick.Flight; the commander decides)."""

    def arm(self, now: float, arm: bool, forced: bool = False) -> Result: ...

    def set_mode(self, now: float, mode: str, why: str) -> Result: ...


#: What we fly, as a refusal names it.
OUR_MODES = "/".join(MODES)


def mode_refusal(name: str) -> str:
    """The STATUSTEXT refusing PX4 mode `name` (e.g. 'POSCTL', 'AUTO.RTL'): the mode in words and what we fly, in
    one STATUSTEXT; for the longest PX4 names only the mode (the list goes to the log: `mode_refusal_detail`)."""
    return fit(f"Mode {name} unsupported: {OUR_MODES}", f"{name} unsupported: {OUR_MODES}",
               f"Mode {name} unsupported")


def mode_refusal_detail(name: str) -> str:
    """The log line for a refused PX4 mode."""
    return f"mode {name} refused (MAV_RESULT_UNSUPPORTED): attctl flies {', '.join(MODES)} only"


def refuse_mode(gate: NoticeGate, events: EventSink, now: float, name: str) -> None:
    """Say that PX4 mode `name` is not ours (rate-limited per requested mode): one STATUSTEXT, and a log line with
    our modes only when the STATUSTEXT had no room for them (one log line per refusal either way)."""
    text = mode_refusal(name)
    gate.emit(events, now, "mode", name, text, detail=None if OUR_MODES in text else mode_refusal_detail(name))


def _int(v: float) -> int:
    return int(round(v)) if math.isfinite(v) and abs(v) < 2**31 else -1


class CommandHandler:
    """Dispatches COMMAND_LONG / COMMAND_INT by command id.

    It attaches `scheduler` to the GCS links (`params.links`: per-link rates and budgets, and the
    parameter transfers paced with the streams). `default_rates` is not consulted: a stream's default on
    a link is its ATC_SR_* parameter's rate."""

    def __init__(self, vehicle: VehiclePort, send_stream: Callable[[float, str, Peer], None], params: ParamService,
                 scheduler: StreamScheduler, default_rates: Callable[[str], float] | None, events: EventSink,
                 sysid: int) -> None:
        self.vehicle = vehicle
        self.send_stream = send_stream
        self.params = params
        self.scheduler = scheduler
        scheduler.attach(params.links, params.pump)
        self.events = events
        self.gate = NoticeGate()
        self.sysid = sysid
        #: ms since the daemon's start at monotonic `now` (COMPONENT_METADATA.time_boot_ms); the receiver sets it.
        self.uptime_ms: Callable[[float], int] = lambda now: 0
        self.table: dict[int, Callable[[float, Peer, list[float]], Result | None]] = {
            MAV.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            MAV.MAV_CMD_DO_SET_MODE: self._set_mode,
            MAV.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            MAV.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
            MAV.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._autopilot_capabilities,
            MAV.MAV_CMD_REQUEST_PROTOCOL_VERSION: self._protocol_version,
            MAV.MAV_CMD_PREFLIGHT_STORAGE: lambda now, peer, p: self.params.storage_command(now, p[0]),
        }

    def handle(self, now: float, peer: Peer, command: int, params: list[float]) -> None:
        """Run the handler of `command` (params 1–7) and acknowledge it."""
        fn = self.table.get(int(command))
        result = Result.UNSUPPORTED if fn is None else fn(now, peer, params)
        if result is not None:
            self.ack(now, peer, command, result)

    def ack(self, now: float, peer: Peer, command: int, result: Result) -> None:
        peer.reply(now, "command_ack", int(command), int(result), 0, 0, peer.system, peer.component)

    def _arm_disarm(self, now: float, peer: Peer, p: list[float]) -> Result:
        forced = _int(p[1]) == FORCE_ARM_MAGIC
        if p[0] == 1.0:
            return self.vehicle.arm(now, True, forced)
        if p[0] == 0.0:
            return self.vehicle.arm(now, False, forced)
        return Result.DENIED

    def _set_mode(self, now: float, peer: Peer, p: list[float]) -> Result:
        if not (all(math.isfinite(v) for v in p[:3]) and int(p[0]) & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            self.gate.emit(self.events, now, "mode", "bad", "DO_SET_MODE refused: bad flag or numbers",
                           detail="DO_SET_MODE refused: param1 needs MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and "
                                  "param1-3 must be finite")
            return Result.DENIED
        main, sub = _int(p[1]), _int(p[2])
        if not (0 <= main <= 255 and 0 <= sub <= 255 and p[1] == main and p[2] == sub):
            self.gate.emit(self.events, now, "mode", "bad", "DO_SET_MODE refused: modes are integers 0-255")
            return Result.DENIED
        mode = decode_mode_numbers(main, sub)
        if mode is None:
            name = px4_mode_name(main, sub)
            refuse_mode(self.gate, self.events, now, name)
            return Result.UNSUPPORTED
        return self.vehicle.set_mode(now, mode, "command")

    def _set_message_interval(self, now: float, peer: Peer, p: list[float]) -> Result | None:
        msg_id, interval = _int(p[0]), p[1]
        if msg_id == MAV.MAVLINK_MSG_ID_HEARTBEAT:
            self.gate.emit(self.events, now, "interval", "heartbeat", "HEARTBEAT rate cannot be changed by command")
            return Result.FAILED
        name = STREAM_BY_ID.get(msg_id)
        if name is None or not math.isfinite(interval):
            return Result.FAILED
        if not peer.admitted:
            peer.link.counters["interval_refused_not_peer"] += 1
            return Result.DENIED
        spec = STREAM_SPEC[name]
        overrides = peer.link.schedule.overrides
        if interval < 0:
            overrides[name] = 0.0
        elif interval == 0:
            overrides.pop(name, None)
        else:
            overrides[name] = min(max(1e6 / interval, spec.min_hz), spec.max_hz)
        self.ack(now, peer, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, Result.ACCEPTED)  # then the parameter's value
        self.params.reply_value(now, peer, STREAM_PARAM[name])
        self.scheduler.restart((name,), now, peer.link)
        return None

    def interval_us(self, link: GcsLink, msg_id: int) -> int:
        """MESSAGE_INTERVAL.interval_us of a message on `link`: its period, −1 when stopped, 0 when not
        available."""
        name = STREAM_BY_ID.get(msg_id)
        if name is None:
            return 0
        hz = link.schedule.rate(name, self.params.live.streams)
        return int(round(1e6 / hz)) if hz > 0 else -1

    def _get_message_interval(self, now: float, peer: Peer, p: list[float]) -> None:
        mid = _int(p[0])
        self.ack(now, peer, MAV.MAV_CMD_GET_MESSAGE_INTERVAL, Result.ACCEPTED)
        peer.reply(now, "message_interval", max(0, min(mid, 65535)), self.interval_us(peer.link, mid))
        return None

    def _request_message(self, now: float, peer: Peer, p: list[float]) -> Result | None:
        mid = _int(p[0])
        if mid in STREAM_BY_ID:
            self.ack(now, peer, MAV.MAV_CMD_REQUEST_MESSAGE, Result.ACCEPTED)
            self.send_stream(now, STREAM_BY_ID[mid], peer)
            return None
        if mid == MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_capabilities(now, peer, p, MAV.MAV_CMD_REQUEST_MESSAGE)
        if mid == mio.PROTOCOL_VERSION_ID:
            return self._protocol_version(now, peer, p, MAV.MAV_CMD_REQUEST_MESSAGE)
        if mid == AVAILABLE_MODES_ID:  # param2: 0 = every mode, else the mode's index (1-based)
            index = _int(p[1])
            wanted = range(1, len(modes.MODE_LIST) + 1) if index == 0 else (index,)
            replies = [modes.available_modes(i) for i in wanted]
            if any(r is None for r in replies):
                return Result.DENIED  # an index we do not have
            self.ack(now, peer, MAV.MAV_CMD_REQUEST_MESSAGE, Result.ACCEPTED)
            for args in replies:
                peer.reply(now, "available_modes", *args)
            return None
        if mid == CURRENT_MODE_ID:
            self.ack(now, peer, MAV.MAV_CMD_REQUEST_MESSAGE, Result.ACCEPTED)
            self.send_stream(now, "current_mode", peer)
            return None
        if mid == mio.COMPONENT_METADATA_ID:
            self.ack(now, peer, MAV.MAV_CMD_REQUEST_MESSAGE, Result.ACCEPTED)
            md = metadata.served()
            peer.reply(now, "component_metadata", self.uptime_ms(now) % 2**32, md.general_crc, md.general_uri.encode())
            return None
        if mid == MESSAGE_INTERVAL_ID:
            self.ack(now, peer, MAV.MAV_CMD_REQUEST_MESSAGE, Result.ACCEPTED)
            asked = _int(p[1])
            peer.reply(now, "message_interval", max(0, min(asked, 65535)), self.interval_us(peer.link, asked))
            return None
        return Result.UNSUPPORTED

    def _autopilot_capabilities(self, now: float, peer: Peer, p: list[float],
                                command: int = MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) -> None:
        self.ack(now, peer, command, Result.ACCEPTED)
        services.send_autopilot_version(now, peer, self.sysid)
        return None

    def _protocol_version(self, now: float, peer: Peer, p: list[float],
                          command: int = MAV.MAV_CMD_REQUEST_PROTOCOL_VERSION) -> None:
        self.ack(now, peer, command, Result.ACCEPTED)
        services.send_protocol_version(now, peer)
        return None
