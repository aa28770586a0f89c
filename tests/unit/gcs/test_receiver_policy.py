"""Issue 24 at unit level, the receiver and its handlers on real loopback sockets: who is admitted, what a
stranger may change, where the parameter list goes, exact target_system for the parameter messages,
rate-limited notices and log lines, and what the tlog records with signing on."""

from __future__ import annotations

import time

from gcs_stack import decode, drain, pack, packer, stack

from attctl.gcs.links import LinkPolicy
from attctl.gcs.params import PARAMS_PER_CALL
from attctl.params.table import PARAMS

KEY = bytes(range(32))
SR_ATT = "ATC_SR_ATT"


def _types(datagrams: list[bytes]) -> list[str]:
    return [m.get_type() for m in decode(datagrams)]


def test_parameter_messages_need_our_system_id_exactly() -> None:
    s = stack()
    try:
        p = packer(255)
        remote = s.remotes["gcs"]
        s.send(remote, [pack(p, p.param_set_encode(0, 1, b"ATC_K1", 3.0, 9)),
                        pack(p, p.param_request_read_encode(0, 1, b"ATC_K1", -1)),
                        pack(p, p.param_request_list_encode(0, 1))])
        s.pump(0.05)
        assert "PARAM_VALUE" not in _types(drain(remote))
        assert s.params.live.k1 == 2.0 and s.receiver.counters["wrong_target"] == 3
        s.send(remote, [pack(p, p.param_set_encode(1, 0, b"ATC_K1", 3.0, 9))])  # our system, any component
        assert s.params.live.k1 == 3.0
    finally:
        s.close()


def test_admitted_by_a_ground_station_heartbeat_only() -> None:
    s = stack()
    try:
        gcs = s.links.by_name["gcs"]
        assert gcs.udp is not None
        # (sysid, compid, type): mavros speaks as an onboard controller of our own system (1, 240: its defaults,
        # mavros node parameters system_id / component_id); a "GCS" or an onboard app with our own component id
        # is an echo or a clash, not a peer
        kinds = {"gcs": (255, 190, 6), "onboard": (254, 190, 18), "vehicle": (2, 1, 2), "ourselves": (1, 190, 6),
                 "mavros": (1, 240, 18), "our_component": (1, 1, 18)}
        socks = {k: s.socket() for k in kinds}
        for k, (sysid, compid, mav_type) in kinds.items():
            p = packer(sysid, compid)
            s.send(socks[k], [pack(p, p.heartbeat_encode(mav_type, 8, 0, 0, 4))])
        live = set(gcs.udp.peers.live(time.monotonic()))
        assert live == {socks[k].getsockname() for k in ("gcs", "onboard", "mavros")}
        p = packer(77)  # a script that only sends commands: answered, never a peer
        script = s.socket()
        s.send(script, [pack(p, p.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))])
        assert "COMMAND_ACK" in _types(drain(script)) and ("arm", True) in s.vehicle.calls
        assert script.getsockname() not in gcs.udp.peers
    finally:
        s.close()


def test_a_ground_station_without_a_place_is_answered_with_one_heartbeat() -> None:
    s = stack(policy=LinkPolicy(max_peers=0))
    try:
        s.links.broadcast(time.monotonic(), "heartbeat", 2, 12, 0, 0, 4)
        g, v = s.socket(), s.socket()
        pg, pv = packer(255), packer(2)
        s.send(g, [pack(pg, pg.heartbeat_encode(6, 8, 0, 0, 4))] * 3)
        s.send(v, [pack(pv, pv.heartbeat_encode(2, 12, 0, 0, 4))] * 3)  # another vehicle: never answered
        assert _types(drain(g)) == ["HEARTBEAT"] * 3 and drain(v) == []
    finally:
        s.close()


def test_a_stranger_cannot_change_stream_rates_or_list_the_parameters() -> None:
    s = stack()
    try:
        p = packer(200)
        stranger = s.socket("127.8.0.1")
        s.send(stranger, [pack(p, p.command_long_encode(1, 1, 511, 0, 30, 1000, 0, 0, 0, 0, 0)),
                          pack(p, p.param_set_encode(1, 1, SR_ATT.encode(), 1000.0, 9)),
                          pack(p, p.param_request_list_encode(1, 1))])
        s.pump(0.1)
        got = decode(drain(stranger))
        acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
        values = [m for m in got if m.get_type() == "PARAM_VALUE"]
        assert [a.result for a in acks] == [2]  # MAV_RESULT_DENIED
        assert [(v.param_id, v.param_value) for v in values] == [(SR_ATT, 50.0)]  # refused: unchanged; no list
        assert s.params.live.streams["attitude"] == 50.0
        assert not any(lk.schedule.overrides for lk in s.links)
        assert s.params.counters["param_refused_not_peer"] == 1 and s.params.counters["param_list_refused"] == 1
        assert "PARAM_VALUE" not in _types(drain(s.remotes["gcs"]))  # nothing fanned out to the ground station
    finally:
        s.close()


