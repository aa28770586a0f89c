"""Child processes and ports: the one implementation the demo, the bench and the tests use.

- A child binds its own sockets (port 0 where any port will do) and says which it got on a
  machine-readable ready line on stderr: `sitl: ready {...}` (the SITL),
  `[attctl HH:MM:SS] ready {...}` (the daemon) or `attctl telemetry: ready {...}` (the subscriber,
  recorder and Foxglove bridge); Zenoh listeners are reported as bound (`zenoh_listen`).
  `Child.wait_ready()` waits for that line and parses it; the parent then talks to the ports reported
  there. No port is ever chosen by binding port 0,
  closing the socket and handing the number on (someone else can take it in between).
- Where the parent needs a port for the child to send to (a test ground station, a sink for a link
  nobody reads), the parent binds its own socket first (`udp_socket()`) and keeps it open for as long
  as the child runs: `Child(..., keep=[sock])` closes it when the child is stopped.
- Every child runs in its own session (so it is stopped as a process group), is sent SIGTERM when
  the thread that started it dies (Linux `PR_SET_PDEATHSIG`), and writes stdout and stderr to one log
  file. `stop_all()` asks politely (SIGINT), waits a bounded time, then SIGKILLs the process group.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType

#: The ready line of `attctl sitl`, `attctl run` and `attctl telemetry` (group 1: the JSON object), or
#: the daemon's under `--log-format json` (group 2: the log record, whose "msg" is "ready {...}").
READY_RE = re.compile(r"^(?:(?:sitl: |\[attctl [^\]]*\] |attctl telemetry: )ready (\{.*\})"
                      r'|(\{"ts": .*"msg": "ready \{.*\}"\}))[ \t]*$', re.MULTILINE)
#: Wall seconds a child gets to print its ready line (generous: start-up imports numpy, zenoh, pymavlink).
READY_TIMEOUT = 30.0
#: How often the log file is read while waiting for a line.
POLL_S = 0.02


class ChildError(RuntimeError):
    """A child failed (exited early, never got ready); the message carries the tail of its log."""

    def __init__(self, child: Child, why: str) -> None:
        self.child = child
        self.returncode = child.returncode
        super().__init__(f"{child.name} {why}; last lines of {child.log_path}:\n{child.tail()}")


class ChildExited(ChildError):
    """The child exited before it printed what was waited for (`returncode` says how)."""


class ChildTimeout(ChildError):
    """The child is still running but did not print what was waited for in time."""


def python_argv(module: str, *args: str) -> list[str]:
    """`python -m MODULE ARGS...` with this interpreter."""
    return [sys.executable, "-m", module, *args]


def set_args(items: Iterable[str | tuple[str, object]]) -> list[str]:
    """`--set KEY=VALUE` arguments from "KEY=VALUE" strings or (key, value) pairs."""
    out: list[str] = []
    for item in items:
        out += ["--set", item if isinstance(item, str) else f"{item[0]}={item[1]}"]
    return out


def udp_socket(host: str = "127.0.0.1") -> socket.socket:
    """A UDP socket bound to an OS-chosen port on `host`, for the parent to keep open (see module doc)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, 0))
    except OSError:
        s.close()
        raise
    return s


def port_of(sock: socket.socket) -> int:
    """The local port a socket is bound to."""
    return int(sock.getsockname()[1])


def listening_tcp_ports(pid: int) -> list[int]:
    """TCP ports process `pid` listens on, as the kernel reports them (Linux /proc; [] elsewhere).

    Not how a port is found (every child reports its bound ports on its ready line): a check, from
    outside, of what a process really holds (e.g. that a constructor bound nothing)."""
    inodes: set[str] = set()
    with contextlib.suppress(OSError):
        for fd in os.listdir(f"/proc/{pid}/fd"):
            with contextlib.suppress(OSError):
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
    ports: set[int] = set()
    for table in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) > 9 and f[3] == "0A" and f[9] in inodes:  # 0A = TCP_LISTEN
                ports.add(int(f[1].rsplit(":", 1)[1], 16))
    return sorted(ports)


