"""attctl.mavlink.tcp: the tcp: connection string, the stream framing, the reconnecting client."""

from __future__ import annotations

import time

import pytest

from attctl.mavlink.codec import FastEncoder
from attctl.mavlink.tcp import FrameSplitter, TcpClient, TcpEndpoint, TcpServer, parse_sim_endpoint
from attctl.mavlink.udp import Endpoint


def test_parse_sim_endpoint() -> None:
    assert parse_sim_endpoint("tcp:127.0.0.1:4561") == TcpEndpoint("127.0.0.1", 4561)
    assert parse_sim_endpoint("tcp:localhost") == TcpEndpoint("localhost", 4560)  # PX4's default port
    assert parse_sim_endpoint("tcp:[::1]:4562") == TcpEndpoint("::1", 4562)
    assert parse_sim_endpoint("udpout:127.0.0.1:4560") == Endpoint("out", "127.0.0.1", 4560)
    for bad in ("tcp:", "tcp:host:0", "tcp:host:x", "tcp:a:b:c", "tcpin:host:1"):
        with pytest.raises(ValueError):
            parse_sim_endpoint(bad)


def test_frame_splitter_partial_garbage_and_resync() -> None:
    enc = FastEncoder(1, 1)
    hb = enc.packer("heartbeat")(0, 2, 12, 0, 3, 3)
    sensor = enc.packer("hil_sensor")(1000, *([0.0] * 13), 7, 0)
    sp = FrameSplitter()
    stream = b"\x00\x01" + hb + sensor
    assert sp.feed(stream[:5]) == []
    assert sp.feed(stream[5:]) == [hb, sensor]
    assert sp.garbage == 2 and sp.pending() == 0
    # a frame refused by its decoder: its start byte skipped, the rest framed again
    fake = b"\xfd\x00\x00" + bytes(9)  # looks like an empty frame: its decoder refuses it
    frames = sp.feed(fake + hb)
    assert frames == [fake, hb]
    assert sp.resync(frames[0], frames[1:]) == [hb]
    assert sp.garbage == 2 + 12


def test_client_retries_until_accepted_and_reconnects() -> None:
    srv = TcpServer("127.0.0.1", 0)
    c = TcpClient("127.0.0.1", srv.port, retry=0.01)
    try:
        events = []
        end = time.monotonic() + 5
        while c.state != "connected" and time.monotonic() < end:
            ev = c.progress(time.monotonic())
            if ev:
                events.append(ev)
            time.sleep(0.001)
        assert c.state == "connected" and events[-1] == "connected"
        conn, _ = _accept(srv)
        assert c.send(b"hello")
        assert _recv(conn, 5) == b"hello"
        conn.sendall(b"world")
        got = b""
        end = time.monotonic() + 5
        while len(got) < 5 and time.monotonic() < end:
            got += c.recv()
        assert got == b"world"
        conn.close()  # the simulator goes away
        end = time.monotonic() + 5
        while c.state == "connected" and time.monotonic() < end:
            c.recv()
        assert c.state == "idle" and "closed" in c.last_error
        end = time.monotonic() + 5
        while c.state != "connected" and time.monotonic() < end:
            c.progress(time.monotonic())
        assert c.state == "connected" and c.connects == 2
        _accept(srv)[0].close()
    finally:
        c.close()
        srv.close()


def _accept(srv: TcpServer):
    end = time.monotonic() + 5
    while time.monotonic() < end:
        got = srv.accept()
        if got is not None:
            got[0].setblocking(True)
            got[0].settimeout(5)
            return got
        time.sleep(0.001)
    raise AssertionError("no connection")


def _recv(conn, n: int) -> bytes:
    out = b""
    while len(out) < n:
        out += conn.recv(n - len(out))
    return out
