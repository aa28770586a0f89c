"""The SITL's ClientLatch reads what a client sent before its socket closed ahead of the kernel's 'port
unreachable' for it (real UDP sockets on 127.0.0.1): a dying daemon's last datagrams — its zero-rotor command —
are obeyed, not refused as the words of a client already gone. (The race made
tests/integration/test_safe_stop.py::test_exception_in_a_gcs_handler_stops_safely fail about one run in 15.)"""

from __future__ import annotations

import io
import select
import socket
import sys
import time

import pytest

from sitl.admission import ClientLatch
from sitl.config import SitlConfig
from sitl.counters import SitlCounters

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="IP_RECVERR is Linux's")


def _wait_for(sock: socket.socket, events: int, timeout: float = 10.0) -> int:
    """The poll events of `sock` once any of `events` is reported (bounded)."""
    poll = select.poll()
    poll.register(sock, select.POLLIN)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for _, ev in poll.poll(100):
            if ev & events:
                return ev
    raise AssertionError(f"no poll event {events:#x} within {timeout} s")


def test_datagrams_queued_before_the_close_are_read_before_the_client_is_released() -> None:
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    addr = client.getsockname()
    log = io.StringIO()
    counters = SitlCounters()
    latch = ClientLatch(SitlConfig(), server, counters, log)
    try:
        assert latch.recverr
        assert latch.admit(addr, time.monotonic(), heartbeat=True) is True
        client.sendto(b"last words: rotors to zero", server.getsockname())
        client.close()  # the daemon exits
        server.sendto(b"next state", addr)  # -> ICMP port unreachable, queued on the server's error queue
        ev = _wait_for(server, select.POLLERR)
        assert ev & select.POLLIN  # the datagram is still waiting
        latch.read_errors()
        assert latch.client == addr and counters.client_gone == 0  # not yet: the queue comes first
        try:
            data, src = server.recvfrom(4096)
        except ConnectionRefusedError:  # the pending socket error is reported once, ahead of the data
            data, src = server.recvfrom(4096)
        assert data == b"last words: rotors to zero" and src == addr
        assert latch.admit(src, time.monotonic(), heartbeat=False) is False  # still our client: obeyed
        latch.read_errors()  # now the queue is empty: the error is read
        assert latch.client is None and counters.client_gone == 1
        assert "went away (port unreachable)" in log.getvalue()
    finally:
        server.close()
