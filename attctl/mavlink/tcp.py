"""MAVLink over a TCP byte stream, as PX4 talks to its simulator (src/modules/simulation/simulator_mavlink).

- `parse_sim_endpoint(text)`: the sim link's connection string — `tcp:HOST[:PORT]` (PX4's simulator
  interface; PORT defaults to 4560) beside the UDP forms of attctl.mavlink.udp.parse_connection.
- `TcpClient`: the client side PX4 is — it connects to the simulator's listening port, retrying until the
  simulator accepts (non-blocking connects, one attempt every `retry` s), and starts again when the
  connection goes away. Its `fileno()` is an epoll descriptor that stays the same across reconnects, so
  the daemon's loop polls one file whatever the connection: readable when the connection has data, has
  just been established, or has failed.
- `TcpServer`: the simulator side (one listening socket; `accept()` hands out a connection).
- `FrameSplitter`: cuts a byte stream into MAVLink frames (v2, signed or not, and v1), resynchronising on
  garbage; the frames are then decoded by attctl.mavlink.codec (FastDecoder for the hot messages, MavCodec
  for anything else). A frame whose CRC is bad is dropped by its decoder (counted there) — the splitter only
  frames.

No MAVLink codec here: bytes in, bytes out (the codec is attctl.mavlink.codec).
"""

from __future__ import annotations

import contextlib
import errno
import select
import socket
from dataclasses import dataclass

from attctl.mavlink.udp import Endpoint, LinkError, parse_connection

#: PX4's simulator port (simulator_mavlink: `-c 4560`, the default).
PX4_SIM_PORT = 4560

_MAGIC_V2, _MAGIC_V1 = 0xFD, 0xFE
_IFLAG_SIGNED = 0x01
_MAX_OUT = 1 << 16  # bytes queued for a peer that does not read before the connection counts as broken


@dataclass(frozen=True)
class TcpEndpoint:
    """`tcp:HOST:PORT`: we connect to HOST:PORT (the simulator listens there)."""

    host: str
    port: int


def parse_sim_endpoint(text: str) -> Endpoint | TcpEndpoint:
    """`tcp:HOST[:PORT]` (PORT 4560 by default) → TcpEndpoint; the UDP forms → attctl.mavlink.udp.Endpoint.
    ValueError naming the string when it is neither."""
    s = text.strip()
    if not s.startswith("tcp:"):
        try:
            return parse_connection(s)
        except ValueError as exc:
            raise ValueError(f"{exc}, or tcp:HOST:PORT (PX4's simulator interface)") from None
    rest = s[4:]
    if rest.startswith("["):  # [v6]:port
        host, _, tail = rest[1:].partition("]")
        port_s = tail[1:] if tail.startswith(":") else ""
    elif rest.count(":") == 1:
        host, port_s = rest.split(":")
    elif ":" not in rest:
        host, port_s = rest, ""
    else:
        raise ValueError(f"connection string {text!r}: expected tcp:HOST:PORT")
    if not host:
        raise ValueError(f"connection string {text!r}: no host (expected tcp:HOST:PORT)")
    try:
        port = int(port_s) if port_s else PX4_SIM_PORT
    except ValueError as exc:
        raise ValueError(f"connection string {text!r}: port {port_s!r} is not a number") from exc
    if not (0 < port < 65536):
        raise ValueError(f"connection string {text!r}: port {port} out of range")
    return TcpEndpoint(host, port)


