"""Non-blocking UDP datagram links on loopback, as MAVLink uses them (no MAVLink in here: bytes in, bytes out).

Connection strings follow pymavlink's: `udpout:HOST:PORT` (we send to
HOST:PORT from a local port, and also answer whoever writes to us),
`udpin:HOST:PORT` / `udp:HOST:PORT` (we listen on HOST:PORT and answer the
senders). attctl.mavlink.codec re-exports these names beside its codec.

Binding: an 'in' link binds the address its connection string names (`udpin:0.0.0.0:14550` is an
explicit request for every interface); an 'out' link binds its local port on loopback unless the caller
names the address (`bind_host`), and refuses a remote that loopback cannot reach (`LinkError`) rather
than binding every interface by itself.

Peers: the senders a link answers are a `PeerTable` — bounded when `max_peers` is given, a place going
to a new sender only while one is free or held by a peer silent for longer than `peer_timeout`, so a
flood of new source addresses never displaces a live peer.
"""

from __future__ import annotations

import errno
import select
import socket
from collections.abc import Iterator
from dataclasses import dataclass


class LinkError(OSError):
    """A link could not be opened (bad connection string, port in use, a remote loopback cannot reach)."""


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and "localhost"."""
    h = host.strip("[]")
    return h in ("localhost", "::1") or h.startswith("127.")


class PeerTable:
    """The senders a link answers: address → monotonic time last heard (s).

    `admit(addr, now)` takes a new sender only while there is room (`max_peers`; None = no bound) or
    a place is held by a peer silent for longer than `timeout` (the longest-silent one gives it up);
    a known sender is refreshed. A peer silent for longer than `timeout` is no longer live. `refused`
    counts the senders turned away for want of a place.
    """

    def __init__(self, max_peers: int | None, timeout: float) -> None:
        self.max_peers = max_peers
        self.timeout = timeout
        self._heard: dict[tuple, float] = {}
        self.refused = 0

    def __len__(self) -> int:
        return len(self._heard)

    def __iter__(self) -> Iterator[tuple]:
        return iter(list(self._heard))

    def __contains__(self, addr: object) -> bool:
        return addr in self._heard

    def admit(self, addr: tuple, now: float) -> bool:
        """Make `addr` a peer heard at `now` if there is a place for it; True when it is (now) a peer."""
        heard = self._heard
        if addr in heard:
            heard[addr] = now
            return True
        if self.max_peers is not None and len(heard) >= self.max_peers:
            oldest = min(heard, key=heard.__getitem__, default=None)
            if oldest is None or now - heard[oldest] <= self.timeout:
                self.refused += 1
                return False
            del heard[oldest]
        heard[addr] = now
        return True

    def refresh(self, addr: tuple, now: float) -> bool:
        """A known peer was heard at `now` (True); an unknown sender is not added (False)."""
        if addr in self._heard:
            self._heard[addr] = now
            return True
        return False

    def is_live(self, addr: tuple, now: float) -> bool:
        t = self._heard.get(addr)
        return t is not None and now - t <= self.timeout

    def live(self, now: float) -> list[tuple]:
        """The live peers (the silent ones are forgotten)."""
        heard = self._heard
        stale = [a for a, t in heard.items() if now - t > self.timeout]
        for a in stale:
            del heard[a]
        return list(heard)


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string: mode 'out' (we connect) or 'in' (we listen)."""

    mode: str
    host: str
    port: int


def parse_connection(text: str) -> Endpoint:
    """Parse `udpout:HOST:PORT`, `udpin:HOST:PORT` or `udp:HOST:PORT`."""
    parts = text.strip().split(":")
    if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "udp"):
        raise ValueError(f"connection string {text!r}: expected udpout:HOST:PORT or udpin:HOST:PORT")
    kind, host, port_s = parts
    try:
        port = int(port_s)
    except ValueError as exc:
        raise ValueError(f"connection string {text!r}: port {port_s!r} is not a number") from exc
    if not (0 < port < 65536):
        raise ValueError(f"connection string {text!r}: port {port} out of range")
    return Endpoint("out" if kind == "udpout" else "in", host or "127.0.0.1", port)


