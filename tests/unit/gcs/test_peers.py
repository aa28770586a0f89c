"""Issue 24, findings 1 and 2 at unit level: the bounded peer table, loopback binding, the strangers' reply
credit, the per-link stream schedule and byte budget, the rate-limited notices (real loopback sockets)."""

from __future__ import annotations

import socket
import time

import pytest
from gcs_stack import decode, drain, pack, packer, stack

from attctl.config.schema import ConfigError, load_config
from attctl.config.sections import AttctlConfig, LinksConfig
from attctl.gcs.links import LinkBudget, LinkPolicy, ReplyCredit
from attctl.gcs.notices import NoticeGate
from attctl.mavlink.udp import LinkError, PeerTable, UdpLink


# ------------------------------------------------------------------------------------------- peer table
def test_peer_table_is_bounded_and_a_flood_never_evicts_a_live_peer() -> None:
    t = PeerTable(max_peers=4, timeout=10.0)
    assert t.admit(("127.0.0.1", 1), 0.0)  # the ground station
    admitted = sum(t.admit((f"127.1.{i // 250}.{i % 250 + 1}", 5), 1.0) for i in range(1500))
    assert admitted == 3 and len(t) == 4 and t.refused == 1497
    for k in range(2, 40):  # the ground station keeps talking once a second; the flood goes on
        assert t.refresh(("127.0.0.1", 1), float(k))
        t.admit((f"127.2.0.{k}", 5), float(k) + 0.5)
        assert t.is_live(("127.0.0.1", 1), float(k) + 0.5)
    # the three flooders heard at 1.0 gave their places up once silent for 10 s: newer flooders hold them
    assert ("127.0.0.1", 1) in t and len(t) == 4
    assert not any(a[0].startswith("127.1.") for a in t)


def test_peer_table_refuses_while_every_place_is_live() -> None:
    t = PeerTable(max_peers=2, timeout=10.0)
    assert t.admit(("127.0.0.2", 1), 0.0) and t.admit(("127.0.0.3", 1), 5.0)
    assert not t.admit(("127.0.0.4", 1), 10.0)  # the oldest was heard exactly 10 s ago: still live
    assert t.admit(("127.0.0.4", 1), 10.01)
    assert ("127.0.0.2", 1) not in t and ("127.0.0.3", 1) in t


# ------------------------------------------------------------------------------------------- binding
def test_out_link_binds_loopback_and_refuses_a_remote_loopback_cannot_reach() -> None:
    link = UdpLink("udpout:127.0.0.1:14550", name="GCS link")
    try:
        assert link.local_address[0] == "127.0.0.1"
    finally:
        link.close()
    with pytest.raises(LinkError, match="not on loopback"):
        UdpLink("udpout:192.0.2.7:14550", name="GCS link")  # TEST-NET-1: never bound to every interface
    with pytest.raises(LinkError, match="not on loopback"):
        UdpLink("udpout:192.0.2.7:14550", name="GCS link", bind_host="127.0.0.1")


def test_gcs_links_bind_loopback_by_default() -> None:
    s = stack()
    try:
        for lk in s.links:
            assert lk.udp is not None and lk.udp.local_address[0] == "127.0.0.1"
    finally:
        s.close()


def test_config_names_the_keys_for_a_remote_off_loopback() -> None:
    with pytest.raises(ConfigError, match=r"links: gcs: remote 192\.0\.2\.7 is not on loopback.*links\.bind"):
        load_config(AttctlConfig, None, ["links.gcs=udpout:192.0.2.7:14550"])
    cfg = load_config(AttctlConfig, None, ["links.gcs=udpout:192.0.2.7:14550", "links.bind=0.0.0.0"])
    assert cfg.links.bind == "0.0.0.0"
    assert LinkPolicy.from_config(LinksConfig()) == LinkPolicy()  # the defaults agree


# ------------------------------------------------------------------------------------------- credit, budget
def test_reply_credit_is_twice_what_the_stranger_sent() -> None:
    c = ReplyCredit()
    c.earn(("127.0.0.9", 1), 30)
    assert c.spend(("127.0.0.9", 1), 40) and not c.spend(("127.0.0.9", 1), 21)
    assert c.spend(("127.0.0.9", 1), 20) and not c.spend(("127.0.0.9", 1), 1)
    assert not c.spend(("127.0.0.8", 1), 1)  # never heard: nothing
    for i in range(5000):  # bounded memory
        c.earn(("127.0.1.1", i), 10)
    assert len(c) <= 1024


def test_link_budget_refills_at_its_rate() -> None:
    b = LinkBudget(1000.0, burst_s=0.5)
    assert b.available(0.0, 500) and not b.available(0.0, 501)
    b.charge(0.0, 500)
    assert not b.available(0.0, 1) and b.available(0.1, 100) and not b.available(0.1, 101)


