"""The machine's floor: the UDP round trip between two processes on 127.0.0.1, and the host it was measured on.

Hosts differ 2–3× in speed, so an absolute figure (ticks per second, µs per tick) says as much about the
machine as about the code. `floor_figures` measures, in the same run as the rest of the bench, what a
lockstep step can never beat: one datagram the size of the SITL's state (ATTITUDE + HIL_STATE_QUATERNION)
from this process to a peer process and one the size of a HIL_ACTUATOR_CONTROLS back, with nothing computed
on either side. Two ways of waiting, each side the same:

- `blocking`: recv on a socket with a timeout (CPython polls, then reads: the daemon's select, then recv), so
  every answer is a cross-process wake-up;
- `busy`: non-blocking recv in a loop, `sched_yield` between empty polls (what the daemon's and the SITL's
  lockstep spin does, attctl.daemon.loop.Waiter and sitl.server), so neither side sleeps.

The peer is a separate process, `python -m attctl.bench.floor --port P --mode M ...` (the `_peer` function):
it binds its own loopback socket, says hello to the parent's socket, echoes every ping's sequence number in a
reply of the controls' size, and stops on the parent's stop datagram, after `--count` replies, after `--idle`
s without a ping or at `--deadline` s, whichever comes first. Every loop here is bounded the same way.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from attctl import procs
from attctl.bench.measure import spread

MODES = ("blocking", "busy")
_SEQ = struct.Struct("<I")
_HELLO = b"H"
_STOP = b"S"
#: s the parent waits for one answer before it counts the ping lost (loopback does not lose datagrams)
ANSWER_TIMEOUT = 1.0
#: pings lost before a measurement is given up
MAX_LOST = 20
#: recv(sock, buf, until): bytes received into buf, or -1 when nothing came by `until` (time.monotonic)
Receive = Callable[[socket.socket, bytearray, float], int]


def lockstep_message_bytes() -> dict[str, int]:
    """The sizes on the wire of one lockstep step's two datagrams, packed by the encoders the SITL and the daemon
    use (attctl.mavlink.codec.FastEncoder, MAVLink 2, trailing zeros of the payload truncated) from a state in
    flight: `state` (SITL → daemon: one ATTITUDE then one HIL_STATE_QUATERNION, as sitl.server builds it) and
    `controls` (daemon → SITL: HIL_ACTUATOR_CONTROLS, armed, lockstep flag)."""
    from attctl.mavlink.codec import MAV, FastEncoder

    enc = FastEncoder(1, 1)
    t_us, ang, rates = 1_234_000, (0.01, -0.02, 0.3), (0.001, 0.002, -0.003)
    att = enc.packer("attitude")(t_us // 1000, *ang, *rates)
    hsq = enc.packer("hil_state_quaternion")(t_us, 0.99, 0.01, -0.01, 0.15, *rates, *(0,) * 11)
    ctl = enc.packer("hil_actuator_controls")(t_us, MAV.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP, 0.55, 0.52, 0.56,
                                              0.51, *(0.0,) * 12, MAV.MAV_MODE_FLAG_SAFETY_ARMED)
    return {"state": len(att) + len(hsq), "controls": len(ctl)}


def host() -> dict[str, Any]:
    """The machine the figures come from: `cpu_model` (/proc/cpuinfo `model name`, else platform.processor(),
    else None) and `cpus` (os.cpu_count())."""
    import platform

    model: str | None = None
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu_model": model or platform.processor() or None, "cpus": os.cpu_count()}


# -- both sides ---------------------------------------------------------------------------------------------


def _recv_busy(sock: socket.socket, buf: bytearray, until: float) -> int:
    """Non-blocking recv_into in a loop, sched_yield between empty polls; the byte count, or -1 at `until`
    (time.monotonic)."""
    recv, clock, yield_cpu = sock.recv_into, time.monotonic, os.sched_yield
    while True:
        try:
            return recv(buf)
        except BlockingIOError:
            if clock() >= until:
                return -1
            yield_cpu()


def _recv_blocking(sock: socket.socket, buf: bytearray, until: float) -> int:
    """recv_into on a socket with a timeout (set by the caller); the byte count, or -1 when nothing came by
    `until` (time.monotonic)."""
    while True:
        try:
            return sock.recv_into(buf)
        except TimeoutError:
            if time.monotonic() >= until:
                return -1


def _receiver(sock: socket.socket, mode: str, timeout: float) -> Receive:
    """Set the socket up for `mode` and return its receive function (`_recv_busy` or `_recv_blocking`)."""
    if mode == "busy":
        sock.setblocking(False)
        return _recv_busy
    if mode == "blocking":
        sock.settimeout(timeout)
        return _recv_blocking
    raise ValueError(f"mode must be one of {MODES}, not {mode!r}")


# -- the peer (a separate process) ----------------------------------------------------------------------------


def _peer(port: int, mode: str, reply_bytes: int, count: int, idle: float, deadline: float) -> int:
    """The echoing side: hello to 127.0.0.1:`port`, then answer each ping with `reply_bytes` bytes that start with
    its sequence number; return the number of answers. Stops on the stop datagram, after `count` answers, after
    `idle` s without a ping or `deadline` s after the start."""
    end = time.monotonic() + deadline
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.connect(("127.0.0.1", port))
        recv = _receiver(sock, mode, min(idle, 0.5))
        buf = bytearray(2048)
        reply = bytearray(max(reply_bytes, _SEQ.size))
        sock.send(_HELLO)
        answered = 0
        while answered < count:
            now = time.monotonic()
            if now >= end:
                break
            n = recv(sock, buf, min(end, now + idle))
            if n < 0 or buf[:n] == _STOP:
                break
            if n >= _SEQ.size:
                reply[:_SEQ.size] = buf[:_SEQ.size]
                sock.send(reply)
                answered += 1
    return answered


def _peer_main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m attctl.bench.floor", description="The floor's echoing peer.")
    p.add_argument("--port", type=int, required=True, help="the parent's UDP port on 127.0.0.1")
    p.add_argument("--mode", choices=MODES, required=True)
    p.add_argument("--reply-bytes", type=int, required=True)
    p.add_argument("--count", type=int, required=True, help="answers at most")
    p.add_argument("--idle", type=float, default=5.0, help="s without a ping before stopping")
    p.add_argument("--deadline", type=float, default=120.0, help="s after the start before stopping")
    a = p.parse_args(argv)
    n = _peer(a.port, a.mode, a.reply_bytes, a.count, a.idle, a.deadline)
    print(f"floor peer: {n} answers", file=sys.stderr)
    return 0


# -- the measuring side -----------------------------------------------------------------------------------------


def _ping_pong(sock: socket.socket, recv: Receive, n: int, warmup: int, ping_bytes: int) -> np.ndarray:
    """n + warmup round trips on a connected socket; the last n's wall times in µs (perf_counter_ns around the
    send and the matching answer). Stale answers (of a ping counted lost) are skipped."""
    ping = bytearray(max(ping_bytes, _SEQ.size))
    buf = bytearray(2048)
    out = np.empty(n)
    clock, pack_into, unpack_from, send = time.perf_counter_ns, _SEQ.pack_into, _SEQ.unpack_from, sock.send
    lost = 0
    seq = 0
    k = -warmup
    while k < n:
        seq += 1
        pack_into(ping, 0, seq)
        until = time.monotonic() + ANSWER_TIMEOUT
        t0 = clock()
        send(ping)
        while True:
            got = recv(sock, buf, until)
            if got < 0 or (got >= _SEQ.size and unpack_from(buf, 0)[0] == seq):
                break
        t1 = clock()
        if got < 0:
            lost += 1
            if lost > MAX_LOST:
                raise RuntimeError(f"floor: {lost} pings unanswered within {ANSWER_TIMEOUT:g} s")
            continue
        if k >= 0:
            out[k] = (t1 - t0) / 1000.0
        k += 1
    return out


def udp_rtt_us(mode: str, n: int, warmup: int = 200, sizes: dict[str, int] | None = None,
               cpus: tuple[int, int] | None = None) -> np.ndarray:
    """n round trips (µs each) between this process and a peer process (`_peer`), both waiting in `mode`
    ("blocking" or "busy"): a datagram of sizes["state"] bytes there, one of sizes["controls"] back
    (lockstep_message_bytes() when not given). `cpus`: (this thread's CPU, the peer's CPU) for the measurement
    (this thread's affinity is restored afterwards); None: wherever the scheduler puts them. The peer is always
    stopped before returning."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
    sz = sizes or lockstep_message_bytes()
    mine = os.sched_getaffinity(0)
    with tempfile.TemporaryDirectory(prefix="attctl-bench-floor-") as tmp, \
            procs.ChildGroup(Path(tmp), grace=2.0) as group:
        sock = group.udp_socket()
        sock.settimeout(procs.READY_TIMEOUT)
        peer = group.start("floor-peer", procs.python_argv(
            "attctl.bench.floor", "--port", str(procs.port_of(sock)), "--mode", mode,
            "--reply-bytes", str(sz["controls"]), "--count", str(n + warmup + MAX_LOST + 10)))
        try:
            if cpus is not None and peer.pid is not None:
                os.sched_setaffinity(peer.pid, {cpus[1]})
                os.sched_setaffinity(0, {cpus[0]})
            _hello(sock, peer)
            return _ping_pong(sock, _receiver(sock, mode, ANSWER_TIMEOUT), n, warmup, sz["state"])
        finally:
            os.sched_setaffinity(0, mine)
            with contextlib.suppress(OSError):
                sock.send(_STOP)
            with contextlib.suppress(subprocess.TimeoutExpired):
                peer.wait(timeout=5.0)  # else the group stops it


def _hello(sock: socket.socket, peer: procs.Child) -> None:
    """Wait for the peer's hello (its start-up included) and connect the socket to where it came from."""
    buf = bytearray(64)
    try:
        got, addr = sock.recvfrom_into(buf)
    except TimeoutError:
        raise RuntimeError(f"floor: the peer did not say hello within {procs.READY_TIMEOUT:g} s:\n"
                           f"{peer.tail()}") from None
    if buf[:got] != _HELLO:
        raise RuntimeError(f"floor: unexpected first datagram {bytes(buf[:got])!r} from {addr}")
    sock.connect(addr)


def placements() -> dict[str, tuple[int, int]]:
    """Where the two processes run for the floor: `two_cpus` (this process on the first CPU it may use, the peer on
    the last: a cross-CPU wake-up per datagram, as for the daemon on a CPU of its own) and `same_cpu` (both on the
    first). On a single-CPU machine both are that CPU."""
    allowed = sorted(os.sched_getaffinity(0))
    return {"two_cpus": (allowed[0], allowed[-1]), "same_cpu": (allowed[0], allowed[0])}


def floor_figures(runs: int, round_trips: int) -> dict[str, Any]:
    """The floor section of `attctl bench`. For each way of waiting (MODES), `runs` peers of `round_trips` round
    trips each, their samples pooled into {median, p99, max} µs: `udp_rtt_us` with the two processes on two CPUs,
    `udp_rtt_us_same_cpu` with both on one (`placements`; `cpus` says which were used); `max_steps_per_s` =
    1e6 / the median of `udp_rtt_us` (steps per second a lockstep pair could do if neither side computed
    anything); the datagram sizes (`message_bytes`). The host is not here but in the bench's meta (`host()`)."""
    sizes = lockstep_message_bytes()
    where = placements()
    rtt: dict[str, dict[str, Any]] = {"two_cpus": {}, "same_cpu": {}}
    for placement, cpus in where.items():
        for mode in MODES:
            samples = np.concatenate([udp_rtt_us(mode, round_trips, sizes=sizes, cpus=cpus) for _ in range(runs)])
            rtt[placement][mode] = spread(samples)
    return {
        "udp_rtt_us": rtt["two_cpus"],
        "udp_rtt_us_same_cpu": rtt["same_cpu"],
        "max_steps_per_s": {m: (1e6 / s["median"] if s and s["median"] > 0 else None)
                            for m, s in rtt["two_cpus"].items()},
        "cpus": {k: list(v) for k, v in where.items()},
        "message_bytes": sizes,
        "round_trips": runs * round_trips,
    }


def fraction_of_floor(steps_per_s: float | None, floor: dict[str, Any] | None, mode: str = "busy") -> float | None:
    """A lockstep rate as a fraction of the floor: steps_per_s / floor.max_steps_per_s[mode], which is the same as
    the floor's median round trip / the lockstep's wall time per step (1.0: a step costs no more than the bare
    round trip). None when either is missing."""
    if steps_per_s is None or not floor:
        return None
    top = (floor.get("max_steps_per_s") or {}).get(mode)
    return None if not top else steps_per_s / top


def in_floor_rtts(us: float | None, floor: dict[str, Any] | None, mode: str = "busy") -> float | None:
    """An in-process time (µs, e.g. a tick's median) in units of the floor's median round trip in `mode`
    (0.5: half a bare round trip). None when either is missing."""
    if us is None or not floor:
        return None
    rtt = (floor.get("udp_rtt_us") or {}).get(mode)
    return None if not rtt or rtt["median"] <= 0 else us / rtt["median"]


if __name__ == "__main__":
    sys.exit(_peer_main())
