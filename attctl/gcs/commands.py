"""COMMAND_LONG / COMMAND_INT: one handler per MAV_CMD, every command answered with a COMMAND_ACK.

Commands that change what the vehicle does go to the commander through the flight's
`VehiclePort` (arming, modes); stream commands go to the scheduler and the live
settings; unknown commands are answered MAV_RESULT_UNSUPPORTED.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

from attctl import mavlink_io as mio
from attctl.commander import decode_mode_numbers
from attctl.events import EventSink, Result, Severity
from attctl.gcs import services
from attctl.gcs.links import Peer
from attctl.gcs.params import ParamService
from attctl.gcs.streams import STREAM_BY_ID, StreamScheduler

MAV = mio.MAV


class VehiclePort(Protocol):
    """What the GCS side may ask of the vehicle (attctl.flight.Flight; the commander decides)."""

    def arm(self, now: float, arm: bool) -> Result: ...

    def set_mode(self, now: float, mode: str, why: str) -> Result: ...


class CommandHandler:
    """Dispatches COMMAND_LONG / COMMAND_INT by command id."""

    def __init__(self, vehicle: VehiclePort, send_stream: Callable[[float, str, Peer], None], params: ParamService,
                 scheduler: StreamScheduler, default_rates: Callable[[str], float], events: EventSink,
                 sysid: int) -> None:
        self.vehicle = vehicle
        self.send_stream = send_stream
        self.params = params
        self.scheduler = scheduler
        self.default_rates = default_rates
        self.events = events
        self.sysid = sysid
        self.table: dict[int, Callable[[float, Peer, list[float]], Result | None]] = {
            MAV.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            MAV.MAV_CMD_DO_SET_MODE: self._set_mode,
            MAV.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            MAV.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._autopilot_capabilities,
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
        if p[0] == 1.0:
            return self.vehicle.arm(now, True)
        if p[0] == 0.0:
            return self.vehicle.arm(now, False)
        return Result.DENIED

    def _set_mode(self, now: float, peer: Peer, p: list[float]) -> Result:
        mode = None
        if all(math.isfinite(v) for v in p[:3]) and int(p[0]) & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            mode = decode_mode_numbers(int(p[1]), int(p[2]))
        if mode is None:
            self.events.emit(now, f"Mode {p[1]:g}/{p[2]:g} not supported", Severity.WARNING)
            return Result.DENIED
        return self.vehicle.set_mode(now, mode, "command")

    def _set_message_interval(self, now: float, peer: Peer, p: list[float]) -> Result:
        msg_id, interval = p[0], p[1]
        name = STREAM_BY_ID.get(int(msg_id)) if math.isfinite(msg_id) else None
        if name is None or not math.isfinite(interval):
            return Result.DENIED
        if interval < 0:
            hz = 0.0
        elif interval == 0:
            hz = self.default_rates(name)
        else:
            hz = min(1e6 / interval, 1000.0)
        self.params.set_stream_rate(name, hz)
        self.scheduler.restart((name,), now)
        return Result.ACCEPTED

    def _request_message(self, now: float, peer: Peer, p: list[float]) -> Result | None:
        mid = int(p[0]) if math.isfinite(p[0]) else -1
        if mid in STREAM_BY_ID:
            self.ack(now, peer, MAV.MAV_CMD_REQUEST_MESSAGE, Result.ACCEPTED)
            self.send_stream(now, STREAM_BY_ID[mid], peer)
            return None
        if mid == MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.ack(now, peer, MAV.MAV_CMD_REQUEST_MESSAGE, Result.ACCEPTED)
            services.send_autopilot_version(now, peer, self.sysid)
            return None
        return Result.UNSUPPORTED

    def _autopilot_capabilities(self, now: float, peer: Peer, p: list[float]) -> None:
        self.ack(now, peer, MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, Result.ACCEPTED)
        services.send_autopilot_version(now, peer, self.sysid)
        return None