def _pdeathsig_preexec(sig: int) -> Callable[[], None] | None:
    """A preexec_fn giving the child `sig` when its parent dies (Linux); None elsewhere."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def preexec() -> None:
        prctl(1, int(sig), 0, 0, 0)  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent already died between fork and prctl
            os._exit(1)

    return preexec


class Child:
    """One child process with stdout and stderr in `log_path`. Not started until `start()`."""

    def __init__(self, name: str, argv: Sequence[str], log_path: Path | str, *, cwd: Path | str | None = None,
                 env: Mapping[str, str] | None = None, death_signal: int | None = signal.SIGTERM,
                 keep: Iterable[socket.socket] = ()) -> None:
        self.name = name
        self.argv = [str(a) for a in argv]
        self.log_path = Path(log_path)
        self.cwd = cwd
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.death_signal = death_signal
        self.keep = list(keep)  # sockets the child sends to, closed when it is stopped
        self.proc: subprocess.Popen | None = None
        self.ready: dict = {}

    # -- life cycle ---------------------------------------------------------------------------------
    def start(self) -> Child:
        """Spawn the child (own session, death signal, output to the log). Returns self."""
        if self.proc is not None:
            raise RuntimeError(f"{self.name} already started")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        preexec = None if self.death_signal is None else _pdeathsig_preexec(self.death_signal)
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                         cwd=self.cwd, env=self.env, start_new_session=True, preexec_fn=preexec)
        return self

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    @property
    def returncode(self) -> int | None:
        """The exit code once it exited (negative: killed by that signal), else None."""
        return None if self.proc is None else self.proc.poll()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the child to exit (subprocess.TimeoutExpired after `timeout` s); its exit code."""
        if self.proc is None:
            raise RuntimeError(f"{self.name} not started")
        return self.proc.wait(timeout)

    def send_signal(self, sig: int) -> None:
        """Send `sig` to the child's process group (to the child alone if that is not permitted)."""
        if self.proc is None or self.proc.poll() is not None:
            return
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass
        except PermissionError:
            self.proc.send_signal(sig)

    def stop(self, grace: float = 5.0, sig: int = signal.SIGINT) -> int | None:
        """`sig`, up to `grace` s to exit, then SIGKILL of the group; releases `keep`. The exit code."""
        stop_all([self], grace, sig)
        return self.returncode

    def kill(self) -> int | None:
        """SIGKILL now (no grace); releases `keep`."""
        return self.stop(0.0)

    close = kill

    def release(self) -> None:
        """Close the sockets kept for the child."""
        for s in self.keep:
            s.close()

    def __enter__(self) -> Child:
        return self if self.proc is not None else self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    # -- output -------------------------------------------------------------------------------------
    def text(self) -> str:
        """Everything the child wrote so far."""
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, n: int = 15) -> str:
        """The last `n` lines of the log, indented."""
        lines = self.text().splitlines()
        return "\n".join("    " + ln for ln in lines[-n:]) or "    (no output)"

    def wait_for(self, pattern: str | re.Pattern[str], timeout: float = 10.0) -> re.Match[str] | None:
        """The first match of `pattern` (a substring or a regex) in the log, waiting up to `timeout` s;
        None on timeout or once the child exited without printing it."""
        rx = pattern if isinstance(pattern, re.Pattern) else re.compile(re.escape(pattern))
        deadline = time.monotonic() + timeout
        while True:
            exited = not self.alive()  # checked before reading: what it printed before exiting is seen
            m = rx.search(self.text())
            if m is not None or exited or time.monotonic() >= deadline:
                return m
            time.sleep(POLL_S)

    def wait_ready(self, timeout: float = READY_TIMEOUT) -> dict:
        """Wait for the ready line; its JSON (also kept as `self.ready`). ChildExited / ChildTimeout."""
        m = self.wait_for(READY_RE, timeout)
        if m is None:
            if self.alive():
                raise ChildTimeout(self, f"printed no ready line within {timeout:g} s")
            raise ChildExited(self, f"exited with code {self.returncode} before it was ready")
        self.ready = json.loads(m.group(1) if m.group(1) else json.loads(m.group(2))["msg"][len("ready "):])
        return self.ready

    def listening_tcp_ports(self) -> list[int]:
        """TCP ports the child listens on (see `listening_tcp_ports`)."""
        return [] if self.pid is None else listening_tcp_ports(self.pid)


def stop_all(children: Iterable[Child], grace: float = 5.0, sig: int = signal.SIGINT) -> None:
    """Stop every child at once: `sig` to all that run, one deadline `grace` s away, then SIGKILL of the
    process groups still running, and reap. Kept sockets are released. With grace <= 0: SIGKILL at once."""
    kids = list(children)
    live = [c for c in kids if c.alive()]
    if grace > 0:
        for c in live:
            c.send_signal(sig)
        deadline = time.monotonic() + grace
        for c in live:
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.wait(max(0.0, deadline - time.monotonic()))
    for c in live:
        if c.alive():
            c.send_signal(signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.wait(5.0)
    for c in kids:
        c.release()


class ChildGroup:
    """Children and parent-side sockets that belong together; `close()` (or leaving the `with`) stops
    every child and closes every socket, whatever happened."""

    def __init__(self, log_dir: Path | str, grace: float = 5.0, sig: int = signal.SIGINT) -> None:
        self.log_dir = Path(log_dir)
        self.grace = grace
        self.sig = sig
        self.children: list[Child] = []
        self.sockets: list[socket.socket] = []

    def start(self, name: str, argv: Sequence[str], *, log_name: str | None = None, **kw: object) -> Child:
        """Start a child logging to LOG_DIR/<log_name or name>.log; it is stopped with the group."""
        child = Child(name, argv, self.log_dir / f"{log_name or name}.log", **kw)  # type: ignore[arg-type]
        self.children.append(child)
        return child.start()

    def udp_socket(self, host: str = "127.0.0.1") -> socket.socket:
        """A parent-side UDP socket on an OS-chosen port, closed with the group."""
        s = udp_socket(host)
        self.sockets.append(s)
        return s

    def close(self) -> None:
        try:
            stop_all(self.children, self.grace, self.sig)
        finally:
            for s in self.sockets:
                s.close()

    def __enter__(self) -> ChildGroup:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
