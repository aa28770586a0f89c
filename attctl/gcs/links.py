"""The ground-station links (udp 14550 for ground stations, 14540 for offboard apps): who they answer, and how much.

`GcsLinks` owns both UDP links and their MAVLink codecs and records every packet it sends to the tlog
tap. With a signing key both codecs share one `SigningState` (one timestamp clock, one table of seen
streams, as PX4 shares them across its links) and each link signs with its own link id (`link_id` for
the ground-station link, `link_id + 1` for the offboard link).

Who a link answers (`LinkPolicy`, the `links.*` configuration):
- its configured remote (the connection string's address) always gets the link's telemetry;
- a bounded set of peers (`max_peers`): a sender is admitted by a HEARTBEAT of a ground station or an
  onboard app (signed, with signing on) while a place is free or held by a peer silent for longer than
  `peer_timeout`; a flood of new source addresses never displaces a live peer. Peers get the telemetry
  and the parameter announcements, as the remote does;
- anyone else (a stranger) gets answers to its own requests only, and no more bytes than twice what it
  sent (`ReplyCredit`, the anti-amplification rule QUIC applies to an unvalidated address): with a
  spoofed source address the daemon cannot be used to flood someone else.

How much (`LinkBudget`, `LinkSchedule`): each link has its own stream rates (MAV_CMD_SET_MESSAGE_INTERVAL
changes the link it came in on; the ATC_SR_* parameters are every link's default) and a data rate in
bytes per wall second shared by all its targets; when the streams would exceed it they slow down together
(PX4's `Mavlink::update_rate_mult`), and the parameter transfers use what is left. The streams are
scheduled on the stream clock (sim time in lockstep: attctl.gcs.streams); liveness, timeouts, credit and
budget are on the monotonic clock, every `now` here. `Peer` is who sent a
message — the link, its address and ids, whether it is the remote or an admitted peer — and handlers
answer through it.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from attctl.config.sections import STREAMS, LinksConfig
from attctl.mavlink import codec as mio
from attctl.mavlink.signing import SigningState
from attctl.mavlink.udp import UdpLink

#: Message name (as the stream builders give it) → stream, for the streams a link may run at its own rate.
#: HEARTBEAT is the link's liveness: one rate for every link, and never held back.
STREAM_OF_MESSAGE = {sp.message.lower(): sp.name for sp in STREAMS if sp.name != "heartbeat"}
#: Bytes of one stream burst to one target, assumed until the link has sent one.
BURST_BYTES_GUESS = 48
#: What a stranger may be sent: this many times the bytes it sent us (…)
CREDIT_FACTOR = 2
#: (…) and at most this many bytes banked; strangers remembered per link at most.
CREDIT_CAP, CREDIT_ADDRESSES = 4096, 1024
#: Share of the link's data rate its streams may use; the rest is for parameters, answers and notices.
STREAM_SHARE = 0.9


@dataclass(frozen=True)
class LinkPolicy:
    """Who the GCS links answer and how much (the `links.*` keys; these defaults are theirs).

    bind: local address of the links' own ports (loopback; 0.0.0.0 = every interface, an explicit choice);
    max_peers: senders admitted per link besides its configured remote; peer_timeout: s of silence after
    which a peer gives up its place; data_rate: bytes/s a link sends at most, all its targets together."""

    bind: str = "127.0.0.1"
    max_peers: int = 4
    peer_timeout: float = 10.0
    data_rate: float = 100_000.0

    @classmethod
    def from_config(cls, links: LinksConfig) -> LinkPolicy:
        return cls(links.bind, links.max_peers, links.peer_timeout, links.data_rate)


@dataclass(frozen=True)
class LinkSpec:
    """One GCS link: short name ('gcs' or 'off'), connection string, our local port (0 = any), log name."""

    name: str
    endpoint: str
    local_port: int
    label: str


class LinkBudget:
    """A token bucket of `rate` bytes/s holding at most `burst_s` seconds of it. Every datagram the link
    sends is charged (the balance may go negative); optional traffic waits for `available`."""

    def __init__(self, rate: float, burst_s: float = 0.25) -> None:
        self.rate = float(rate)
        self.cap = self.rate * burst_s
        self.tokens = self.cap
        self.t: float | None = None

    def _refill(self, now: float) -> None:
        if self.t is not None and now > self.t:
            self.tokens = min(self.cap, self.tokens + (now - self.t) * self.rate)
        self.t = now if self.t is None else max(self.t, now)

    def charge(self, now: float, nbytes: int) -> None:
        self._refill(now)
        self.tokens -= nbytes

    def available(self, now: float, nbytes: int) -> bool:
        """True when `nbytes` fit in the balance now."""
        self._refill(now)
        return self.tokens >= nbytes


class ReplyCredit:
    """What a stranger may still be sent: CREDIT_FACTOR × the bytes it sent, at most CREDIT_CAP banked,
    for at most CREDIT_ADDRESSES addresses (the longest-unheard one is forgotten first)."""

    def __init__(self) -> None:
        self._credit: dict[tuple, int] = {}

    def earn(self, addr: tuple, nbytes: int) -> None:
        c = self._credit.pop(addr, 0)
        if len(self._credit) >= CREDIT_ADDRESSES:
            del self._credit[next(iter(self._credit))]
        self._credit[addr] = min(CREDIT_CAP, c + CREDIT_FACTOR * nbytes)

    def spend(self, addr: tuple, nbytes: int) -> bool:
        """Take `nbytes` from the credit of `addr`; False (nothing taken) when it has less."""
        c = self._credit.get(addr, 0)
        if c < nbytes:
            return False
        self._credit[addr] = c - nbytes
        return True

    def __len__(self) -> int:
        return len(self._credit)


class LinkSchedule:
    """The stream state of one link, kept by `attctl.gcs.streams.StreamScheduler` once it is attached.

    overrides: stream → Hz set on this link by MAV_CMD_SET_MESSAGE_INTERVAL (0 = off; absent: the
    ATC_SR_* parameter's rate); next_due: stream → stream-clock s (`attctl.gcs.streams.StreamClock`: sim
    time in lockstep, else monotonic); due: the streams the scheduler's current pass sends on this link;
    burst_bytes / burst_msgs: bytes and messages of one burst of each stream to one target, as last sent;
    rate_mult: the factor (≤ 1) by which the streams are slowed to fit the data rate (bytes per wall
    second, whatever the stream clock's speed)."""

    def __init__(self) -> None:
        self.attached = False
        self.overrides: dict[str, float] = {}
        self.next_due: dict[str, float] = {}
        self.due: frozenset[str] = frozenset()
        self.burst_bytes: dict[str, int] = {}
        self.burst_msgs: dict[str, int] = {}
        self.rate_mult = 1.0
        self._burst: tuple[str, float] | None = None

    def rate(self, stream: str, param_rates: dict[str, float]) -> float:
        """The rate this link asks of `stream` (Hz): its override, else the parameter's."""
        return self.overrides.get(stream, param_rates.get(stream, 0.0))

    def note_sent(self, stream: str, now: float, nbytes: int) -> None:
        """One message of `stream` went out at `now` (the messages of one burst share `now`)."""
        if self._burst == (stream, now):
            self.burst_bytes[stream] += nbytes
            self.burst_msgs[stream] += 1
        else:
            self._burst = (stream, now)
            self.burst_bytes[stream] = nbytes
            self.burst_msgs[stream] = 1


class ParamQueue:
    """Parameter messages a link still owes: whole lists (requester address → next index; at most
    `max_lists` requesters, a new one displacing the oldest) and announcements (name → the one target
    that already has the value, or None: its PARAM_VALUE goes to every other target of the link, each
    name once however often it was marked)."""

    def __init__(self, max_lists: int) -> None:
        self.max_lists = max(1, max_lists)
        self.lists: dict[tuple, int] = {}
        self.announce: dict[str, tuple | None] = {}

    def request_list(self, addr: tuple) -> None:
        """A list for `addr`: PX4's `_HASH_CHECK` first (position −1), then every parameter; a request while
        its list is under way restarts it without the hash (as PX4: "a restart should skip the hash check")."""
        start = -1 if addr not in self.lists else 0
        self.lists.pop(addr, None)
        if len(self.lists) >= self.max_lists:
            del self.lists[next(iter(self.lists))]
        self.lists[addr] = start

    def mark(self, name: str, skip: tuple | None = None) -> None:
        """Announce `name`, except to `skip` (the requester, just answered) unless another mark wants it too."""
        if name in self.announce and self.announce[name] != skip:
            skip = None
        self.announce[name] = skip

    def __bool__(self) -> bool:
        return bool(self.lists or self.announce)


class GcsLink:
    """One GCS UDP link: its codec, peers, strangers' credit, byte budget, stream schedule, parameter queue."""

    def __init__(self, spec: LinkSpec, codec: mio.MavCodec, tap: Callable[[bytes], None] | None,
                 policy: LinkPolicy, counters: Counter[str]) -> None:
        self.spec = spec
        self.name = spec.name
        self.codec = codec
        self.tap = tap
        self.policy = policy
        self.counters = counters
        self.udp: UdpLink | None = None
        self.credit = ReplyCredit()
        self.budget = LinkBudget(policy.data_rate)
        self.schedule = LinkSchedule()
        self.param_out = ParamQueue(policy.max_peers + 1)

    def open(self) -> None:
        self.udp = UdpLink(self.spec.endpoint, local_port=self.spec.local_port, name=self.spec.label,
                           auto_peers=False, max_peers=self.policy.max_peers, peer_timeout=self.policy.peer_timeout,
                           bind_host=self.policy.bind)

    @property
    def local_port(self) -> int:
        assert self.udp is not None
        return int(self.udp.local_address[1])

    # -- who -------------------------------------------------------------------------------------------

    def trusts(self, addr: tuple, now: float) -> bool:
        """True for the configured remote and the live admitted peers."""
        udp = self.udp
        assert udp is not None
        return udp.is_remote(addr) or udp.peers.is_live(addr, now)

    def admit(self, addr: tuple, now: float) -> bool:
        """Offer `addr` a place among the peers; True when it has one (the remote needs none)."""
        udp = self.udp
        assert udp is not None
        if udp.is_remote(addr):
            return True
        known = addr in udp.peers
        if udp.add_peer(addr, now):
            if not known:
                self.counters["peer_admitted"] += 1
            return True
        self.counters["peer_refused"] += 1
        return False

    def refresh(self, addr: tuple, now: float) -> None:
        """A known peer was heard at `now` (nobody new is added)."""
        assert self.udp is not None
        self.udp.peers.refresh(addr, now)

    def targets(self, now: float) -> list[tuple]:
        """Where a broadcast goes: the remote and the live peers."""
        assert self.udp is not None
        return self.udp.targets(now)

    # -- sending -----------------------------------------------------------------------------------------

    def send(self, now: float, name: str, *args: Any, addr: tuple | None = None) -> bool:
        """Encode message `name` and send it to `addr`, or to every target of the link; True when sent.

        A telemetry-stream message goes out (to every target) only in a pass in which the link's schedule
        has its stream due; a message to a stranger only within its credit (else it is counted in
        `reply_dropped` and not sent). Every datagram is charged to the link's budget."""
        udp = self.udp
        assert udp is not None
        sched = self.schedule
        stream = STREAM_OF_MESSAGE.get(name) if addr is None else None
        if stream is not None and sched.attached and stream not in sched.due:
            return False
        pkt = self.codec.encode(name, *args)
        if addr is not None and not self.trusts(addr, now) and not self.credit.spend(addr, len(pkt)):
            self.counters["reply_dropped"] += 1
            return False
        n = udp.send(pkt, now, addr)
        self.budget.charge(now, n * len(pkt))
        if stream is not None:
            sched.note_sent(stream, now, len(pkt))
        if self.tap is not None:
            self.tap(pkt)
        return True

    def close(self) -> None:
        if self.udp is not None:
            self.udp.close()


@dataclass(frozen=True)
class Peer:
    """Who sent a message: the link, its address and its MAVLink ids; `admitted`: the link's configured
    remote or one of its admitted peers (else a stranger). `reply` answers it alone."""

    link: GcsLink
    addr: tuple
    system: int
    component: int
    admitted: bool = False

    def reply(self, now: float, name: str, *args: Any) -> bool:
        return self.link.send(now, name, *args, addr=self.addr)


class GcsLinks:
    """Both GCS links: `open()` binds them, `broadcast()` sends a message to every target of both.

    `counters` is shared with the receiver (it appears in the daemon's counters); `last_heartbeat` holds
    the arguments of the newest HEARTBEAT broadcast (a stranger's HEARTBEAT is answered with it)."""

    def __init__(self, specs: tuple[LinkSpec, ...], sysid: int, compid: int, key: bytes | None, link_id: int,
                 tap: Callable[[bytes], None] | None = None, signing_clock: Callable[[], float] | None = None,
                 policy: LinkPolicy | None = None) -> None:
        self.sysid, self.compid, self.link_id = sysid, compid, link_id
        self.signing_clock = signing_clock
        self.signing_state: SigningState | None = None
        self.policy = policy if policy is not None else LinkPolicy()
        self.counters: Counter[str] = Counter()
        self.links = tuple(GcsLink(s, self._codec(i), tap, self.policy, self.counters) for i, s in enumerate(specs))
        self.by_name = {lk.name: lk for lk in self.links}
        self.signing = False
        self.last_heartbeat: tuple | None = None
        if key is not None:
            self.sign_with(key)

    def _codec(self, i: int) -> mio.MavCodec:
        return mio.MavCodec(self.sysid, self.compid, link_id=(self.link_id + i) % 256, signing=self.signing_state)

    def sign_with(self, key: bytes) -> None:
        """Turn signing on with `key` (before `open()`, before anything was sent or received: the daemon reads
        its key file when it opens, not when it is built): one new `SigningState` and each link's codec
        signing with its own link id."""
        self.signing_state = (SigningState(key) if self.signing_clock is None
                              else SigningState(key, self.signing_clock))
        for i, lk in enumerate(self.links):
            lk.codec = self._codec(i)
        self.signing = True

    def __iter__(self) -> Iterator[GcsLink]:
        return iter(self.links)

    def open(self) -> None:
        for lk in self.links:
            lk.open()

    def broadcast(self, now: float, name: str, *args: Any) -> None:
        """Send message `name` on both links, to every target (a stream message only where it is due)."""
        if name == "heartbeat":
            self.last_heartbeat = args
        for lk in self.links:
            lk.send(now, name, *args)

    def announce(self, name: str, answered: Peer | None = None) -> None:
        """PARAM_VALUE of parameter `name` to every target of both links at the next parameter pass, but
        the requester `answered` (already sent the value)."""
        for lk in self.links:
            lk.param_out.mark(name, answered.addr if answered is not None and answered.link is lk else None)

    def peer_counts(self) -> dict[str, int]:
        return {lk.name: (len(lk.udp.peers) if lk.udp is not None else 0) for lk in self.links}

    def close(self) -> None:
        for lk in self.links:
            lk.close()
