"""The node's MAVLink side: the daemon's offboard link, spoken as an onboard computer (mavros' role for PX4).

The node listens on a loopback UDP port (`udpin:127.0.0.1:14540` by default, where the daemon's offboard link
sends; attctl.mavlink.udp.UdpLink) and sends only to the address the vehicle's (system `target_sysid`,
component 1) latest HEARTBEAT came from, so a daemon that restarts from another local port is taken up again
at its first HEARTBEAT, and nobody else who writes to the port is ever answered. It sends a
HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) each second so that the daemon admits it as a peer, setpoints as
SET_ATTITUDE_TARGET, commands as COMMAND_LONG (answered by COMMAND_ACK) and parameters as PARAM_SET /
PARAM_REQUEST_READ (answered by PARAM_VALUE). One reader thread; callers wait on its results with bounded
timeouts, resending each second. Time: `time.monotonic()` s for liveness and waits.
"""

from __future__ import annotations

import select
import threading
import time
from collections.abc import Callable
from typing import Any

from attctl.mavlink import codec as mio
from attctl.mavlink.udp import Endpoint, UdpLink

#: SET_ATTITUDE_TARGET type_mask bits: body rates ignored (roll, pitch, yaw), thrust ignored.
RATES_IGNORED = 1 | 2 | 4
THRUST_IGNORED = 64
#: MAV_COMP_ID_ONBOARD_COMPUTER, as mavros uses.
ONBOARD_COMPONENT = 191
#: A vehicle not heard for this long is reported lost, s.
LIVENESS_S = 3.0


def listen_endpoint(text: str) -> Endpoint:
    """`udpin:HOST:PORT` on loopback (PORT 0: any free port) → Endpoint; ValueError naming the problem."""
    kind, _, rest = text.partition(":")
    host, _, port_s = rest.rpartition(":")
    if kind != "udpin" or not host or not port_s.isdigit() or not 0 <= int(port_s) < 65536:
        raise ValueError(f"connection string {text!r}: expected udpin:HOST:PORT (PORT 0-65535)")
    return Endpoint("in", host, int(port_s))


