"""The MAVLink receiver of the GCS links: one handler per message type (PX4's mavlink_receiver.cpp).

`GcsReceiver.handle(now, until)` reads both GCS links in small batches until `until`
(monotonic s) or until they are empty, into two bounded backlogs (the ground stations',
the strangers'), and `work` handles them within time budgets (INPUT_SHARE, STRANGER_SHARE),
so that a flood can neither starve the control tick nor crowd out the ground stations; the
stream scheduler's paced pass calls `work` too, so a backlog drains without new traffic.
Each datagram is decoded, checked (signing, target ids), recorded and dispatched by
message type through `table`. A hostile message never stops the loop: a handler that
raises is counted, logged and answered with a STATUSTEXT (both rate-limited). Replies go to
the sender's system/component; target component 0 or ours is accepted; the parameter messages
(PARAM_REQUEST_LIST / _READ / PARAM_SET) must name our system exactly, as PX4's
mavlink_parameters.cpp requires.

Peers (attctl.gcs.links): a HEARTBEAT of a ground station or an onboard app (MAV_TYPE_GCS,
MAV_TYPE_ONBOARD_CONTROLLER) from another system, or of an onboard app of ours (another component of our
system, as mavros is by default) admits its sender as a peer of the link while
there is a place (signed, with signing on); any accepted message of a peer keeps it live. Every
datagram from a stranger earns it reply credit (twice its size); a ground station's HEARTBEAT that
found no place is answered with one HEARTBEAT (signed, with signing on), so that it still sees the vehicle.

The tlog (`tap`) records every received frame that passed the signing check (with signing off:
every valid frame); a frame refused for its signature is counted, never recorded.
"""

from __future__ import annotations

import struct
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from attctl.control.commander import custom_mode_name, decode_custom_mode
from attctl.control.events import EventSink, Severity
from attctl.gcs import ftp, metadata, services
from attctl.gcs.commands import CommandHandler, refuse_mode
from attctl.gcs.links import GcsLink, GcsLinks, Peer
from attctl.gcs.notices import NoticeGate, fit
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
#: Messages that must name our system exactly (PX4's mavlink_parameters.cpp: target_system == sysid).
EXACT_TARGET = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})
#: HEARTBEAT types that admit their sender as a peer: ground stations and onboard apps (MAVSDK, mavros).
ADMITTING_TYPES = frozenset({mio.MAV.MAV_TYPE_GCS, mio.MAV.MAV_TYPE_ONBOARD_CONTROLLER})
BATCH = 8
#: Shares of the wall clock the receiver may spend handling datagrams: everyone's together, and strangers'
#: (senders that are neither the link's remote nor an admitted peer). Datagrams are read at once into two
#: backlogs (ground stations', strangers') of BACKLOG each — a full one drops what comes (counted:
#: gcs_dropped, gcs_dropped_stranger) — and handled within these shares: a flood costs the loop a bounded
#: share of its time, and a strangers' flood cannot take the time of the ground stations.
INPUT_SHARE, STRANGER_SHARE = 0.25, 0.03
#: Seconds of that time the budgets bank at most (a burst handled at once).
INPUT_BURST_S, STRANGER_BURST_S = 0.03, 0.005
BACKLOG = 1024
#: Time (s) the scheduler's paced pass gives the backlogs.
WORK_SLICE_S = 0.0003
#: What a handler may raise on hostile field contents: the message is refused and counted. Anything else
#: is a bug and propagates (the service stops safely: rotors to zero, exit 1).
INPUT_ERRORS = (ValueError, TypeError, AttributeError, OverflowError, IndexError, KeyError, UnicodeError,
                struct.error)

Handler = Callable[[float, Peer, Any], None]


