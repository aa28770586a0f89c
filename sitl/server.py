"""The SITL plant emulator: the quadrotor attitude plant served over MAVLink 2 / UDP.

`attctl sitl [-c FILE] [--set KEY=VALUE]...` and `python -m sitl` run `main()`.

Protocol (DESIGN.md, "Links and messages"):
- We bind UDP `sim.host:sim.port` (127.0.0.1:4560) and serve one *client* at a time
  (`sitl.admission.ClientLatch`): everything we send goes to it, nothing before one is
  known. Signing (`signing.key_file`): everything we send is signed and only validly
  signed, fresh messages count (`sitl.admission.SigningPolicy`).
- The datagrams (`sitl.wire`): the state (ATTITUDE + HIL_STATE_QUATERNION, sim time in
  µs) and `HEARTBEAT` at `sim.heartbeat_hz` wall, sent by `sitl.traffic.Outbox`; the
  HIL_ACTUATOR_CONTROLS read by `sitl.traffic.Intake`, controls sanitised to [0, 1] and counted.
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
- SIGINT/SIGTERM: exit 0 printing the counters (`sitl.counters.SitlCounters`); SIGUSR1:
  print them; a status line every `sim.status_period` wall seconds (stderr). Bad config,
  an unusable key file or a port in use: exit 2 with a message naming the problem.

Packet loss per direction (`faults.loss.*`, seeded by `faults.seed`) is injected in
`sitl.traffic`, from independent random streams, so loss never changes the sensor noise.
The simulated vehicle (rotors, plant, faults, observation) is `sitl.vehicle.Vehicle`, the
truth record `sitl.truth`; the minimal lockstep client is `sitl.client.SimClient`.
Times are `time.monotonic()` seconds.
"""

from __future__ import annotations

import json
import math
import os
import select
import socket
import struct
import sys
import time
from collections.abc import Sequence
from typing import Any, TextIO

