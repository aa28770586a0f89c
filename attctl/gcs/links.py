"""The ground-station links (udp 14550 for ground stations, 14540 for offboard apps) and reply peers.

`GcsLinks` owns both UDP links and their MAVLink codecs and records every packet to the
tlog tap. With a signing key both codecs share one `SigningState` (one timestamp clock,
one table of seen streams, as PX4 shares them across its links) and each link signs with
its own link id (`link_id` for the ground-station link, `link_id + 1` for the offboard link).
A sender becomes a peer of a link (receives its broadcasts) only once a message of its
passed the receiver's checks: with signing on, only signed senders do. `Peer` is who sent a message: the
link it came in on, its address and ids; handlers answer through it instead of
threading (link, address, time) through every call.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from attctl.mavlink import codec as mio
from attctl.mavlink.signing import SigningState
from attctl.mavlink.udp import UdpLink, same_addr


@dataclass(frozen=True)
class LinkSpec:
    """One GCS link: short name ('gcs' or 'off'), connection string, our local port (0 = any), log name."""

    name: str
    endpoint: str
    local_port: int
    label: str


class GcsLink:
    """One GCS UDP link with its codec."""

    def __init__(self, spec: LinkSpec, codec: mio.MavCodec, tap: Callable[[bytes], None] | None) -> None:
        self.spec = spec
        self.name = spec.name
        self.codec = codec
        self.tap = tap
        self.udp: UdpLink | None = None

    def open(self) -> None:
        self.udp = UdpLink(self.spec.endpoint, local_port=self.spec.local_port, name=self.spec.label,
                               auto_peers=False)

    @property
    def local_port(self) -> int:
        assert self.udp is not None
        return int(self.udp.local_address[1])

    def send(self, now: float, name: str, *args: Any, addr: tuple | None = None) -> None:
        """Encode message `name` and send it to `addr`, or to every peer of the link."""
        assert self.udp is not None
        pkt = self.codec.encode(name, *args)
        self.udp.send(pkt, now, addr)
        if self.tap is not None:
            self.tap(pkt)

    def is_target(self, now: float, addr: tuple) -> bool:
        """True when a broadcast on this link already reaches `addr`."""
        assert self.udp is not None
        return any(same_addr(addr, a) for a in self.udp.targets(now))

    def close(self) -> None:
        if self.udp is not None:
            self.udp.close()


@dataclass(frozen=True)
class Peer:
    """Who sent a message: the link, its address and its MAVLink ids; `reply` answers it alone."""

    link: GcsLink
    addr: tuple
    system: int
    component: int

    def reply(self, now: float, name: str, *args: Any) -> None:
        self.link.send(now, name, *args, addr=self.addr)


class GcsLinks:
    """Both GCS links: `open()` binds them, `broadcast()` sends a message to every peer of both."""

    def __init__(self, specs: tuple[LinkSpec, ...], sysid: int, compid: int, key: bytes | None, link_id: int,
                 tap: Callable[[bytes], None] | None = None, signing_clock: Callable[[], float] | None = None) -> None:
        self.signing_state = None if key is None else (
            SigningState(key) if signing_clock is None else SigningState(key, signing_clock))
        self.links = tuple(GcsLink(s, mio.MavCodec(sysid, compid, link_id=(link_id + i) % 256,
                                                   signing=self.signing_state), tap)
                           for i, s in enumerate(specs))
        self.by_name = {lk.name: lk for lk in self.links}
        self.signing = key is not None

    def __iter__(self) -> Iterator[GcsLink]:
        return iter(self.links)

    def open(self) -> None:
        for lk in self.links:
            lk.open()

    def broadcast(self, now: float, name: str, *args: Any) -> None:
        for lk in self.links:
            lk.send(now, name, *args)

    def peer_counts(self) -> dict[str, int]:
        return {lk.name: (len(lk.udp.peers) if lk.udp is not None else 0) for lk in self.links}

    def close(self) -> None:
        for lk in self.links:
            lk.close()