class VehicleLink:
    """MAVLink to vehicle `target_sysid` (component 1) over a UDP port on loopback. `open()` binds,
    `start()` runs the reader thread, `close()` stops it. Constructors do no I/O."""

    def __init__(self, target_sysid: int, listen: str = "udpin:127.0.0.1:14540", source_system: int = 191,
                 log: Callable[[str], None] = print) -> None:
        self.target = int(target_sysid)
        self.listen = listen
        self.log = log
        self.codec = mio.MavCodec(source_system, ONBOARD_COMPONENT)
        self.link: UdpLink | None = None
        self._cond = threading.Condition()
        self._acks: dict[int, tuple[int, int]] = {}        # command → (result, arrival count)
        self._params: dict[str, tuple[float, int]] = {}   # name → (value, arrival count)
        self._arrivals = 0
        self.heard_at: float | None = None                 # monotonic s of the vehicle's last HEARTBEAT
        self.heard_from: tuple | None = None               # the address it came from
        #: how many times the vehicle was (re)gained: its first HEARTBEAT, one from a new address (a restarted
        #: daemon), or one after LIVENESS_S of silence
        self.contacts = 0
        self._io = threading.Lock()                        # the codec and the link are used from several threads
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.setpoints_sent = 0
        self._boot = time.monotonic()

    # --- lifecycle ---------------------------------------------------------------------------------------
    def open(self) -> VehicleLink:
        self.link = UdpLink(listen_endpoint(self.listen), peer_timeout=LIVENESS_S, name="ros2 offboard link",
                            auto_peers=False)
        return self

    @property
    def port(self) -> int:
        assert self.link is not None
        return int(self.link.local_address[1])

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="attctl-ros2-mavlink", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.link is not None:
            self.link.close()

    def connected(self, now: float) -> bool:
        return self.heard_at is not None and now - self.heard_at <= LIVENESS_S

    # --- the reader thread -------------------------------------------------------------------------------
    def _run(self) -> None:
        link = self.link
        assert link is not None
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self._send("heartbeat", mio.MAV.MAV_TYPE_ONBOARD_CONTROLLER, mio.MAV.MAV_AUTOPILOT_INVALID, 0, 0,
                           mio.MAV.MAV_STATE_ACTIVE)
                next_hb = now + 1.0
            ready, _, _ = select.select([link.fileno()], [], [], min(0.1, max(0.0, next_hb - now)))
            if not ready:
                continue
            with self._io:
                received = link.recv(time.monotonic())
                msgs = [(m, addr) for data, addr in received for m in self.codec.decode(data)]
            for m, addr in msgs:
                self._handle(m, addr)

    def _handle(self, m: mio.MAVLinkMessage, addr: tuple) -> None:
        if m.get_srcSystem() != self.target:
            return
        t = m.get_type()
        with self._cond:
            self._arrivals += 1
            if t == "HEARTBEAT" and m.get_srcComponent() == 1:
                now = time.monotonic()
                if addr != self.heard_from or not self.connected(now):
                    self.contacts += 1
                self.heard_at, self.heard_from = now, addr
            elif t == "COMMAND_ACK":
                self._acks[int(m.command)] = (int(m.result), self._arrivals)
            elif t == "PARAM_VALUE":
                name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
                self._params[name.rstrip("\x00")] = (float(m.param_value), self._arrivals)
            else:
                return
            self._cond.notify_all()

    def _send(self, name: str, *args: object) -> int:
        """Encode message `name` and send it to the vehicle: the address its latest HEARTBEAT came from (nobody
        else, however many write to this port); 0 before it is heard."""
        assert self.link is not None
        to = self.heard_from
        if to is None:
            return 0
        with self._io:
            return self.link.send(self.codec.encode(name, *args), time.monotonic(), addr=to)

    def _exchange(self, send: Callable[[], None], got: Callable[[int], Any], timeout: float) -> Any:
        """Send, then wait for `got(since)` to give a non-None answer; resend each second; None on timeout."""
        end = time.monotonic() + timeout
        while True:
            with self._cond:
                since = self._arrivals
            send()
            resend = min(end, time.monotonic() + 1.0)
            with self._cond:
                while True:
                    answer = got(since)
                    if answer is not None:
                        return answer
                    left = resend - time.monotonic()
                    if left <= 0:
                        break
                    self._cond.wait(left)
            if time.monotonic() >= end:
                return None

    # --- what the node asks for --------------------------------------------------------------------------
    def command(self, command: int, params: tuple[float, ...], timeout: float = 5.0) -> int | None:
        """COMMAND_LONG `command` with up to 7 params → the MAV_RESULT of its COMMAND_ACK (None: no answer)."""
        p = (list(params) + [0.0] * 7)[:7]

        def got(since: int) -> int | None:
            ack = self._acks.get(command)
            return ack[0] if ack is not None and ack[1] > since else None

        def send() -> None:
            self._send("command_long", self.target, 1, command, 0, *p)

        result = self._exchange(send, got, timeout)
        return None if result is None else int(result)

    def arm(self, armed: bool, timeout: float = 5.0) -> int | None:
        return self.command(mio.MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if armed else 0.0,), timeout)

    def set_mode(self, main: int, sub: int, timeout: float = 5.0) -> int | None:
        """MAV_CMD_DO_SET_MODE with PX4's custom mode (param1 = 1: custom mode enabled; main, sub)."""
        return self.command(mio.MAV.MAV_CMD_DO_SET_MODE, (1.0, float(main), float(sub)), timeout)

    def _param_answer(self, name: str) -> Callable[[int], float | None]:
        def got(since: int) -> float | None:
            v = self._params.get(name)
            return v[0] if v is not None and v[1] > since else None

        return got

    def read_param(self, name: str, timeout: float = 5.0) -> float | None:
        """PARAM_REQUEST_READ → the PARAM_VALUE's value (None: no answer)."""
        def send() -> None:
            self._send("param_request_read", self.target, 1, name.encode(), -1)

        v = self._exchange(send, self._param_answer(name), timeout)
        return None if v is None else float(v)

    def set_param(self, name: str, value: float, timeout: float = 5.0) -> float | None:
        """PARAM_SET → the value the vehicle echoes (its new value, or the unchanged one if it refused)."""
        def send() -> None:
            self._send("param_set", self.target, 1, name.encode(), float(value), mio.MAV.MAV_PARAM_TYPE_REAL32)

        v = self._exchange(send, self._param_answer(name), timeout)
        return None if v is None else float(v)

    def send_setpoint(self, q_ned_frd: tuple[float, float, float, float], thrust: float | None) -> int:
        """SET_ATTITUDE_TARGET: attitude (w, x, y, z) of body FRD in NED, body rates ignored, normalised
        thrust [0, 1] (ignored when None). How many datagrams went out (0 before the vehicle is heard)."""
        mask = RATES_IGNORED | (THRUST_IGNORED if thrust is None else 0)
        ms = int((time.monotonic() - self._boot) * 1000) & 0xFFFFFFFF
        n = self._send("set_attitude_target", ms, self.target, 1, mask, list(q_ned_frd), 0.0, 0.0, 0.0,
                       0.0 if thrust is None else float(thrust))
        self.setpoints_sent += n
        return n