class TimeBudget:
    """A token bucket of seconds: `share` s per second of `clock`, at most `burst_s` banked."""

    def __init__(self, share: float, burst_s: float, clock: Callable[[], float]) -> None:
        self.share, self.cap, self.clock = share, burst_s, clock
        self.tokens = burst_s
        self.t = clock()

    def available(self) -> bool:
        t = self.clock()
        if t > self.t:
            self.tokens = min(self.cap, self.tokens + (t - self.t) * self.share)
            self.t = t
        return self.tokens > 0.0

    def charge(self, seconds: float) -> None:
        self.tokens -= seconds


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
        self.counters: Counter[str] = links.counters
        self.gate = NoticeGate()
        self.input_budget = TimeBudget(INPUT_SHARE, INPUT_BURST_S, clock)
        self.stranger_budget = TimeBudget(STRANGER_SHARE, STRANGER_BURST_S, clock)
        self.backlog: deque[tuple[GcsLink, bytes, tuple]] = deque()
        self.stranger_backlog: deque[tuple[GcsLink, bytes, tuple]] = deque()
        commands.scheduler.pace(lambda now: self.work(now, self.clock() + WORK_SLICE_S))
        commands.uptime_ms = lambda now: self.time_ns(now) // 1_000_000
        self.heard: dict[str, float] = {}
        self.ftp = ftp.FtpServer(metadata.served().files)  # the read-only component-metadata files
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
        # those whose wrong target is counted (the others are ignored silently)
        self._count_wrong_target = frozenset({"SET_ATTITUDE_TARGET", "COMMAND_LONG", "COMMAND_INT", *EXACT_TARGET})

    def handle(self, now: float, until: float) -> None:
        """Read what the GCS sockets hold into the backlogs, then work on them, until `until` (monotonic s)."""
        busy = True
        while busy:
            busy = False
            for link in self.links:
                assert link.udp is not None
                batch = link.udp.recv(now, BATCH)
                busy = busy or len(batch) == BATCH
                self._enqueue(link, batch, now)
            if self.clock() >= until:
                if busy:
                    self.counters["gcs_deferred"] += 1
                break
        self.work(now, until)

    def _enqueue(self, link: GcsLink, batch: list[tuple[bytes, tuple]], now: float) -> None:
        for data, addr in batch:
            if link.trusts(addr, now):
                q, full = self.backlog, "gcs_dropped"
            else:
                q, full = self.stranger_backlog, "gcs_dropped_stranger"
                link.credit.earn(addr, len(data))
            if len(q) >= BACKLOG:
                self.counters[full] += 1
            else:
                q.append((link, data, addr))

    def work(self, now: float, until: float) -> None:
        """Handle backlogged datagrams until `until`, within the time budgets: the ground stations' first,
        then the strangers'. What the budgets leave waits for the next call (the scheduler's paced pass
        makes one every few ms)."""
        clock = self.clock
        for q, budgets in ((self.backlog, (self.input_budget,)),
                           (self.stranger_backlog, (self.input_budget, self.stranger_budget))):
            while q and clock() < until and all(b.available() for b in budgets):
                link, data, addr = q.popleft()
                t0 = clock()
                self._handle_datagram(link, data, addr, now)
                spent = clock() - t0
                for b in budgets:
                    b.charge(spent)

    def _handle_datagram(self, link: GcsLink, data: bytes, addr: tuple, now: float) -> None:
        msgs = link.codec.decode(data)
        if not msgs:
            self.counters["gcs_malformed"] += 1
        for m in msgs:
            try:
                self.dispatch(now, link, m, addr)
            except INPUT_ERRORS as exc:  # a hostile message's content: refused, the loop goes on
                self.counters["gcs_handler_errors"] += 1
                if self.gate.allow(now, "handler", m.get_type()):
                    self.log(f"handler error on {m.get_type()}: {type(exc).__name__}: {exc}")
                    self.events.emit(now, f"Refused {m.get_type()}: {type(exc).__name__}", Severity.WARNING)

    def _for_us(self, m: mio.MAVLinkMessage) -> bool:
        ts = getattr(m, "target_system", 0)
        mt = m.get_type()
        if mt in ("COMMAND_LONG", "COMMAND_INT"):
            if int(m.command) in BROADCAST_COMMANDS:
                return ts in (0, self.sysid)
            if ts != self.sysid:
                return False
        elif mt in EXACT_TARGET:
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
            text = fit(f"Refused {sig} {mt} (signing on)", f"Refused {sig} {mt}")
            self.gate.emit(self.events, now, "sign", sig, text)
        return True

    def dispatch(self, now: float, link: GcsLink, m: mio.MAVLinkMessage, addr: tuple) -> None:
        """Check, record and hand one decoded message to its handler. An authenticated message (any, with
        signing off; a signed one, with signing on) keeps a peer live; a ground station's HEARTBEAT
        admits its sender while the link has a place."""
        mt = m.get_type()
        if self.links.signing:
            if self._signing_refused(now, link, m, mt):
                return
            authentic = link.codec.is_signed(m)
        else:
            authentic = True
        if self.tap is not None:
            self.tap(bytes(m.get_msgbuf()))
        if authentic:
            if mt == "HEARTBEAT" and self._admitting(m):
                link.admit(addr, now)
            else:
                link.refresh(addr, now)
        entry = self.table.get(mt)
        if entry is None:
            self.counters["gcs_ignored"] += 1
            return
        handler, targeted = entry
        if targeted and not self._for_us(m):
            if mt in self._count_wrong_target:
                self.counters["wrong_target"] += 1
            return
        handler(now, Peer(link, addr, m.get_srcSystem(), m.get_srcComponent(), link.trusts(addr, now)), m)

    def _admitting(self, m: mio.MAVLinkMessage) -> bool:
        """A HEARTBEAT that admits its sender: a ground station or onboard app of another system, or an onboard
        app of ours (another component of our system: mavros speaks as system 1, component 240 by default, as
        an onboard computer of the PX4 vehicle it serves); never our own component (an echo of ours)."""
        if m.type not in ADMITTING_TYPES:
            return False
        if m.get_srcSystem() != self.sysid:
            return True
        return m.type == mio.MAV.MAV_TYPE_ONBOARD_CONTROLLER and m.get_srcComponent() != self.compid

    def _heartbeat(self, now: float, peer: Peer, m: mio.MAVLinkMessage) -> None:
        """Link liveness (`heard`: a peer's or the remote's). A ground station that found no place is
        answered with one HEARTBEAT (with signing on, only a signed one); a vehicle's HEARTBEAT never is (two
        daemons answering each other would never stop)."""
        if peer.admitted:
            self.heard[peer.link.name] = now
        elif (self.links.last_heartbeat is not None and self._admitting(m)
              and (not self.links.signing or peer.link.codec.is_signed(m))):
            peer.reply(now, "heartbeat", *self.links.last_heartbeat)

    def _command(self, now: float, peer: Peer, m: mio.MAVLinkMessage) -> None:
        p = [float(m.param1), float(m.param2), float(m.param3), float(m.param4)]
        self.commands.handle(now, peer, int(m.command), p)

    def _ftp(self, now: float, peer: Peer, m: mio.MAVLinkMessage) -> None:
        if not services.on_ftp(now, peer, m.target_system, m.target_component, m.payload, self.sysid, self.compid,
                               self.ftp):
            self.counters["wrong_target"] += 1

    def _set_mode(self, now: float, peer: Peer, m: mio.MAVLinkMessage) -> None:
        """SET_MODE (deprecated; no COMMAND_ACK exists for it): PX4 layout, or an ArduCopter number < 256."""
        if m.target_system != self.sysid:
            return
        mode = decode_custom_mode(m.custom_mode)
        if mode is None:
            name = custom_mode_name(m.custom_mode)
            refuse_mode(self.gate, self.events, now, name)
        else:
            self.on_set_mode(now, mode)