from attctl.mavlink.udp import Endpoint, UdpLink
from sitl.admission import ClientLatch, SigningPolicy
from sitl.config import SitlConfig
from sitl.counters import SitlCounters
from sitl.housekeeping import Housekeeping, PlantRun
from sitl.traffic import Intake, Outbox
from sitl.truth import TruthOutput
from sitl.vehicle import Vehicle
from sitl.wire import ARMED_FLAG, Actuation, SitlWire, sanitise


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
    """The UDP MAVLink endpoint wrapping a `Vehicle`: the lockstep or real-time serving loop over the client
    of `latch`, what `outbox` sends and `intake` reads, the housekeeping (heartbeat, status line, SIGUSR1)."""

    def __init__(self, cfg: SitlConfig, log: TextIO | None = None) -> None:
        self.cfg = cfg
        self.log = log if log is not None else sys.stderr
        self.counters = SitlCounters()
        policy = SigningPolicy(cfg, self.counters)
        self.signing = policy.state
        self.vehicle = Vehicle(cfg)
        self.truth = TruthOutput(cfg)
        try:
            # no peer table: the one client is sitl.admission.ClientLatch's, and what is sent goes to it by
            # address (sitl.traffic.Outbox); a stranger's datagram is remembered nowhere
            self.link = UdpLink(Endpoint("in", cfg.sim.host, cfg.sim.port), name="sitl", auto_peers=False)
        except OSError:
            self.truth.close()
            raise
        self.sock: socket.socket = self.link.sock
        self.port = self.link.local_address[1]
        self.latch = ClientLatch(cfg, self.sock, self.counters, self.log)
        self.wire = SitlWire(cfg.sim.sysid, cfg.sim.compid, self.signing, cfg.signing.link_id, self.vehicle.n)
        self.outbox = Outbox(cfg, self.sock, self.latch, self.wire, self.vehicle, self.counters)
        self.intake = Intake(cfg, self.wire, self.latch, policy, self.counters, self._on_new_client)
        self.stop = False
        self.exit_code = 0
        self.truth.start_telemetry(lambda m: (self.log.write(f"sitl: {m}\n"), self.log.flush()))
        self.speed = cfg.sim.speed_factor
        self.house = Housekeeping(cfg, lambda: self.outbox.heartbeat(), self.status)
        self.plant_run = PlantRun(cfg, self.vehicle, self.truth, self.counters)
        self.outbox.build_state()

    # -- the client (the latch's) -----------------------------------------------------
    @property
    def client(self) -> tuple | None:
        """The address served, None before one is known."""
        return self.latch.client

    @property
    def client_seen(self) -> float:
        """Monotonic s of the client's last accepted datagram."""
        return self.latch.client_seen

    @client_seen.setter
    def client_seen(self, now: float) -> None:
        self.latch.client_seen = now

    @property
    def client_timeout(self) -> float:
        """`sim.client_timeout`, wall s."""
        return self.latch.client_timeout

    @property
    def _recverr(self) -> bool:
        """True when the socket queues ICMP errors (IP_RECVERR)."""
        return self.latch.recverr

    # -- messages (the outbox's, the intake's) ---------------------------------------------
    @property
    def _state(self) -> bytes:
        """The last state datagram built."""
        return self.outbox.state

    def _build_state(self) -> bytes:
        """The state datagram for the current sim time (`Outbox.build_state`)."""
        return self.outbox.build_state()

    def _receive(self, data: bytes, addr: tuple) -> list[Actuation]:
        """One datagram → actuator messages in it (time_usec, controls, mode); nothing from a foreign sender."""
        return self.intake.receive(data, addr)

    def _actuators(self, data: bytes, addr: tuple) -> list[Actuation]:
        """The actuator messages of one datagram (`Intake.actuators`: the client's fast path first)."""
        return self.intake.actuators(data, addr)

    def _on_new_client(self, send_state: bool) -> None:
        """Log the new client; in lockstep, a client that only said HEARTBEAT gets the current
        state at once (it is waiting for one)."""
        client = self.latch.client
        assert client is not None
        self.log.write(f"sitl: client {client[0]}:{client[1]}\n")
        self.log.flush()
        if send_state and self.cfg.sim.mode == "lockstep":
            self.outbox.resend_state()
            self._last_sent = time.monotonic()

    def _apply(self, controls: Sequence[float], mode: int) -> None:
        c = sanitise(controls, self.counters, self.vehicle.n)
        self.vehicle.set_command(c, bool(mode & ARMED_FLAG))

    # -- housekeeping -------------------------------------------------------------
    def status(self, prefix: str = "sitl: status") -> None:
        """Write the counters line (sim time in s) to the log."""
        self.counters.state_clamped = self.vehicle.state_clamped
        self.log.write(f"{prefix} t={self.vehicle.t:.3f}s {self.counters.line()}\n")
        self.log.flush()

    def _housekeeping(self, now: float) -> float:
        """Heartbeat, status line, SIGUSR1; returns the next wall time it is due."""
        self.latch.read_errors()  # also what a poll that reported only an error left behind
        return self.house.run(now)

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
        self.house.start(time.monotonic())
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
        if self.plant_run.step():
            self.stop = True

    def _spin_for_answer(self, poll_now: Any, window: float) -> bool:
        """Busy-poll the socket up to `window` s (monotonic); True when a datagram is waiting. An error
        reported with no datagram waiting (ICMP, IP_RECVERR) is read (`ClientLatch.read_errors`) and the spin
        goes on."""
        end = time.monotonic() + window
        ready = poll_now(0)
        while time.monotonic() < end:
            if ready:
                if ready[0][1] & select.POLLIN:
                    return True
                self.latch.read_errors()
            os.sched_yield()  # the daemon may be waiting for this CPU on a busy machine
            ready = poll_now(0)
        return bool(ready)

    def _lockstep_step(self, pace: _Pace) -> None:
        """The answer to the current state came: apply it, integrate one step, pace, send the next state."""
        self._step()
        state = self.outbox.build_state()
        pace.wait(self.vehicle.k, self.counters)
        self.outbox.send(state, state=True)
        self._last_sent = time.monotonic()

    def _lockstep(self) -> None:
        veh = self.vehicle
        sock = self.sock
        resend = self.cfg.sim.resend_timeout
        pace = _Pace(self.speed, self.cfg.sim.dt, veh.k)
        next_house = self._housekeeping(time.monotonic())
        monotonic = time.monotonic
        counters = self.counters
        latch = self.latch
        actuators = self.intake.actuators
        # Wake up at least every `tick` s to resend, heartbeat and check signals.
        tick = min(resend / 2.0, 0.05, self.house.hb_period / 2.0)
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
            if now >= next_house or self.house.counters_wanted:
                next_house = self._housekeeping(now)
            if latch.client is not None and now - self._last_sent >= resend:
                if self._last_sent > -math.inf:
                    counters.resends += 1
                self.outbox.resend_state()
                self._last_sent = now
                pace.restart(now, veh.k)  # a pause: do not catch up
            if spin > 0.0:  # busy-poll a bounded window first: no cross-process wake-up when the answer is quick
                spin_hit = self._spin_for_answer(poll.poll, spin if spin_hit else min(spin, 50e-6))
            try:  # blocking, bounded by SO_RCVTIMEO (one syscall per datagram)
                data, addr = recvfrom(4096)
            except OSError:  # timeout, interrupted, or ICMP port unreachable from a client that went away
                self.latch.read_errors()
                continue
            for t_us, controls, mode in actuators(data, addr):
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
                self.latch.read_errors()
                continue
            acts = self.intake.receive(data, addr)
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
            if now >= next_house or self.house.counters_wanted:
                next_house = self._housekeeping(now)
            if self._drain_commands():
                last_cmd, timed_out = now, False
            if not timed_out and now - last_cmd > cmd_timeout:
                timed_out = True
                self.counters.command_timeouts += 1
                veh.set_command((0.0,) * veh.n, veh.armed)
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
                    self.outbox.send(self.outbox.build_state(), state=True)
            # Wait for the next step or an input.
            if paced:
                due = anchor_wall + (veh.k + 1 - anchor_k) * dt / speed
                wait = min(due, next_house) - time.monotonic()
                if wait > 0:
                    ev = poll.poll(min(wait, 0.1) * 1000.0)
                    if ev and ev[0][1] & select.POLLERR:
                        self.latch.read_errors()
