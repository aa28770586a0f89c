"""The SITL plant emulator: the quadrotor attitude plant served over MAVLink 2 / UDP.

`attctl sitl [-c FILE] [--set KEY=VALUE]...` and `python -m sitl` run `main()`.

Protocol (DESIGN.md, "Links and messages"):
- We bind UDP `sim.host:sim.port` (127.0.0.1:4560) and serve one *client* at a time:
  the first sender of a valid HEARTBEAT or HIL_ACTUATOR_CONTROLS (or only `sim.client`,
  HOST:PORT, when configured). Everything we send goes to it (nothing before one is
  known); a datagram from anyone else is counted (`foreign`) and dropped unread: no
  state goes to them, no control is taken from them. The client is replaced only
  once it has been silent for `sim.client_timeout` wall seconds (a live daemon
  answers every state and sends a HEARTBEAT each second), or at once when its socket
  is closed (the kernel's ICMP port unreachable for its address, read from the
  socket's error queue, IP_RECVERR): a restarted daemon is served again without
  restarting us. Each change of client is logged.
- Signing (`signing.key_file`, as the daemon's): everything we send is signed
  (MAVLink 2, `attctl.mavlink.signing`, link id `signing.link_id`; a resent state is
  signed again, never replayed) and only a validly signed, fresh HEARTBEAT or
  HIL_ACTUATOR_CONTROLS counts, for becoming the client as for flying: unsigned ones
  are refused (`unsigned_refused`), wrongly signed, replayed or stale ones too
  (`bad_signature`), and so is one signed before we started (a recording replayed
  into a freshly started SITL, which the spec's one-minute window for a new stream
  would let in). The key file is read as the daemon reads its own (a file that its
  group or others may read is refused).
- State: ONE datagram holding `ATTITUDE` (time_boot_ms = sim time in ms; roll,
  pitch, yaw Euler ZYX wrapped to (−π, π]; rollspeed/pitchspeed/yawspeed = body
  rates p, q, r in rad/s) followed by `HIL_STATE_QUATERNION` (time_usec = sim time
  in µs exactly, attitude_quaternion [w, x, y, z] of body FRD w.r.t. NED, the body
  rates; every other field 0). `HEARTBEAT` at `sim.heartbeat_hz` wall
  (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_GENERIC), ids `sim.sysid` / `sim.compid`.
- Input: `HIL_ACTUATOR_CONTROLS`, controls[0..3] = Ω_i/Ω_max ∈ [0, 1] for rotors 1–4
  of eq. (4) (1 aft, 2 left, 3 front, 4 right); without MAV_MODE_FLAG_SAFETY_ARMED
  in `mode` all rotors are commanded to 0. NaN → 0, ±inf and out-of-range values
  clamped to [0, 1]; each kind counted.
- Lockstep (`sim.mode: lockstep`, the default): send the state for t; wait for the
  HIL_ACTUATOR_CONTROLS with time_usec == t (others are stale: ignored, counted);
  apply it; integrate one step `sim.dt`; t += dt; send the new state. With no answer
  within `sim.resend_timeout` (wall) the state for t is sent again, so a
  controller that went away and came back picks up where it left; sim time never
  advances without an answer. Paced so that sim time runs at `sim.speed` × wall
  (`max`: as fast as possible).
- Real time (`sim.mode: realtime`): integrate on the wall clock × speed, stream the
  state every 1/`sim.state_rate_hz` of sim time, hold the last command, rotors to 0
  when no command came for `sim.command_timeout` wall seconds.
- SIGINT/SIGTERM: exit 0 printing the counters; SIGUSR1: print them; a status line
  every `sim.status_period` wall seconds (stderr). Bad config, an unusable key file
  or a port in use: exit 2 with a message naming the problem.

Packet loss per direction (`faults.loss.*`, seeded by `faults.seed`) is injected
here, from independent random streams, so loss never changes the sensor noise.
The simulated vehicle (rotors, plant, faults, observation) is `sitl.vehicle.Vehicle`,
the truth record `sitl.truth`; the minimal lockstep client is `sitl.client.SimClient`.
"""

from __future__ import annotations

import errno
import json
import math
import os
import select
import socket
import struct
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any, TextIO

