"""attctl.daemon.sim_link.SimLink on real loopback sockets: who it listens to, what it remembers, what it refuses."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2

from attctl.control.events import EventSink
from attctl.control.vehicle import RejectedState, VehicleState
from attctl.daemon.reporting import redact_paths
from attctl.daemon.sim_link import SimLink
from attctl.mavlink.udp import LinkError

STRANGERS = 2000


def _state_datagram(mav: mavlink2.MAVLink, t_us: int, p: float = 0.0) -> bytes:
    att = mavlink2.MAVLink_attitude_message(t_us // 1000, 0.1, -0.05, 0.2, p, 0.0, 0.0)
    hsq = mavlink2.MAVLink_hil_state_quaternion_message(t_us, [1.0, 0.0, 0.0, 0.0], p, 0.0, 0.0,
                                                        0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    return bytes(att.pack(mav)) + bytes(hsq.pack(mav))


def _poll_until(link: SimLink, n: int, timeout: float = 10.0) -> list[VehicleState | RejectedState]:
    """Poll until n states arrived (or the bound passes): the datagrams are on loopback already."""
    got: list[VehicleState | RejectedState] = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        got.extend(link.poll(time.monotonic(), 1.0))
    return got


@pytest.fixture
def listening() -> Iterator[SimLink]:
    """A listening sim link (udpin) on a free loopback port (udpin takes no port 0: a free one is found, and
    looked for again in the unlikely case another process takes it first)."""
    for _ in range(20):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        link = SimLink(f"udpin:127.0.0.1:{port}", 1, 1, True, 0.05, 50.0, EventSink())
        try:
            link.open()
            break
        except LinkError:
            continue
    else:
        pytest.fail("no free loopback UDP port in 20 tries")
    try:
        yield link
    finally:
        link.close()


def test_a_listening_link_latches_its_vehicle_and_forgets_strangers(listening: SimLink) -> None:
    """One datagram from each of 2,000 other local sources (garbage and states alike) after the vehicle
    latched: none is taken, none is remembered (on main every sender became a peer of the UDP link, 8.2 MB
    for 40,132 sources, never released), and controls still go to the vehicle only."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    addr = ("127.0.0.1", listening.local_port)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(5.0)
    try:
        vehicle.sendto(_state_datagram(mav, 1000), addr)
        [st] = _poll_until(listening, 1)
        assert isinstance(st, VehicleState) and st.t_us == 1000
        for i in range(STRANGERS):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(_state_datagram(mav, 2000 + i) if i % 2 else b"\x00garbage", addr)
        vehicle.sendto(_state_datagram(mav, 2000), addr)
        got: list[VehicleState | RejectedState] = []
        deadline = time.monotonic() + 10.0
        while listening.counters["sim_foreign"] < STRANGERS and time.monotonic() < deadline:
            got.extend(listening.poll(time.monotonic(), 1.0))
        assert listening.counters["sim_foreign"] == STRANGERS
        got.extend(_poll_until(listening, 1 - len(got)) if not got else [])
        assert [s.t_us for s in got] == [2000]  # the vehicle's state, nobody else's
        assert listening.link is not None and len(listening.link.peers) == 0
        listening.send_controls(time.monotonic(), 2000, (0.5, 0.5, 0.5, 0.5), True)
        data = vehicle.recv(65535)
        [m] = mavlink2.MAVLink(None).parse_buffer(data)
        assert m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == 2000
    finally:
        vehicle.close()


def test_a_refused_state_comes_out_with_its_stamp(listening: SimLink) -> None:
    """Out of range (|p| > max_rate): a RejectedState carrying the state's µs stamp, so lockstep can answer it."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(_state_datagram(mav, 5000, p=80.0), ("127.0.0.1", listening.local_port))
        [st] = _poll_until(listening, 1)
    assert isinstance(st, RejectedState) and st.t_us == 5000
    assert listening.counters["state_rejected"] == 1


def test_the_config_document_names_no_file() -> None:
    """No published document hands out a path: key file, parameter file, records (finding 4: the config
    queryable handed out the signing key's path)."""
    doc = {"signing": {"key_file": "/home/u/.attctl/key", "link_id": 1},
           "record": {"tlog": "/tmp/f.tlog", "state_file": None},
           "params": {"store": True, "file": "/var/lib/attctl/p.yaml"},
           "telemetry": {"password_file": "/etc/attctl/zpw", "key_prefix": "attctl/{sysid}", "user": "u"}}
    out = redact_paths(doc)
    assert out["signing"] == {"key_file": "<set>", "link_id": 1}
    assert out["record"] == {"tlog": "<set>", "state_file": None}
    assert out["params"] == {"store": True, "file": "<set>"}
    assert out["telemetry"]["password_file"] == "<set>" and out["telemetry"]["key_prefix"] == "attctl/{sysid}"
    assert "/" not in repr({k: v for k, v in out.items() if k != "telemetry"})