# ------------------------------------------------------------------------------------------- notices
def test_notice_gate_per_key_and_per_category() -> None:
    g = NoticeGate(interval=1.0, burst=3)
    assert g.allow(0.0, "mode", "3/0") and not g.allow(0.5, "mode", "3/0") and g.allow(1.0, "mode", "3/0")
    said = sum(g.allow(2.0 + i * 0.001, "mode", f"{i}/0") for i in range(100))  # 100 different modes
    assert said == 3 and g.suppressed == 98
    assert g.allow(2.01, "param", "ATC_K1")  # another category is not held back


# ------------------------------------------------------------------------------------------- streams per link
def _stream_counts(datagrams: list[bytes]) -> dict[str, int]:
    out: dict[str, int] = {}
    for m in decode(datagrams):
        out[m.get_type()] = out.get(m.get_type(), 0) + 1
    return out


def _run_streams(s, seconds: float) -> None:
    """The daemon's side outputs for `seconds`: due streams built (a fixed ATTITUDE) and broadcast."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        now = time.monotonic()
        for name in s.scheduler.due(now, s.params.live.streams):
            if name == "attitude":
                s.links.broadcast(now, "attitude", 1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
            elif name == "heartbeat":
                s.links.broadcast(now, "heartbeat", 2, 12, 0, 0, 4)
        time.sleep(0.001)


def test_set_message_interval_changes_only_the_requesters_link() -> None:
    s = stack()
    try:
        p = packer(255)
        s.send(s.remotes["off"], [pack(p, p.command_long_encode(1, 1, 511, 0, 30, 10000, 0, 0, 0, 0, 0))],
               link="off")  # ATTITUDE at 100 Hz on the offboard link, from its configured remote
        for r in s.remotes.values():
            drain(r)
        _run_streams(s, 1.0)
        gcs = _stream_counts(drain(s.remotes["gcs"])).get("ATTITUDE", 0)
        off = _stream_counts(drain(s.remotes["off"])).get("ATTITUDE", 0)
        print(f"\nATTITUDE in 1 s: GCS link {gcs} (ATC_SR_ATT 50 Hz), offboard link {off} (set to 100 Hz)")
        assert 40 <= gcs <= 60 and 85 <= off <= 110, (gcs, off)
        assert s.params.live.streams["attitude"] == 50.0  # the parameter is untouched
        assert s.params.value_on(s.links.by_name["off"], "ATC_SR_ATT") == 100.0
        assert s.params.value_on(s.links.by_name["gcs"], "ATC_SR_ATT") == 50.0
    finally:
        s.close()


def test_a_links_streams_slow_down_together_to_fit_its_data_rate() -> None:
    s = stack(policy=LinkPolicy(data_rate=10_000.0))
    try:
        p = packer(255)
        s.send(s.remotes["gcs"], [pack(p, p.command_long_encode(1, 1, 511, 0, 30, 1000, 0, 0, 0, 0, 0))])
        drain(s.remotes["gcs"])
        _run_streams(s, 0.3)  # the link learns the burst size and rescales
        drain(s.remotes["gcs"])
        t0 = time.monotonic()
        _run_streams(s, 1.0)
        got = drain(s.remotes["gcs"])
        rate = sum(map(len, got)) / (time.monotonic() - t0)
        print(f"\nATTITUDE asked at 1 kHz (40 kB/s) on a 10 kB/s link: {rate:.0f} B/s sent, "
              f"rate factor {s.links.by_name['gcs'].schedule.rate_mult:.3f}")
        assert rate <= 10_000.0 * 1.05, rate
        assert rate >= 10_000.0 * 0.5, rate  # slowed, not stopped
    finally:
        s.close()


def test_stranger_gets_no_streams_and_the_peer_table_stays_bounded() -> None:
    s = stack(policy=LinkPolicy(max_peers=2))
    try:
        gs = packer(255)
        ground = s.socket()
        s.send(ground, [pack(gs, gs.heartbeat_encode(6, 8, 0, 0, 4))])  # a ground station: admitted
        flood = [s.socket(f"127.3.0.{i + 1}") for i in range(50)]
        hb = packer(201)
        for f in flood:
            s.send(f, [pack(hb, hb.heartbeat_encode(6, 8, 0, 0, 4))])
        gcs = s.links.by_name["gcs"]
        assert gcs.udp is not None and len(gcs.udp.peers) == 2
        assert s.receiver.counters["peer_refused"] == 49
        for sock in [ground, *flood]:
            drain(sock)
        _run_streams(s, 0.5)
        reached = [f for f in flood if drain(f)]
        assert _stream_counts(drain(ground)).get("ATTITUDE", 0) >= 15  # the live ground station keeps its place
        assert len(reached) == 1, len(reached)  # the one flooder that found the free place
    finally:
        s.close()


def test_udp_link_counts_bytes_out() -> None:
    link = UdpLink("udpout:127.0.0.1:9", name="x")
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    try:
        assert link.send(b"abc", 0.0, rx.getsockname()) == 1
        assert link.bytes_out == 3 and link.datagrams_out == 1
    finally:
        rx.close()
        link.close()