import numpy as np

from attctl.mavlink.codec import MAV, FastDecoder, FastEncoder, MavCodec
from attctl.mavlink.signing import SigningState, signature_fields, signing_key_from_file, timestamp_of
from attctl.mavlink.udp import Endpoint, UdpLink
from sitl.config import ConfigError, SitlConfig, parse_client
from sitl.truth import TruthOutput
from sitl.vehicle import Vehicle

ARMED_FLAG = MAV.MAV_MODE_FLAG_SAFETY_ARMED  # in HIL_ACTUATOR_CONTROLS.mode and our HEARTBEAT
#: Linux's IP_RECVERR / IPV6_RECVERR (not in Python 3.11's socket module): ICMP errors to the error queue.
_RECVERR = {socket.AF_INET: (socket.IPPROTO_IP, getattr(socket, "IP_RECVERR", 11)),
            socket.AF_INET6: (socket.IPPROTO_IPV6, getattr(socket, "IPV6_RECVERR", 25))}
#: At most one "ignoring a stranger" log line per this many wall seconds.
FOREIGN_LOG_PERIOD = 10.0


@dataclass
class SitlCounters:
    """What the server counted; printed at exit, on SIGUSR1 and in the status line."""

    datagrams: int = 0
    malformed: int = 0
    wrong_type: int = 0
    heartbeats_in: int = 0
    actuator_in: int = 0
    stale_actuator: int = 0
    nonfinite_controls: int = 0
    out_of_range_controls: int = 0
    lost_state: int = 0
    lost_actuator: int = 0
    steps: int = 0
    states_sent: int = 0
    resends: int = 0
    clients: int = 0
    send_errors: int = 0
    command_timeouts: int = 0
    state_clamped: int = 0
    overruns: int = 0
    foreign: int = 0
    unsigned_refused: int = 0
    bad_signature: int = 0
    client_gone: int = 0

    def line(self) -> str:
        """`name=value ...` of every counter."""
        return " ".join(f"{f.name}={getattr(self, f.name)}" for f in fields(self))


def load_signing_key(cfg: SitlConfig) -> bytes | None:
    """The 32-byte key of `signing.key_file`, None when signing is off. Read by
    `attctl.mavlink.signing.signing_key_from_file`, the daemon's reader, so that the same files are taken
    and refused (one a group or others may read, for one); ConfigError naming the key when it is unusable."""
    path = cfg.signing.key_file
    if not path:
        return None
    try:
        return signing_key_from_file(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"signing.key_file: {exc}") from exc


def _same_host_port(a: tuple, b: tuple) -> bool:
    """The same (host, port), whatever else an IPv6 address tuple carries."""
    return a[0] == b[0] and a[1] == b[1]



def _sanitise(values: Sequence[float], counters: SitlCounters) -> tuple[float, float, float, float]:
    """The first four controls as floats in [0, 1]: NaN → 0 and ±inf / out-of-range clipped, each counted."""
    if len(values) >= 4:
        c0, c1, c2, c3 = values[0], values[1], values[2], values[3]
        if 0.0 <= c0 <= 1.0 and 0.0 <= c1 <= 1.0 and 0.0 <= c2 <= 1.0 and 0.0 <= c3 <= 1.0:  # NaN fails
            return (float(c0), float(c1), float(c2), float(c3))
    out = []
    for v in values[:4]:
        if v != v:  # NaN
            counters.nonfinite_controls += 1
            v = 0.0
        elif v < 0.0 or v > 1.0:
            if math.isinf(v):
                counters.nonfinite_controls += 1
            else:
                counters.out_of_range_controls += 1
            v = 0.0 if v < 0.0 else 1.0
        out.append(float(v))
    while len(out) < 4:
        out.append(0.0)
    return (out[0], out[1], out[2], out[3])


