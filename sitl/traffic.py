"""The SITL server's datagram traffic with its client, per direction: `Intake` (in) and `Outbox` (out).

Packet loss per direction (`faults.loss.state`, `faults.loss.actuator`, probabilities in [0, 1], seeded by
`faults.seed`) is injected here, from independent random streams, so loss never changes the sensor noise.

- In (`Intake`): one received datagram → the actuator messages that count. In order: the injected loss,
  a foreign sender's datagram dropped unread (`sitl.admission.ClientLatch`), the fast parse of one
  unsigned HIL_ACTUATOR_CONTROLS, else the slow decode (`sitl.wire.SitlWire.decode`) with the signing
  policy (`sitl.admission.SigningPolicy`); a valid message makes its sender the client
  (`ClientLatch.admit`). What the messages do to the vehicle is the server's.
- Out (`Outbox`): the state datagram of the vehicle's current sim time and our HEARTBEAT, sent to the
  client only (nothing before one is known); a resent state is signed anew when signing is on.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

import numpy as np

from sitl.admission import ClientLatch, SigningPolicy
from sitl.config import SitlConfig
from sitl.counters import SitlCounters
from sitl.vehicle import Vehicle
from sitl.wire import Actuation, SitlWire


class Intake:
    """The actuator messages, (time_usec µs, controls, mode), of each datagram received; `on_new_client`
    is called (with whether the new client only said HEARTBEAT, i.e. is to be sent the state now) when a
    sender becomes the client."""

    def __init__(self, cfg: SitlConfig, wire: SitlWire, latch: ClientLatch, policy: SigningPolicy,
                 counters: SitlCounters, on_new_client: Callable[[bool], None]) -> None:
        self.wire = wire
        self.latch = latch
        self.counters = counters
        self._on_new_client = on_new_client
        self._signed = policy.state is not None
        self._admits = policy.admits if self._signed else None
        self._loss_in = cfg.faults.loss.actuator
        self._fast_in = self._loss_in == 0.0 and not self._signed
        self._rng_in = np.random.default_rng([cfg.faults.seed, 2])
        self._fast = wire.fast_actuator

    def actuators(self, data: bytes, addr: tuple) -> list[Actuation]:
        """The actuator messages of one datagram; the fast path for one unsigned HIL_ACTUATOR_CONTROLS
        from the client with no injected loss and signing off."""
        latch = self.latch
        a = self._fast(data) if (addr == latch.client and self._fast_in) else None
        if a is None:
            return self.receive(data, addr)
        latch.client_seen = time.monotonic()
        self.counters.datagrams += 1
        self.counters.actuator_in += 1
        return [a]

    def receive(self, data: bytes, addr: tuple) -> list[Actuation]:
        """One datagram → actuator messages in it (time_usec, controls, mode); nothing from a foreign sender."""
        self.counters.datagrams += 1
        if self._loss_in > 0.0 and self._rng_in.random() < self._loss_in:
            self.counters.lost_actuator += 1
            return []
        now = time.monotonic()
        latch = self.latch
        if latch.foreign(addr, now):
            latch.ignore(addr, now)
            return []
        a = self._fast(data) if not self._signed else None  # unsigned only: never with signing on
        if a is None:
            return self._classify(data, addr, now)
        admitted = latch.admit(addr, now, heartbeat=False)
        if admitted is None:
            return []
        if admitted:
            self._on_new_client(False)
        self.counters.actuator_in += 1
        return [a]

    def _classify(self, data: bytes, addr: tuple, now: float) -> list[Actuation]:
        """Slow path: decode with pymavlink via MavCodec (signatures checked there when signing is on); returns
        the actuator messages (time_usec, controls, mode); a valid HEARTBEAT or HIL_ACTUATOR_CONTROLS makes the
        sender the client (the caller has ruled out a foreign one); counts the rest."""
        out, heartbeat = self.wire.decode(data, self.counters, self._admits)
        if out or heartbeat:
            admitted = self.latch.admit(addr, now, heartbeat)
            if admitted is None:
                return []
            if admitted:  # a client that only said HEARTBEAT is sent the state now; an answer is processed next
                self._on_new_client(not out)
        return out


class Outbox:
    """What we send to the client of `latch`: the state (`state`, the last one built) and the heartbeat."""

    def __init__(self, cfg: SitlConfig, sock: socket.socket, latch: ClientLatch, wire: SitlWire, vehicle: Vehicle,
                 counters: SitlCounters) -> None:
        self.sock = sock
        self.latch = latch
        self.wire = wire
        self.vehicle = vehicle
        self.counters = counters
        self._loss_out = cfg.faults.loss.state
        self._rng_out = np.random.default_rng([cfg.faults.seed, 1])
        self.state = b""

    def build_state(self) -> bytes:
        """The state datagram for the current sim time (signed with a fresh timestamp when signing is on)."""
        veh = self.vehicle
        self.state = self.wire.state(veh.t_us, veh.observe())
        return self.state

    def resend_state(self) -> None:
        """The current state again (signed: signed anew, since a receiver refuses a signature it has seen)."""
        self.send(self.build_state() if self.wire.signed else self.state, state=True)

    def send(self, data: bytes, state: bool = False) -> None:
        """`data` to the client (a `state` datagram subject to the injected state loss); nothing without one."""
        client = self.latch.client
        if client is None:
            return
        if state:
            if self._loss_out > 0.0 and self._rng_out.random() < self._loss_out:
                self.counters.lost_state += 1
                return
            self.counters.states_sent += 1
        try:
            self.sock.sendto(data, client)
        except OSError:
            self.counters.send_errors += 1
            self.latch.read_errors()

    def heartbeat(self) -> None:
        """Our HEARTBEAT, armed as the vehicle is."""
        self.send(self.wire.heartbeat(self.vehicle.armed))
