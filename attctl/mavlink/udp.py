"""Non-blocking UDP datagram links on loopback, as MAVLink uses them (no MAVLink in here: bytes in, bytes out).

Connection strings follow pymavlink's: `udpout:HOST:PORT` (we send to
HOST:PORT from a local port, and also answer whoever writes to us),
`udpin:HOST:PORT` / `udp:HOST:PORT` (we listen on HOST:PORT and answer the
senders). attctl.mavlink.codec re-exports these names beside its codec.
"""

from __future__ import annotations

import errno
import select
import socket
from dataclasses import dataclass


class LinkError(OSError):
    """A link could not be opened (bad connection string, port in use)."""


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

    For an 'out' endpoint the link sends to the configured remote (from
    `local_port`, 0 = ephemeral) and to every peer heard within `peer_timeout`
    seconds; for an 'in' endpoint it binds the endpoint and sends to the peers
    it has heard from. With `auto_peers=False` a sender becomes a peer only through
    `add_peer` (after its message passed the caller's checks). Send errors (no listener: ECONNREFUSED) are counted,
    never raised.
    """

    def __init__(self, endpoint: Endpoint | str, local_port: int = 0, peer_timeout: float = 10.0,
                 name: str = "link", reply_to_peers: bool = True, auto_peers: bool = True) -> None:
        ep = parse_connection(endpoint) if isinstance(endpoint, str) else endpoint
        self.endpoint = ep
        self.name = name
        self.peer_timeout = peer_timeout
        fam = socket.AF_INET6 if ":" in ep.host or ep.host.startswith("[") else socket.AF_INET
        self.sock = socket.socket(fam, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            if ep.mode == "in":
                self.sock.bind((ep.host, ep.port))
                self.remote: tuple[str, int] | None = None
            else:
                bind_host = "::1" if fam == socket.AF_INET6 else "127.0.0.1"
                if ep.host not in ("127.0.0.1", "localhost", "::1"):
                    bind_host = "::" if fam == socket.AF_INET6 else "0.0.0.0"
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
        self.peers: dict[tuple, float] = {}
        # An 'out' link with reply_to_peers=False sends only to its remote (the vehicle), never to
        # whoever else wrote to it; an 'in' link always answers its peers.
        self.reply_to_peers = reply_to_peers or self.remote is None
        # auto_peers: every sender becomes a peer on receipt; otherwise only those passed to add_peer()
        # (the GCS links: a sender becomes a peer once a message of its passed the checks)
        self.auto_peers = auto_peers
        self.send_errors = 0
        self.datagrams_in = 0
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
                self.peers[addr] = now
            self.datagrams_in += 1
            out.append((data, addr))
            if not pending(0):
                break
        return out

    def add_peer(self, addr: tuple, now: float) -> None:
        """`addr` is a peer heard at `now` (s): broadcasts go to it until `peer_timeout` passes."""
        self.peers[addr] = now

    def targets(self, now: float) -> list[tuple]:
        """Where a broadcast goes: the remote (out) plus peers heard recently."""
        stale = [a for a, t in self.peers.items() if now - t > self.peer_timeout]
        for a in stale:
            del self.peers[a]
        tg = list(self.peers) if self.reply_to_peers else []
        if self.remote is not None and not any(same_addr(self.remote, a) for a in tg):
            tg.append(self.remote)
        return tg

    def send(self, data: bytes, now: float, addr: tuple | None = None) -> None:
        """Send one datagram to `addr`, or to every target."""
        for a in [addr] if addr is not None else self.targets(now):
            try:
                self.sock.sendto(data, a)
            except OSError:
                self.send_errors += 1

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