class TcpClient:
    """A TCP connection to `host:port` that connects (and reconnects) by itself; module docstring.

    States: "idle" (waiting `retry` s before the next attempt), "connecting" (a non-blocking connect under
    way), "connected". `progress(now)` moves them on and returns "connected" / "failed" / "lost" when that
    happened in the call (else None); `recv()` returns the bytes waiting (b"" none) and marks the connection
    lost on end of stream or an error; `send()` queues what the socket does not take at once (a peer that
    stops reading for 64 KiB loses the connection)."""

    def __init__(self, host: str, port: int, retry: float = 0.1) -> None:
        self.host, self.port, self.retry = host, port, retry
        self.state = "idle"
        self.sock: socket.socket | None = None
        self._ep = select.epoll()
        self._next_try = 0.0
        self._out = bytearray()
        self.attempts = 0
        self.connects = 0
        self.send_errors = 0
        self.bytes_in = 0
        self.bytes_out = 0
        self.last_error = ""
        try:
            fam = socket.AF_INET6 if ":" in host else socket.AF_INET
            self._addr = socket.getaddrinfo(host, port, fam, socket.SOCK_STREAM)[0][4]
            self._fam = fam
        except socket.gaierror as exc:
            self._ep.close()
            raise LinkError(f"sim link: cannot resolve host {host!r}: {exc.strerror}") from exc

    def fileno(self) -> int:
        return self._ep.fileno()

    @property
    def local_port(self) -> int:
        if self.sock is None:
            return 0
        try:
            return int(self.sock.getsockname()[1])
        except OSError:
            return 0

    def _drop(self, why: str) -> None:
        s, self.sock = self.sock, None
        if s is not None:
            with contextlib.suppress(OSError, ValueError):
                self._ep.unregister(s.fileno())
            s.close()
        self._out.clear()
        self.last_error = why
        self.state = "idle"

    def _start(self, now: float) -> None:
        self.attempts += 1
        self._next_try = now + self.retry
        s = socket.socket(self._fam, socket.SOCK_STREAM)
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # as PX4: every message goes at once
        err = s.connect_ex(self._addr)
        self.sock = s
        self._ep.register(s.fileno(), select.EPOLLOUT | select.EPOLLIN)
        self.state = "connecting"
        if err not in (0, errno.EINPROGRESS, errno.EAGAIN):
            self._drop(errno.errorcode.get(err, str(err)))

    def progress(self, now: float) -> str | None:
        """Start an attempt when one is due; finish one that completed (module docstring)."""
        if self.state == "idle":
            if now >= self._next_try:
                self._start(now)
            if self.state == "idle":
                return None
        if self.state == "connecting":
            s = self.sock
            assert s is not None
            _, w, x = select.select([], [s], [s], 0)
            if not w and not x:
                return None
            err = s.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err:
                self._drop(errno.errorcode.get(err, str(err)))
                return "failed"
            self._ep.modify(s.fileno(), select.EPOLLIN)
            self.state = "connected"
            self.connects += 1
            return "connected"
        return None

    def recv(self, limit: int = 1 << 16) -> bytes:
        """Bytes waiting on the connection (b"" when none or not connected); end of stream or an error drops
        the connection (`state` back to "idle", `last_error` says why)."""
        s = self.sock
        if s is None or self.state != "connected":
            return b""
        try:
            data = s.recv(limit)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            self._drop(exc.strerror or type(exc).__name__)
            return b""
        if not data:
            self._drop("closed by the simulator")
            return b""
        self.bytes_in += len(data)
        return data

    def send(self, data: bytes) -> bool:
        """Send (or queue) `data`; False when not connected or the connection broke."""
        s = self.sock
        if s is None or self.state != "connected":
            return False
        out = self._out
        if out:
            out += data
            data = bytes(out)
            out.clear()
        try:
            n = s.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            self.send_errors += 1
            self._drop(exc.strerror or type(exc).__name__)
            return False
        self.bytes_out += n
        if n < len(data):
            out += data[n:]
            if len(out) > _MAX_OUT:
                self._drop("the simulator does not read")
                return False
        return True

    def close(self) -> None:
        self._drop("closed")
        self._ep.close()


class TcpServer:
    """A listening TCP socket on `host:port` (port 0: any; `port` is the one bound) for the simulator side."""

    def __init__(self, host: str, port: int, backlog: int = 4) -> None:
        fam = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(fam, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((host, port))
            self.sock.listen(backlog)
        except OSError as exc:
            self.sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise LinkError(f"sitl: TCP port {port} is already in use") from exc
            raise LinkError(f"sitl: cannot listen on TCP {host}:{port}: {exc.strerror}") from exc
        self.sock.setblocking(False)
        self.port = int(self.sock.getsockname()[1])

    def accept(self) -> tuple[socket.socket, tuple] | None:
        """A connection waiting (non-blocking, TCP_NODELAY set), None when there is none."""
        try:
            conn, addr = self.sock.accept()
        except (BlockingIOError, InterruptedError):
            return None
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return conn, addr

    def close(self) -> None:
        self.sock.close()


class FrameSplitter:
    """Cuts a MAVLink byte stream into frames: `feed(data)` returns the complete frames so far (bytes each,
    v2 with its signature when flagged, or v1); a partial frame is kept for the next call. Bytes that cannot
    start a frame are skipped and counted (`garbage`); `resync(frame)` is for a frame its decoder refused (bad
    CRC: its first byte was not a real start) — the bytes after its start byte are scanned again."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage = 0

    def feed(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf += data
        out: list[bytes] = []
        i, n = 0, len(buf)
        while i < n:
            b = buf[i]
            if b == _MAGIC_V2:
                if n - i < 3:
                    break
                size = buf[i + 1] + 12 + (13 if buf[i + 2] & _IFLAG_SIGNED else 0)
            elif b == _MAGIC_V1:
                if n - i < 2:
                    break
                size = buf[i + 1] + 8
            else:
                j = i + 1
                while j < n and buf[j] != _MAGIC_V2 and buf[j] != _MAGIC_V1:
                    j += 1
                self.garbage += j - i
                i = j
                continue
            if n - i < size:
                break
            out.append(bytes(buf[i:i + size]))
            i += size
        del buf[:i]
        return out

    def resync(self, frame: bytes, later: list[bytes]) -> list[bytes]:
        """A frame its decoder refused, with the frames `feed` returned after it (framed on its length, so
        maybe wrongly): its start byte counted as garbage, the rest re-framed before what is still buffered;
        the frames found (they replace `later`)."""
        self.garbage += 1
        rest = bytes(frame[1:]) + b"".join(later) + bytes(self._buf)
        self._buf = bytearray()
        return self.feed(rest)

    def pending(self) -> int:
        """Bytes of an incomplete frame kept for the next `feed`."""
        return len(self._buf)
