"""attctl.daemon.loop.Waiter on real loopback UDP sockets: spin first, block, spin last; timeouts."""

from __future__ import annotations

import socket
import threading
import time

from attctl.daemon.loop import Waiter


def _pair() -> tuple[socket.socket, socket.socket]:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    return rx, tx


def test_datagram_already_waiting_is_a_spin_hit() -> None:
    rx, tx = _pair()
    try:
        w = Waiter([rx])
        tx.sendto(b"x", rx.getsockname())
        assert w.wait(5.0, spin_first=1.0) == [rx.fileno()] and w.spin_hits == 1 and w.blocks == 0
    finally:
        rx.close()
        tx.close()


def test_late_datagram_wakes_the_blocking_wait() -> None:
    rx, tx = _pair()
    go = threading.Event()
    sender = threading.Thread(target=lambda: (go.wait(5.0), tx.sendto(b"x", rx.getsockname())))
    sender.start()
    try:
        w = Waiter([rx])
        # a short spin that the datagram cannot meet (it is sent only once the spin is over), then a block
        spun = w.wait(0.0005, spin_first=0.0005)
        assert spun == [] and w.spin_hits == 0
        go.set()
        assert w.wait(10.0, spin_first=0.0) == [rx.fileno()] and w.blocks == 1
    finally:
        go.set()
        sender.join(5.0)
        rx.close()
        tx.close()


def test_timeout_with_nothing_to_read_returns_empty_after_the_timeout() -> None:
    rx, tx = _pair()
    try:
        w = Waiter([rx])
        for spin_first, spin_last in ((0.0, 0.0), (0.002, 0.0), (0.0, 0.002), (0.002, 0.002)):
            t0 = time.monotonic()
            assert w.wait(0.01, spin_first, spin_last) == []
            assert time.monotonic() - t0 >= 0.01 - 1e-4  # never returns early
    finally:
        rx.close()
        tx.close()
