"""The GCS side of the daemon built alone for unit tests: both links on real loopback UDP sockets (OS-chosen
ports), the receiver, the command and parameter handlers, the stream scheduler; a fake vehicle; a remote
socket where each link sends; helpers to pack, send, and collect what came back. No daemon, no SITL."""

from __future__ import annotations

import os
import select
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2

from attctl.config.schema import load_config
from attctl.config.sections import AttctlConfig
from attctl.control.events import EventSink, Result, Severity
from attctl.gcs.commands import CommandHandler
from attctl.gcs.links import GcsLinks, LinkPolicy, LinkSpec
from attctl.gcs.params import ParamService
from attctl.gcs.receiver import GcsReceiver
from attctl.gcs.streams import StreamScheduler
from attctl.params.table import LiveSettings


class FakeVehicle:
    """Accepts every arm / mode request and remembers them."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def arm(self, now: float, arm: bool, forced: bool = False) -> Result:
        self.calls.append(("arm", arm))
        return Result.ACCEPTED

    def set_mode(self, now: float, mode: str, why: str) -> Result:
        self.calls.append(("mode", mode))
        return Result.ACCEPTED


def bound(host: str = "127.0.0.1") -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    s.setblocking(False)
    return s


def drain(sock: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65535))
        except (BlockingIOError, InterruptedError):
            return out


def decode(datagrams: list[bytes]) -> list[Any]:
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    out = []
    for d in datagrams:
        out += [m for m in (rx.parse_buffer(d) or []) if m.get_type() != "BAD_DATA"]
    return out


@dataclass
class Stack:
    links: GcsLinks
    receiver: GcsReceiver
    params: ParamService
    commands: CommandHandler
    scheduler: StreamScheduler
    vehicle: FakeVehicle
    remotes: dict[str, socket.socket]
    events: list[tuple[str, Severity]] = field(default_factory=list)
    logs: list[str] = field(default_factory=list)
    tapped: list[bytes] = field(default_factory=list)
    sockets: list[socket.socket] = field(default_factory=list)

    def port(self, link: str = "gcs") -> int:
        return self.links.by_name[link].local_port

    def socket(self, host: str = "127.0.0.1") -> socket.socket:
        s = bound(host)
        self.sockets.append(s)
        return s

    def send(self, sock: socket.socket, packets: list[bytes], link: str = "gcs") -> None:
        """Send `packets` from `sock` to `link` and let the receiver handle all of them (bounded)."""
        for p in packets:
            sock.sendto(p, ("127.0.0.1", self.port(link)))
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            now = time.monotonic()
            self.receiver.handle(now, now + 0.05)
            if not (self.receiver.backlog or self.receiver.stranger_backlog):
                lk = self.links.by_name[link]
                assert lk.udp is not None
                if not select.select([lk.udp.sock], [], [], 0)[0]:
                    return
        raise AssertionError("the receiver did not get through the datagrams")

    def pump(self, seconds: float = 0.1) -> None:
        """Run the scheduler's paced work (parameter transfers) for `seconds`."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.scheduler.due(time.monotonic(), self.params.live.streams)
            time.sleep(0.002)

    def close(self) -> None:
        self.links.close()
        for s in [*self.sockets, *self.remotes.values()]:
            s.close()


def packer(src_system: int = 200, src_component: int = 190, key: bytes | None = None,
           link_id: int = 0) -> mavlink2.MAVLink:
    p = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    if key is not None:
        p.signing.secret_key, p.signing.link_id, p.signing.sign_outgoing = key, link_id, True
        p.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return p


def pack(p: mavlink2.MAVLink, msg: Any) -> bytes:
    return bytes(msg.pack(p))


def stack(key: bytes | None = None, policy: LinkPolicy | None = None, store: Any = None) -> Stack:
    cfg = load_config(AttctlConfig, None, [])
    remotes = {"gcs": bound(), "off": bound()}
    st: dict[str, Any] = {"events": [], "logs": [], "tapped": []}
    tap = st["tapped"].append
    links = GcsLinks((LinkSpec("gcs", f"udpout:127.0.0.1:{remotes['gcs'].getsockname()[1]}", 0, "GCS link"),
                      LinkSpec("off", f"udpout:127.0.0.1:{remotes['off'].getsockname()[1]}", 0, "offboard link")),
                     1, 1, key, 1, tap, policy=policy)
    links.open()
    sink = EventSink(lambda text, sev: st["events"].append((text, sev)))
    params = ParamService(LiveSettings.from_config(cfg), links, sink, st["logs"].append, lambda: 0.0, store)
    scheduler = StreamScheduler(time.monotonic())
    vehicle = FakeVehicle()
    commands = CommandHandler(vehicle, lambda now, name, peer: None, params, scheduler, None, sink, 1)
    receiver = GcsReceiver(links, 1, 1, commands, params, sink, lambda now, peer, m: None,
                           lambda now, mode: vehicle.set_mode(now, mode, "SET_MODE"), lambda now: 0, tap,
                           st["logs"].append)
    return Stack(links, receiver, params, commands, scheduler, vehicle, remotes, st["events"], st["logs"],
                 st["tapped"])


def until_quiet(sock: socket.socket, seconds: float = 0.3) -> Iterator[bytes]:
    """What arrives on `sock` until nothing has for `seconds` (bounded to 5 s)."""
    end = time.monotonic() + 5.0
    quiet_since = time.monotonic()
    while time.monotonic() < end and time.monotonic() - quiet_since < seconds:
        got = drain(sock)
        if got:
            quiet_since = time.monotonic()
            yield from got
        time.sleep(0.005)
