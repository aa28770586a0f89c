"""Whom the SITL server hears: its one client at a time (`ClientLatch`) and the signing policy (`SigningPolicy`).

- One *client* at a time (DESIGN.md, "Links and messages"): the first sender of a valid
  HEARTBEAT or HIL_ACTUATOR_CONTROLS (or only `sim.client`, HOST:PORT, when configured).
  Everything the server sends goes to it (nothing before one is known); a datagram from
  anyone else is counted (`foreign`) and dropped unread: no state goes to them, no control
  is taken from them. The client is replaced only once it has been silent for
  `sim.client_timeout` wall seconds (a live daemon answers every state and sends a
  HEARTBEAT each second), or at once when its socket is closed (the kernel's ICMP port
  unreachable for its address, read from the socket's error queue, IP_RECVERR): a
  restarted daemon is served again without restarting the SITL. What the client sent before
  its socket closed is read first (the error queue is read only once no datagram waits): a
  dying daemon's last words, rotors to zero, are obeyed. Each change of client is logged.
- Signing (`signing.key_file`, as the daemon's): only a validly signed, fresh HEARTBEAT or
  HIL_ACTUATOR_CONTROLS counts, for becoming the client as for flying: unsigned ones are
  refused (`unsigned_refused`), wrongly signed, replayed or stale ones too
  (`bad_signature`), and so is one signed before the server started (a recording replayed
  into a freshly started SITL, which the spec's one-minute window for a new stream would
  let in). The key file is read as the daemon reads its own (a file that its group or
  others may read is refused).

Times are `time.monotonic()` seconds unless said otherwise.
"""

from __future__ import annotations

import errno
import math
import select
import socket
import struct
import sys
import time
from typing import Any, TextIO

from attctl.mavlink.codec import MavCodec
from attctl.mavlink.signing import SigningState, signature_fields, signing_key_from_file, timestamp_of
from sitl.config import ConfigError, SitlConfig, parse_client
from sitl.counters import SitlCounters

#: Linux's IP_RECVERR / IPV6_RECVERR (not in Python 3.11's socket module): ICMP errors to the error queue.
_RECVERR = {socket.AF_INET: (socket.IPPROTO_IP, getattr(socket, "IP_RECVERR", 11)),
            socket.AF_INET6: (socket.IPPROTO_IPV6, getattr(socket, "IPV6_RECVERR", 25))}
#: At most one "ignoring a stranger" log line per this many wall seconds.
FOREIGN_LOG_PERIOD = 10.0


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


class SigningPolicy:
    """The signing state of `signing.key_file` (`state`, None when signing is off) and which received
    messages it lets count; ConfigError when the key file is unusable."""

    def __init__(self, cfg: SitlConfig, counters: SitlCounters) -> None:
        key = load_signing_key(cfg)
        self.state = SigningState(key) if key is not None else None
        self.counters = counters
        # Nothing validly signed for us can have been signed before we started (1 s of slack for the clock): an
        # older packet is a recording replayed, which the signing spec's one-minute window for a new stream
        # would take from a freshly started SITL.
        self._signed_since = timestamp_of(time.time() - 1.0)

    def admits(self, codec: MavCodec, m: Any) -> bool:
        """True when the decoded message `m` is validly signed, fresh and signed since we started; else it is
        counted (`unsigned_refused` or `bad_signature`)."""
        sig = codec.signature_state(m)
        if sig == "signed" and (signature_fields(bytes(m.get_msgbuf())) or (0, 0))[1] < self._signed_since:
            sig = "stale"  # signed before we started: replayed
        if sig == "signed":
            return True
        if sig == "unsigned":
            self.counters.unsigned_refused += 1
        else:
            self.counters.bad_signature += 1
        return False


class ClientLatch:
    """The one client served (`client`, an address tuple, None before one is known), latched on its first
    valid message and released when it is silent or its socket closed (`sock`'s error queue)."""

    def __init__(self, cfg: SitlConfig, sock: socket.socket, counters: SitlCounters, log: TextIO) -> None:
        self.sock = sock
        self.counters = counters
        self.log = log
        self.client: tuple | None = None
        self.client_seen = -math.inf  # monotonic s of the client's last accepted datagram
        self._gone: tuple[tuple, float] | None = None  # (address, monotonic s) of a client whose socket closed
        self.configured = cfg.sim.client
        self.only_client = parse_client(cfg.sim.client) if cfg.sim.client else None
        self.client_timeout = cfg.sim.client_timeout
        self._foreign_logged = -math.inf
        self.recverr = self._enable_recverr()
        self._waiting = select.poll()
        self._waiting.register(sock, select.POLLIN)

    def _enable_recverr(self) -> bool:
        """Ask the kernel (Linux) to queue ICMP errors on our socket, so that a client whose socket closed
        is noticed at once (`read_errors`); False where that is not available."""
        opt = _RECVERR.get(self.sock.family)
        if opt is None or not sys.platform.startswith("linux"):
            return False
        try:
            self.sock.setsockopt(opt[0], opt[1], 1)
        except OSError:
            return False
        return True

    def read_errors(self) -> None:
        """Drain the socket's error queue (bounded); a 'port unreachable' for the client's address means its
        socket is closed: it is released, and the next valid sender is served at once. Nothing is read while
        a datagram waits: everything the client sent reached our queue before its socket closed (and so before
        the error), so it is read first, and the caller comes back here once the queue is empty."""
        if not self.recverr:
            return
        if any(ev & select.POLLIN for _, ev in self._waiting.poll(0)):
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

    def foreign(self, addr: tuple, now: float) -> bool:
        """True when a datagram from `addr` is to be ignored unread: not `sim.client` when one is configured,
        or not our client while our client is alive (heard within `sim.client_timeout`)."""
        if self.only_client is not None and not _same_host_port(addr, self.only_client):
            return True
        client = self.client
        return client is not None and addr != client and now - self.client_seen <= self.client_timeout

    def ignore(self, addr: tuple, now: float) -> None:
        """Count a stranger's datagram; say so in the log at most every FOREIGN_LOG_PERIOD s."""
        self.counters.foreign += 1
        if now - self._foreign_logged >= FOREIGN_LOG_PERIOD:
            self._foreign_logged = now
            whom = (f"serving {self.client[0]}:{self.client[1]}" if self.client is not None
                    else f"sim.client is {self.configured}")
            self.log.write(f"sitl: ignoring datagrams from {addr[0]}:{addr[1]} ({whom}; "
                           f"foreign={self.counters.foreign})\n")
            self.log.flush()

    def admit(self, addr: tuple, now: float, heartbeat: bool) -> bool | None:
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