def test_the_list_goes_to_its_requester_only_paced() -> None:
    s = stack()
    try:
        pg, pp = packer(255), packer(250)
        peer = s.socket()
        s.send(peer, [pack(pp, pp.heartbeat_encode(6, 8, 0, 0, 4))])  # an admitted peer of the GCS link
        drain(s.remotes["gcs"])
        s.send(peer, [pack(pp, pp.param_request_list_encode(1, 1))])
        now = time.monotonic()
        s.scheduler.due(now, s.params.live.streams)
        first = decode(drain(peer))
        assert len(first) == PARAMS_PER_CALL  # paced: a few per pass
        s.pump(0.3)
        values = first + decode(drain(peer))
        assert values[0].param_id == "_HASH_CHECK" and values[0].param_index == 65535  # PX4's first
        assert sorted(v.param_index for v in values[1:]) == list(range(len(PARAMS)))
        assert "PARAM_VALUE" not in _types(drain(s.remotes["gcs"]))  # the list is nobody else's
        # a read from an admitted peer is the protocol's broadcast: every ground station's copy stays current
        s.send(peer, [pack(pp, pp.param_request_read_encode(1, 1, b"ATC_K2", -1))])
        s.pump(0.05)
        assert _types(drain(s.remotes["gcs"])).count("PARAM_VALUE") == 1
        assert _types(drain(peer)).count("PARAM_VALUE") == 1  # answered once: no late duplicate
        # an admitted peer may set a rate parameter: global, and every link's own rate for it cleared
        s.links.by_name["off"].schedule.overrides["attitude"] = 5.0
        s.send(s.remotes["gcs"], [pack(pg, pg.param_set_encode(1, 1, SR_ATT.encode(), 20.0, 9))])
        assert s.params.live.streams["attitude"] == 20.0 and not s.links.by_name["off"].schedule.overrides
    finally:
        s.close()


def test_notices_and_log_lines_are_rate_limited() -> None:
    s = stack()
    try:
        p = packer(255)
        remote = s.remotes["gcs"]
        s.send(remote, [pack(p, p.param_set_encode(1, 1, b"ATC_K1", 2.0 + 0.01 * (i % 2), 9)) for i in range(100)])
        s.send(remote, [pack(p, p.param_set_encode(1, 1, b"ATC_K1", -5.0, 9)) for _ in range(100)])
        s.send(remote, [pack(p, p.command_long_encode(1, 1, 176, 0, 1, 100 + i, 0, 0, 0, 0, 0)) for i in range(100)])
        s.send(remote, [pack(p, p.set_mode_encode(1, 1, 200 + i)) for i in range(100)])
        texts = [t for t, _ in s.events]
        print(f"\n400 requests in well under a second → {len(texts)} notices, {len(s.logs)} log lines: {texts}")
        assert sum(t.startswith("ATC_K1 = ") for t in texts) == 1
        assert sum(t.startswith("parameter ATC_K1 set") for t in s.logs) == 1
        assert sum("out of range" in t for t in texts) == 1
        # DO_SET_MODE and SET_MODE refusals: one category, one key per requested mode (issue 27)
        assert sum("unsupported" in t and "ArduCopter" not in t for t in texts) <= 3
        assert sum("ArduCopter" in t for t in texts) <= 3  # SET_MODE's refusals name the mode too
        assert all(len(t.encode()) <= 50 for t in texts), texts
        assert s.params.counters["param_refused"] == 100  # every refusal still counted
    finally:
        s.close()


def test_with_signing_on_refused_frames_are_not_recorded() -> None:
    s = stack(key=KEY)
    try:
        unsigned, signed = packer(201), packer(255, key=KEY)
        stranger = s.socket()
        s.tapped.clear()
        s.send(stranger, [pack(unsigned, unsigned.param_set_encode(1, 1, b"ATC_K1", 7.0, 9)),
                          pack(unsigned, unsigned.heartbeat_encode(6, 8, 0, 0, 4))])
        rx = [m for m in decode(s.tapped) if m.get_srcSystem() == 201]
        assert [m.get_type() for m in rx] == ["HEARTBEAT"]  # handled (link liveness); the PARAM_SET was refused
        assert s.params.live.k1 == 2.0 and drain(stranger) == []  # and nothing went back
        assert stranger.getsockname() not in s.links.by_name["gcs"].udp.peers  # type: ignore[union-attr]
        s.send(s.remotes["gcs"], [pack(signed, signed.param_set_encode(1, 1, b"ATC_K1", 3.0, 9))])
        assert s.params.live.k1 == 3.0
        assert any(m.get_type() == "PARAM_SET" and m.get_srcSystem() == 255 for m in decode(s.tapped))
    finally:
        s.close()
