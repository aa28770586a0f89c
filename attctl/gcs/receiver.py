"""The MAVLink receiver of the GCS links: one handler per message type (PX4's mavlink_receiver.cpp).

`GcsReceiver.handle(now, until)` drains both GCS links in small batches until `until`
(monotonic s) or until they are empty, so that a flood cannot starve the control tick;
each datagram is decoded, recorded, checked (signing, target ids) and dispatched by
message type through `table`. A hostile message never stops the loop: a handler that
raises is counted, logged and answered with a STATUSTEXT. Replies go to the sender's
system/component; target component 0 or ours is accepted.
"""

from __future__ import annotations

import struct
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from attctl.control.commander import decode_custom_mode
from attctl.control.events import EventSink, Severity
from attctl.gcs import services
from attctl.gcs.commands import CommandHandler
from attctl.gcs.links import GcsLink, GcsLinks, Peer
from attctl.gcs.params import ParamService
from attctl.mavlink import codec as mio

#: Messages that change what the vehicle does: a refusal of one of these unsigned is said in a STATUSTEXT.
PROTECTED = frozenset({"SET_ATTITUDE_TARGET", "COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "SET_MODE"})
#: With signing on, the only messages handled unsigned (link liveness; PX4 also lets RADIO_STATUS through):
#: their sender still does not become a peer. Everything else unsigned, wrongly signed, replayed or stale is
#: refused and counted: no reply, no broadcast to its sender. Telemetry still flows to the configured
#: ground-station and offboard addresses and to signed peers.
ACCEPT_UNSIGNED = frozenset({"HEARTBEAT", "RADIO_STATUS"})
#: Commands accepted with target_system 0 (broadcast), as PX4's MavlinkReceiver::evaluate_target_ok does;
#: every other command must name our system id (and our component or 0).
BROADCAST_COMMANDS = frozenset({mio.MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                mio.MAV.MAV_CMD_REQUEST_PROTOCOL_VERSION})
BATCH = 8
#: What a handler may raise on hostile field contents: the message is refused and counted. Anything else
#: is a bug and propagates (the service stops safely: rotors to zero, exit 1).
INPUT_ERRORS = (ValueError, TypeError, AttributeError, OverflowError, IndexError, KeyError, UnicodeError,
                struct.error)

Handler = Callable[[float, Peer, Any], None]


class GcsReceiver:
    """Decodes and dispatches GCS traffic; `on_setpoint(now, msg)` and `on_set_mode(now, mode)` are the
    service's, `commands` and `params` the sub-protocol handlers."""

    def __init__(self, links: GcsLinks, sysid: int, compid: int, commands: CommandHandler, params: ParamService,
                 events: EventSink, on_setpoint: Handler, on_set_mode: Callable[[float, str], object],
                 time_ns: Callable[[float], int], tap: Callable[[bytes], None] | None,
                 log: Callable[[str], None], clock: Callable[[], float] = time.monotonic) -> None:
        self.links = links
        self.sysid, self.compid = sysid, compid
        self.commands = commands
        self.params = params
        self.events = events
        self.on_setpoint = on_setpoint
        self.on_set_mode = on_set_mode
        self.time_ns = time_ns
        self.tap = tap
        self.log = log
        self.clock = clock
        self.counters: Counter[str] = Counter()
        self.heard: dict[str, float] = {}
        # message type → (handler, needs target_system/target_component to be us)
        self.table: dict[str, tuple[Handler, bool]] = {
            "HEARTBEAT": (self._heartbeat, False),
            "SET_ATTITUDE_TARGET": (self.on_setpoint, True),
            "COMMAND_LONG": (self._command, True),
            "COMMAND_INT": (self._command, True),
            "PARAM_REQUEST_LIST": (lambda now, peer, m: params.on_request_list(now, peer), True),
            "PARAM_REQUEST_READ": (lambda now, peer, m: params.on_request_read(now, peer, m.param_id,
                                                                               m.param_index), True),
            "PARAM_SET": (lambda now, peer, m: params.on_set(now, peer, m.param_id, m.param_value), True),
            "FILE_TRANSFER_PROTOCOL": (self._ftp, False),
            "SET_MODE": (self._set_mode, False),
            "MISSION_REQUEST_LIST": (lambda now, peer, m: services.on_mission_request_list(
                now, peer, getattr(m, "mission_type", 0)), True),
            "MISSION_COUNT": (lambda now, peer, m: services.on_mission_unsupported(
                now, peer, getattr(m, "mission_type", 0)), True),
            "MISSION_CLEAR_ALL": (lambda now, peer, m: services.on_mission_unsupported(
                now, peer, getattr(m, "mission_type", 0)), True),
            "TIMESYNC": (lambda now, peer, m: services.on_timesync(now, peer, m.tc1, m.ts1, self.time_ns(now)),
                         False),
            "REQUEST_DATA_STREAM": (lambda now, peer, m: None, False),  # ArduPilot-style: our rates are fixed
        }
        # those whose wrong target is counted (the others are ignored silently, as before)
        self._count_wrong_target = frozenset({"SET_ATTITUDE_TARGET", "COMMAND_LONG", "COMMAND_INT", "PARAM_SET"})

    def handle(self, now: float, until: float) -> None:
        """Handle GCS traffic in batches until `until` (monotonic s) or the sockets are empty."""
        busy = True
        while busy:
            busy = False
            for link in self.links:
                assert link.udp is not None
                batch = link.udp.recv(now, BATCH)
                busy = busy or len(batch) == BATCH
                self._handle_batch(link, batch, now)
            if self.clock() >= until:
                if busy:
                    self.counters["gcs_deferred"] += 1
                return

    def _handle_batch(self, link: GcsLink, batch: list[tuple[bytes, tuple]], now: float) -> None:
        for data, addr in batch:
            msgs = link.codec.decode(data)
            if not msgs:
                self.counters["gcs_malformed"] += 1
            for m in msgs:
                if self.tap is not None:
                    self.tap(bytes(m.get_msgbuf()))
                try:
                    self.dispatch(now, link, m, addr)
                except INPUT_ERRORS as exc:  # a hostile message's content: refused, the loop goes on
                    self.counters["gcs_handler_errors"] += 1
                    self.log(f"handler error on {m.get_type()}: {type(exc).__name__}: {exc}")
                    self.events.emit(now, f"Refused {m.get_type()}: {type(exc).__name__}", Severity.WARNING,
                                     key="handler", min_interval=2.0)

    def _for_us(self, m: mio.MAVLinkMessage) -> bool:
        ts = getattr(m, "target_system", 0)
        if m.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
            if int(m.command) in BROADCAST_COMMANDS:
                return ts in (0, self.sysid)
            if ts != self.sysid:
                return False
        elif ts not in (0, self.sysid):
            return False
        return getattr(m, "target_component", 0) in (0, self.compid)

    def _signing_refused(self, now: float, link: GcsLink, m: mio.MAVLinkMessage, mt: str) -> bool:
        """Signing on: True when `m` is refused (unsigned, wrongly signed, replayed or stale)."""
        sig = link.codec.signature_state(m)
        if sig == "signed" or (sig == "unsigned" and mt in ACCEPT_UNSIGNED):
            return False
        if sig == "unsigned":
            self.counters["unsigned_refused"] += 1
        else:
            self.counters["bad_signature_refused"] += 1
            self.counters[f"signature_{link.codec.signature_reason(m)}"] += 1
        if mt in PROTECTED:
            self.events.emit(now, f"Refused {sig} {mt} (signing on)", Severity.WARNING, key="sign",
                             min_interval=2.0)
        return True

    def dispatch(self, now: float, link: GcsLink, m: mio.MAVLinkMessage, addr: tuple) -> None:
        """Check and hand one decoded message to its handler; a sender whose message passed the signing
        check becomes a peer of the link (with signing on, an unsigned HEARTBEAT is handled but does not)."""
        mt = m.get_type()
        if self.links.signing:
            if self._signing_refused(now, link, m, mt):
                return
            if link.codec.is_signed(m):
                link.udp.add_peer(addr, now)  # type: ignore[union-attr]
        else:
            link.udp.add_peer(addr, now)  # type: ignore[union-attr]
        entry = self.table.get(mt)
        if entry is None:
            self.counters["gcs_ignored"] += 1
            return
        handler, targeted = entry
        if targeted and not self._for_us(m):
            if mt in self._count_wrong_target:
                self.counters["wrong_target"] += 1
            return
        handler(now, Peer(link, addr, m.get_srcSystem(), m.get_srcComponent()), m)

    def _heartbeat(self, now: float, peer: Peer, m: mio.MAVLinkMessage) -> None:
        self.heard[peer.link.name] = now

    def _command(self, now: float, peer: Peer, m: mio.MAVLinkMessage) -> None:
        p = [float(m.param1), float(m.param2), float(m.param3), float(m.param4)]
        self.commands.handle(now, peer, int(m.command), p)

    def _ftp(self, now: float, peer: Peer, m: mio.MAVLinkMessage) -> None:
        if not services.on_ftp(now, peer, m.target_system, m.target_component, m.payload, self.sysid, self.compid):
            self.counters["wrong_target"] += 1

    def _set_mode(self, now: float, peer: Peer, m: mio.MAVLinkMessage) -> None:
        """SET_MODE (deprecated; no COMMAND_ACK exists for it): PX4 layout, or an ArduCopter number < 256."""
        if m.target_system != self.sysid:
            return
        mode = decode_custom_mode(m.custom_mode)
        if mode is None:
            self.events.emit(now, f"SET_MODE {m.custom_mode} not supported: OFFBOARD, HOLD, TRAJECTORY",
                             Severity.WARNING, key="mode_unsup", min_interval=1.0)
        else:
            self.on_set_mode(now, mode)