class UdpLink:
    """A non-blocking UDP MAVLink link that answers whoever talks to it.

    For an 'out' endpoint the link sends to the configured remote (from `bind_host`:`local_port`;
    `bind_host` None = loopback, `local_port` 0 = ephemeral) and to its live peers; for an 'in' endpoint
    it binds the endpoint and sends to its live peers. With `auto_peers` every sender is offered a place
    in the peer table on receipt; with `auto_peers=False` only through `add_peer` (after its message
    passed the caller's checks). `max_peers` bounds the table (None: no bound); a peer silent for
    `peer_timeout` s gives up its place. Send errors (no listener: ECONNREFUSED) are counted, never raised.
    """

    def __init__(self, endpoint: Endpoint | str, local_port: int = 0, peer_timeout: float = 10.0,
                 name: str = "link", reply_to_peers: bool = True, auto_peers: bool = True,
                 max_peers: int | None = None, bind_host: str | None = None) -> None:
        ep = parse_connection(endpoint) if isinstance(endpoint, str) else endpoint
        self.endpoint = ep
        self.name = name
        self.peer_timeout = peer_timeout
        fam = socket.AF_INET6 if ":" in ep.host or ep.host.startswith("[") else socket.AF_INET
        if ep.mode == "out" and not is_loopback(ep.host) and (bind_host is None or is_loopback(bind_host)):
            raise LinkError(f"{name}: remote {ep.host} is not on loopback, and the link binds loopback unless "
                            "told which local address to bind (every interface: 0.0.0.0)")
        self.sock = socket.socket(fam, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            if ep.mode == "in":
                self.sock.bind((ep.host, ep.port))
                self.remote: tuple[str, int] | None = None
            else:
                if bind_host is None:
                    bind_host = "::1" if fam == socket.AF_INET6 else "127.0.0.1"
                self.sock.bind((bind_host, local_port))
                # resolved once, so that replies can be matched to it by address
                self.remote = (socket.getaddrinfo(ep.host, ep.port, fam, socket.SOCK_DGRAM)[0][4][0], ep.port)
        except socket.gaierror as exc:
            self.sock.close()
            raise LinkError(f"{name}: cannot resolve host {ep.host!r}: {exc.strerror}") from exc
        except OSError as exc:
            self.sock.close()
            port = ep.port if ep.mode == "in" else local_port
            if exc.errno == errno.EADDRINUSE:
                raise LinkError(f"{name}: UDP port {port} is already in use") from exc
            raise LinkError(f"{name}: cannot bind UDP port {port}: {exc.strerror}") from exc
        self.sock.setblocking(False)
        self.peers = PeerTable(max_peers, peer_timeout)
        # An 'out' link with reply_to_peers=False sends only to its remote (the vehicle), never to
        # whoever else wrote to it; an 'in' link always answers its peers.
        self.reply_to_peers = reply_to_peers or self.remote is None
        self.auto_peers = auto_peers
        self.send_errors = 0
        self.datagrams_in = 0
        self.bytes_in = 0
        self.datagrams_out = 0
        self.bytes_out = 0
        self._pending = select.poll()  # "another datagram waiting?" without a raised EAGAIN (a third of the cost)
        self._pending.register(self.sock, select.POLLIN)

    @property
    def local_address(self) -> tuple:
        return self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def recv(self, now: float, max_datagrams: int = 256) -> list[tuple[bytes, tuple]]:
        """Drain up to `max_datagrams` pending datagrams; `now` (s) marks peer liveness."""
        out = []
        recvfrom, pending = self.sock.recvfrom, self._pending.poll
        for _ in range(max_datagrams):
            try:
                data, addr = recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue  # e.g. ICMP port unreachable reported on a later recv
            if self.auto_peers:
                self.peers.admit(addr, now)
            self.datagrams_in += 1
            self.bytes_in += len(data)
            out.append((data, addr))
            if not pending(0):
                break
        return out

    def add_peer(self, addr: tuple, now: float) -> bool:
        """Offer `addr`, heard at `now` (s), a place among the peers (`PeerTable.admit`): True when it is
        a peer now; broadcasts go to it until it is silent for `peer_timeout`."""
        return self.peers.admit(addr, now)

    def is_remote(self, addr: tuple) -> bool:
        """True when `addr` is the configured remote."""
        return self.remote is not None and same_addr(self.remote, addr)

    def targets(self, now: float) -> list[tuple]:
        """Where a broadcast goes: the remote (out) plus the live peers."""
        tg = self.peers.live(now) if self.reply_to_peers else []
        if self.remote is not None and not any(same_addr(self.remote, a) for a in tg):
            tg.append(self.remote)
        return tg

    def send(self, data: bytes, now: float, addr: tuple | None = None) -> int:
        """Send one datagram to `addr`, or to every target; how many were sent."""
        n = 0
        for a in [addr] if addr is not None else self.targets(now):
            try:
                self.sock.sendto(data, a)
                n += 1
            except OSError:
                self.send_errors += 1
        self.datagrams_out += n
        self.bytes_out += n * len(data)
        return n

    def send_remote(self, data: bytes, now: float) -> None:
        """Send one datagram to the configured remote (an 'out' link that answers nobody else: no target
        list to build, the per-tick path of the sim link), else to every target."""
        if self.remote is not None and not self.reply_to_peers:
            try:
                self.sock.sendto(data, self.remote)
            except OSError:
                self.send_errors += 1
        else:
            self.send(data, now)

    def close(self) -> None:
        self.sock.close()


def same_addr(a: tuple, b: tuple) -> bool:
    """The same (host, port), "localhost" taken as 127.0.0.1."""
    ha = "127.0.0.1" if a[0] == "localhost" else a[0]
    hb = "127.0.0.1" if b[0] == "localhost" else b[0]
    return ha == hb and a[1] == b[1]