class _Pace:
    """Lockstep pacing to `speed` × the wall clock (inf: as fast as possible): sleep until step k is due,
    re-anchor after a stall of more than 50 ms (counted as an overrun) instead of catching up."""

    def __init__(self, speed: float, dt: float, k: int) -> None:
        self.paced = math.isfinite(speed)
        self.wall_per_step = dt / speed if self.paced else 0.0
        self.restart(time.monotonic(), k)

    def restart(self, now: float, k: int) -> None:
        self.anchor_wall, self.anchor_k = now, k

    def wait(self, k: int, counters: SitlCounters) -> None:
        if not self.paced:
            return
        lag = self.anchor_wall + (k - self.anchor_k) * self.wall_per_step - time.monotonic()
        if lag > 0.0:
            time.sleep(lag)
        elif lag < -0.05:
            self.restart(time.monotonic(), k)
            counters.overruns += 1


class SitlServer:
    """The UDP MAVLink endpoint wrapping a `Vehicle`."""

    def __init__(self, cfg: SitlConfig, log: TextIO | None = None) -> None:
        self.cfg = cfg
        self.log = log if log is not None else sys.stderr
        self.counters = SitlCounters()
        key = load_signing_key(cfg)
        self.signing = SigningState(key) if key is not None else None
        # Nothing validly signed for us can have been signed before we started (1 s of slack for the clock): an
        # older packet is a recording replayed, which the signing spec's one-minute window for a new stream
        # would take from a freshly started SITL.
        self._signed_since = timestamp_of(time.time() - 1.0)
        self.vehicle = Vehicle(cfg)
        self.truth = TruthOutput(cfg)
        try:
            self.link = UdpLink(Endpoint("in", cfg.sim.host, cfg.sim.port), name="sitl")
        except OSError:
            self.truth.close()
            raise
        self.sock: socket.socket = self.link.sock
        self.port = self.link.local_address[1]
        self._recverr = self._enable_recverr()
        self.codec = MavCodec(cfg.sim.sysid, cfg.sim.compid, signing=self.signing, link_id=cfg.signing.link_id)
        self.enc = FastEncoder(cfg.sim.sysid, cfg.sim.compid)
        self._pack_att = self.enc.packer("attitude")
        self._pack_hsq = self.enc.packer("hil_state_quaternion")
        self._pack_hb = self.enc.packer("heartbeat")
        self._act = FastDecoder("hil_actuator_controls")
        self._hb_id = FastDecoder("heartbeat").msgid
        self.client: tuple | None = None
        self.client_seen = -math.inf  # monotonic s of the client's last accepted datagram
        self._gone: tuple[tuple, float] | None = None  # (address, monotonic s) of a client whose socket closed
        self.only_client = parse_client(cfg.sim.client) if cfg.sim.client else None
        self.client_timeout = cfg.sim.client_timeout
        self._foreign_logged = -math.inf
        self.stop = False
        self.exit_code = 0
        self._usr1 = False
        f = cfg.faults
        self._loss_out = f.loss.state
        self._loss_in = f.loss.actuator
        self._fast_in = self._loss_in == 0.0 and self.signing is None
        self._rng_out = np.random.default_rng([f.seed, 1])
        self._rng_in = np.random.default_rng([f.seed, 2])
        self.truth.start_telemetry(lambda m: (self.log.write(f"sitl: {m}\n"), self.log.flush()))
        self.speed = cfg.sim.speed_factor
        self._hb_period = 1.0 / cfg.sim.heartbeat_hz if cfg.sim.heartbeat_hz > 0 else math.inf
        self._status_period = cfg.sim.status_period if cfg.sim.status_period > 0 else math.inf
        self._end_k = (int(round(cfg.sim.duration * 1e6)) // cfg.sim.dt_us) if cfg.sim.duration > 0 else -1
        self._state = b""
        self._build_state()

    # -- messages --------------------------------------------------------------
    def _build_state(self) -> bytes:
        """The state datagram for the current sim time (signed with a fresh timestamp when signing is on)."""
        veh = self.vehicle
        t_us = veh.t_us
        o = veh.observe()
        if self.signing is not None:
            enc = self.codec.encode
            self._state = (enc("attitude", (t_us // 1000) & 0xFFFFFFFF, o[0], o[1], o[2], o[3], o[4], o[5])
                           + enc("hil_state_quaternion", t_us, (o[6], o[7], o[8], o[9]), o[3], o[4], o[5],
                                 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
            return self._state
        self._state = (self._pack_att((t_us // 1000) & 0xFFFFFFFF, o[0], o[1], o[2], o[3], o[4], o[5])
                       + self._pack_hsq(t_us, o[6], o[7], o[8], o[9], o[3], o[4], o[5],
                                        0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
        return self._state

    def _resend_state(self) -> None:
        """The current state again (signed: signed anew, since a receiver refuses a signature it has seen)."""
        self._send(self._build_state() if self.signing is not None else self._state, state=True)

    def _send(self, data: bytes, state: bool = False) -> None:
        if self.client is None:
            return
        if state:
            if self._loss_out > 0.0 and self._rng_out.random() < self._loss_out:
                self.counters.lost_state += 1
                return
            self.counters.states_sent += 1
        try:
            self.sock.sendto(data, self.client)
        except OSError:
            self.counters.send_errors += 1
            self._read_errors()

    def _heartbeat(self) -> None:
        base = MAV.MAV_MODE_FLAG_HIL_ENABLED | (ARMED_FLAG if self.vehicle.armed else 0)
        if self.signing is not None:
            self._send(self.codec.encode("heartbeat", MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_GENERIC, base, 0,
                                         MAV.MAV_STATE_ACTIVE))
        else:
            self._send(self._pack_hb(0, MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_GENERIC, base,
                                     MAV.MAV_STATE_ACTIVE, 3))

    # -- the client -----------------------------------------------------------------
    def _enable_recverr(self) -> bool:
        """Ask the kernel (Linux) to queue ICMP errors on our socket, so that a client whose socket closed
        is noticed at once (`_read_errors`); False where that is not available."""
        opt = _RECVERR.get(self.sock.family)
        if opt is None or not sys.platform.startswith("linux"):
            return False
        try:
            self.sock.setsockopt(opt[0], opt[1], 1)
        except OSError:
            return False
        return True

    def _read_errors(self) -> None:
        """Drain the socket's error queue (bounded); a 'port unreachable' for the client's address means its
        socket is closed: it is released, and the next valid sender is served at once."""
        if not self._recverr:
            return
        for _ in range(64):
            try:
                _, anc, _, addr = self.sock.recvmsg(1, 512, socket.MSG_ERRQUEUE | socket.MSG_DONTWAIT)
            except OSError:  # EAGAIN: the queue is empty
                return
            ee_errno = struct.unpack_from("=I", anc[0][2])[0] if anc and len(anc[0][2]) >= 4 else 0
            if (ee_errno == errno.ECONNREFUSED and self.client is not None and addr
                    and _same_host_port(addr, self.client)):
                self.counters.client_gone += 1
                self.log.write(f"sitl: client {self.client[0]}:{self.client[1]} went away (port unreachable); "
                               "serving the next valid sender\n")
                self.log.flush()
                self._gone = (self.client, time.monotonic())
                self.client, self.client_seen = None, -math.inf

    def _foreign(self, addr: tuple, now: float) -> bool:
        """True when a datagram from `addr` is to be ignored unread: not `sim.client` when one is configured,
        or not our client while our client is alive (heard within `sim.client_timeout`)."""
        if self.only_client is not None and not _same_host_port(addr, self.only_client):
            return True
        client = self.client
        return client is not None and addr != client and now - self.client_seen <= self.client_timeout

    def _ignore(self, addr: tuple, now: float) -> None:
        """Count a stranger's datagram; say so in the log at most every FOREIGN_LOG_PERIOD s."""
        self.counters.foreign += 1
        if now - self._foreign_logged >= FOREIGN_LOG_PERIOD:
            self._foreign_logged = now
            whom = (f"serving {self.client[0]}:{self.client[1]}" if self.client is not None
                    else f"sim.client is {self.cfg.sim.client}")
            self.log.write(f"sitl: ignoring datagrams from {addr[0]}:{addr[1]} ({whom}; "
                           f"foreign={self.counters.foreign})\n")
            self.log.flush()

    def _admit(self, addr: tuple, now: float, heartbeat: bool) -> bool | None:
        """`addr` sent a valid message (a HEARTBEAT when `heartbeat`; never called for a foreign sender): False
        when it is the client, True when it now becomes the client, None when it is refused after all: the
        address whose socket just closed, sending anything but a HEARTBEAT within `sim.client_timeout` (what
        that socket sent before it closed, still queued; a program started anew on that port says HEARTBEAT
        first), counted as a stale answer (`stale_actuator`)."""
        if addr == self.client:
            self.client_seen = now
            return False
        gone = self._gone
        if gone is not None and addr == gone[0] and not heartbeat and now - gone[1] <= self.client_timeout:
            self.counters.stale_actuator += 1
            return None
        if self.client is not None:
            self.log.write(f"sitl: client {self.client[0]}:{self.client[1]} silent for "
                           f"{self.client_timeout:g} s: replaced\n")
        self.client, self.client_seen, self._gone = addr, now, None
        self.counters.clients += 1
        return True

    def _apply(self, controls: Sequence[float], mode: int) -> None:
        c = _sanitise(controls, self.counters)
        self.vehicle.set_command(c, bool(mode & ARMED_FLAG))

    def _classify(self, data: bytes, addr: tuple, now: float) -> list[tuple[int, Sequence[float], int]]:
        """Slow path: decode with pymavlink via MavCodec (signatures checked there when signing is on); returns
        the actuator messages (time_usec, controls, mode); a valid HEARTBEAT or HIL_ACTUATOR_CONTROLS makes the
        sender the client (the caller has ruled out a foreign one); counts the rest."""
        codec = self.codec
        before = codec.bad_packets
        msgs = codec.decode(data)
        if codec.bad_packets - before or not msgs:
            self.counters.malformed += 1
        out = []
        heartbeat = False
        for m in msgs:
            if self.signing is not None:
                sig = codec.signature_state(m)
                if sig == "signed" and (signature_fields(bytes(m.get_msgbuf())) or (0, 0))[1] < self._signed_since:
                    sig = "stale"  # signed before we started: replayed
                if sig != "signed":
                    if sig == "unsigned":
                        self.counters.unsigned_refused += 1
                    else:
                        self.counters.bad_signature += 1
                    continue
            typ = m.get_type()
            if typ == "HIL_ACTUATOR_CONTROLS":
                self.counters.actuator_in += 1
                out.append((int(m.time_usec), list(m.controls), int(m.mode)))
            elif typ == "HEARTBEAT":
                self.counters.heartbeats_in += 1
                heartbeat = True
            else:
                self.counters.wrong_type += 1
        if out or heartbeat:
            admitted = self._admit(addr, now, heartbeat)
            if admitted is None:
                return []
            if admitted:  # a client that only said HEARTBEAT is sent the state now; an answer is processed next
                self._on_new_client(send_state=not out)
        return out

    def _on_new_client(self, send_state: bool) -> None:
        """Log the new client; in lockstep, a client that only said HEARTBEAT gets the current
        state at once (it is waiting for one)."""
        assert self.client is not None
        self.log.write(f"sitl: client {self.client[0]}:{self.client[1]}\n")
        self.log.flush()
        if send_state and self.cfg.sim.mode == "lockstep":
            self._resend_state()
            self._last_sent = time.monotonic()

    def _receive(self, data: bytes, addr: tuple) -> list[tuple[int, Sequence[float], int]]:
        """One datagram → actuator messages in it (time_usec, controls, mode); nothing from a foreign sender."""
        self.counters.datagrams += 1
        if self._loss_in > 0.0 and self._rng_in.random() < self._loss_in:
            self.counters.lost_actuator += 1
            return []
        now = time.monotonic()
        if self._foreign(addr, now):
            self._ignore(addr, now)
            return []
        r = self._act.parse(data) if self.signing is None else None  # unsigned only: never with signing on
        if r is None:
            return self._classify(data, addr, now)
        admitted = self._admit(addr, now, heartbeat=False)
        if admitted is None:
            return []
        if admitted:
            self._on_new_client(send_state=False)
        self.counters.actuator_in += 1
        v = r[2]
        return [(v[0], v[2:6], v[18])]

    # -- housekeeping -------------------------------------------------------------
    def status(self, prefix: str = "sitl: status") -> None:
        """Write the counters line (sim time in s) to the log."""
        self.counters.state_clamped = self.vehicle.state_clamped
        self.log.write(f"{prefix} t={self.vehicle.t:.3f}s {self.counters.line()}\n")
        self.log.flush()

    def _housekeeping(self, now: float) -> float:
        """Heartbeat, status line, SIGUSR1; returns the next wall time it is due."""
        self._read_errors()  # also what a poll that reported only an error left behind
        if now >= self._next_hb:
            self._heartbeat()
            self._next_hb = now + self._hb_period
        if now >= self._next_status:
            self.status()
            self._next_status = now + self._status_period
        if self._usr1:
            self._usr1 = False
            self.status("sitl: counters")
        return min(self._next_hb, self._next_status)

    # -- main loops -------------------------------------------------------------------
    def run(self) -> int:
        """Serve until stopped (signal or `sim.duration`); the exit code. Logs the listening and ready lines first."""
        cfg = self.cfg.sim
        serving = f"only {cfg.client}" if cfg.client else "the first valid sender"
        self.log.write(f"sitl: listening on udp {cfg.host}:{self.port} ({cfg.mode}, dt {cfg.dt:g} s, "
                       f"speed {cfg.speed}, model {self.cfg.plant.model}, initial {self.cfg.initial.preset}; "
                       f"serving {serving}{', signing on' if self.signing is not None else ''})\n")
        # The machine-readable line whoever started us waits for (ports bound, about to serve).
        tel = self.truth.telemetry  # truth.zenoh: the locators its Zenoh peer really listens on
        zenoh_listen = tel.endpoints["listen"] if tel is not None else []
        self.log.write("sitl: ready " + json.dumps({"host": cfg.host, "port": self.port, "sysid": cfg.sysid,
                                                    "mode": cfg.mode, "zenoh_listen": zenoh_listen,
                                                    "signing": self.signing is not None}) + "\n")
        self.log.flush()
        now = time.monotonic()
        self._next_hb = now
        self._next_status = now + self._status_period
        self._last_sent = -math.inf
        try:
            if cfg.mode == "lockstep":
                self._lockstep()
            else:
                self._realtime()
        finally:
            self.truth.close()
            self.status("sitl: exit")
            self.link.close()
        return self.exit_code

    def _step(self) -> None:
        if self.truth.active:
            self.truth.write(self.vehicle.step(True))
        else:
            self.vehicle.step(False)
        self.counters.steps += 1
        if self.vehicle.k == self._end_k:
            self.stop = True

    def _spin_for_answer(self, poll_now: Any, window: float) -> bool:
        """Busy-poll the socket up to `window` s (monotonic); True when a datagram is waiting. An error
        reported instead (ICMP, IP_RECVERR) is read (`_read_errors`) and the spin goes on."""
        end = time.monotonic() + window
        ready = poll_now(0)
        while time.monotonic() < end:
            if ready:
                if not ready[0][1] & select.POLLERR:
                    return True
                self._read_errors()
            os.sched_yield()  # the daemon may be waiting for this CPU on a busy machine
            ready = poll_now(0)
        return bool(ready)

    def _actuators(self, data: bytes, addr: tuple) -> list[tuple[int, Sequence[float], int]]:
        """The actuator messages of one datagram; the fast path for one unsigned HIL_ACTUATOR_CONTROLS
        from the client with no injected loss and signing off."""
        r = self._act.parse(data) if (addr == self.client and self._fast_in) else None
        if r is None:
            return self._receive(data, addr)
        self.client_seen = time.monotonic()
        self.counters.datagrams += 1
        self.counters.actuator_in += 1
        v = r[2]
        return [(v[0], v[2:6], v[18])]

    def _lockstep_step(self, pace: _Pace) -> None:
        """The answer to the current state came: apply it, integrate one step, pace, send the next state."""
        self._step()
        state = self._build_state()
        pace.wait(self.vehicle.k, self.counters)
        self._send(state, state=True)
        self._last_sent = time.monotonic()

    def _lockstep(self) -> None:
        veh = self.vehicle
        sock = self.sock
        resend = self.cfg.sim.resend_timeout
        pace = _Pace(self.speed, self.cfg.sim.dt, veh.k)
        next_house = self._housekeeping(time.monotonic())
        monotonic = time.monotonic
        counters = self.counters
        # Wake up at least every `tick` s to resend, heartbeat and check signals.
        tick = min(resend / 2.0, 0.05, self._hb_period / 2.0)
        sock.settimeout(None)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                        struct.pack("ll", int(tick), int((tick - int(tick)) * 1e6) or 1))
        recvfrom = sock.recvfrom
        spin = self.cfg.sim.spin_us * 1e-6
        poll = select.poll()
        poll.register(sock, select.POLLIN)
        spin_hit = True  # the last answer came while spinning: keep spinning for the next one
        while not self.stop:
            now = monotonic()
            if now >= next_house or self._usr1:
                next_house = self._housekeeping(now)
            if self.client is not None and now - self._last_sent >= resend:
                if self._last_sent > -math.inf:
                    counters.resends += 1
                self._resend_state()
                self._last_sent = now
                pace.restart(now, veh.k)  # a pause: do not catch up
            if spin > 0.0:  # busy-poll a bounded window first: no cross-process wake-up when the answer is quick
                spin_hit = self._spin_for_answer(poll.poll, spin if spin_hit else min(spin, 50e-6))
            try:  # blocking, bounded by SO_RCVTIMEO (one syscall per datagram)
                data, addr = recvfrom(4096)
            except OSError:  # timeout, interrupted, or ICMP port unreachable from a client that went away
                self._read_errors()
                continue
            for t_us, controls, mode in self._actuators(data, addr):
                if t_us != veh.t_us:
                    counters.stale_actuator += 1
                    continue
                self._apply(controls, mode)
                self._lockstep_step(pace)
                if self.stop:
                    break

    def _drain_commands(self) -> bool:
        """Real time: apply the newest command waiting (bounded drain); True when one came."""
        got = False
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError, TimeoutError):
                break
            except OSError:  # ICMP port unreachable from a client that went away
                self._read_errors()
                continue
            acts = self._receive(data, addr)
            if acts:
                _, controls, mode = acts[-1]
                self._apply(controls, mode)
                got = True
        return got

    def _realtime(self) -> None:
        veh = self.vehicle
        sock = self.sock
        cfg = self.cfg.sim
        speed = self.speed
        paced = math.isfinite(speed)
        dt = cfg.dt
        every = max(1, int(round(1.0 / (cfg.state_rate_hz * dt))))
        max_chunk = max(every, int(0.1 / dt))  # at most 0.1 s of sim time per iteration
        cmd_timeout = cfg.command_timeout
        anchor_wall, anchor_k = time.monotonic(), veh.k
        last_cmd = -math.inf
        timed_out = True
        next_house = self._housekeeping(time.monotonic())
        sock.settimeout(0.0)
        poll = select.poll()
        poll.register(sock, select.POLLIN)
        while not self.stop:
            now = time.monotonic()
            if now >= next_house or self._usr1:
                next_house = self._housekeeping(now)
            if self._drain_commands():
                last_cmd, timed_out = now, False
            if not timed_out and now - last_cmd > cmd_timeout:
                timed_out = True
                self.counters.command_timeouts += 1
                veh.set_command((0.0, 0.0, 0.0, 0.0), veh.armed)
                self.log.write(f"sitl: no command for {cmd_timeout:g} s: rotors to 0\n")
                self.log.flush()
            # Integrate up to the wall clock.
            if paced:
                target_k = anchor_k + int((now - anchor_wall) * speed / dt)
                if target_k - veh.k > max_chunk:
                    self.counters.overruns += 1
                    anchor_wall, anchor_k = now, veh.k
                    target_k = veh.k + 1
            else:
                target_k = veh.k + every
            while veh.k < target_k and not self.stop:
                self._step()
                if veh.k % every == 0:
                    self._send(self._build_state(), state=True)
            # Wait for the next step or an input.
            if paced:
                due = anchor_wall + (veh.k + 1 - anchor_k) * dt / speed
                wait = min(due, next_house) - time.monotonic()
                if wait > 0:
                    ev = poll.poll(min(wait, 0.1) * 1000.0)
                    if ev and ev[0][1] & select.POLLERR:
                        self._read_errors()
