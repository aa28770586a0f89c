"""MAVLink 2 signing (attctl.mavlink.signing + attctl.mavlink.codec): the timestamp clock, the check order, one stream
table for all links, signatures stripped from logs. A real pymavlink peer checks what we sign."""

from __future__ import annotations

import os
import struct

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

from attctl.mavlink import codec as mio
from attctl.mavlink.signing import MAX_TIMESTAMP, SigningState, timestamp_of

KEY = bytes(range(32))
T0 = 1.8e9  # a wall time (s since 1970) in 2027


class FakeClock:
    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def _gcs(now: float, key: bytes = KEY, link_id: int = 0) -> mavlink.MAVLink:
    """A pymavlink ground station that set up signing at wall time `now` (as mavutil.setup_signing does)."""
    g = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    g.signing.secret_key = key
    g.signing.link_id = link_id
    g.signing.sign_outgoing = True
    g.signing.timestamp = timestamp_of(now)
    return g


def _gcs_accepts(g: mavlink.MAVLink, data: bytes) -> bool:
    m = g.decode(bytearray(data))
    return bool(m._signed)


def test_outgoing_timestamp_follows_the_clock_so_a_late_gcs_accepts_it() -> None:
    """Finding 1: ~200 packets a second for 70 s, then a GCS sets up signing: it must accept our packets
    (pymavlink's own +1 per packet would be ~70 s behind: "more than a minute old")."""
    clock = FakeClock(T0)
    codec = mio.MavCodec(1, 1, link_id=3, signing=SigningState(KEY, clock))
    for _ in range(70 * 200):
        codec.encode("heartbeat", 2, 12, 0, 0, 3)
        clock.t += 1 / 200
    late = _gcs(clock.t)
    pkt = codec.encode("heartbeat", 2, 12, 0, 0, 3)
    assert _gcs_accepts(late, pkt)
    assert pkt[-13] == 3  # our link id
    ts = int.from_bytes(pkt[-12:-6], "little")
    assert abs(ts - timestamp_of(clock.t)) <= 2


def test_timestamp_never_decreases_and_adopts_a_newer_valid_one() -> None:
    clock = FakeClock(T0)
    st = SigningState(KEY, clock)
    a = st.next_timestamp()
    clock.t -= 5.0  # the wall clock stepped back
    b = st.next_timestamp()
    assert b == a + 1
    g = _gcs(T0 + 100.0)  # a GCS whose clock is 100 s ahead
    frame = bytes(g.heartbeat_encode(6, 8, 0, 0, 4).pack(g))
    assert st.verify(frame, 255, 190) == "signed"
    assert st.next_timestamp() > timestamp_of(T0 + 99.0)


def test_forged_packet_changes_nothing_and_genuine_ones_still_pass() -> None:
    """Finding 2: a forged packet (no key) with timestamp 2^48 - 1 for the GCS's stream is refused and does
    not lock the GCS out; pymavlink's own check would have recorded the timestamp first."""
    clock = FakeClock(T0)
    st = SigningState(KEY, clock)
    forger = _gcs(T0, key=bytes(32))
    forger.signing.timestamp = MAX_TIMESTAMP - 1
    forged = bytes(forger.param_set_encode(1, 1, b"ATC_K1", 9.0, 9).pack(forger))
    assert forged[-13] == 0 and int.from_bytes(forged[-12:-6], "little") == MAX_TIMESTAMP - 1
    assert st.verify(forged, 255, 190) == "bad_signature"
    assert st.streams == {} and st.timestamp == 0
    genuine = _gcs(T0)
    for _ in range(3):
        assert st.verify(bytes(genuine.param_set_encode(1, 1, b"ATC_K1", 3.0, 9).pack(genuine)), 255, 190) == "signed"
    # the same through the codec (what the daemon runs), and pymavlink's own check for contrast
    codec = mio.MavCodec(1, 1, signing=st)
    forger.signing.timestamp = MAX_TIMESTAMP - 1
    assert [codec.signature_state(m) for m in codec.decode(bytes(forger.param_set_encode(
        1, 1, b"ATC_K1", 9.0, 9).pack(forger)))] == ["bad"]
    ok = codec.decode(bytes(genuine.param_set_encode(1, 1, b"ATC_K1", 4.0, 9).pack(genuine)))
    assert [codec.signature_state(m) for m in ok] == ["signed"]


def test_one_stream_table_for_both_links_stops_a_cross_link_replay() -> None:
    """Finding 3: a signed packet captured on one link and replayed on the other is a replay."""
    st = SigningState(KEY, FakeClock(T0))
    gcs_codec = mio.MavCodec(1, 1, link_id=1, signing=st)
    off_codec = mio.MavCodec(1, 1, link_id=2, signing=st)
    g = _gcs(T0)
    captured = bytes(g.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(g))
    assert [gcs_codec.signature_state(m) for m in gcs_codec.decode(captured)] == ["signed"]
    replay = off_codec.decode(captured)
    assert [off_codec.signature_state(m) for m in replay] == ["bad"]
    assert off_codec.signature_reason(replay[0]) == "replayed"
    # each link signs with its own link id
    assert gcs_codec.encode("heartbeat", 2, 12, 0, 0, 3)[-13] == 1
    assert off_codec.encode("heartbeat", 2, 12, 0, 0, 3)[-13] == 2


def test_new_stream_more_than_a_minute_old_is_stale() -> None:
    st = SigningState(KEY, FakeClock(T0))
    old = _gcs(T0 - 61.0)
    assert st.verify(bytes(old.heartbeat_encode(6, 8, 0, 0, 4).pack(old)), 255, 190) == "stale"
    recent = _gcs(T0 - 59.0)
    assert st.verify(bytes(recent.heartbeat_encode(6, 8, 0, 0, 4).pack(recent)), 255, 191) == "signed"


def test_tlog_strips_signatures(tmp_path) -> None:
    """Finding 4: the spec asks that signatures be stripped from logs; the stripped frame stays valid."""
    codec = mio.MavCodec(1, 1, signing=SigningState(KEY, FakeClock(T0)))
    pkt = codec.encode("attitude", 5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    assert pkt[2] & 1 and len(pkt) > 13
    path = tmp_path / "x.tlog"
    w = mio.TlogWriter(path)
    w.write(pkt, wall_time=T0)
    w.close()
    raw = path.read_bytes()
    assert struct.unpack(">Q", raw[:8])[0] == int(T0 * 1e6)
    frame = raw[8:]
    assert len(frame) == len(pkt) - 13 and not frame[2] & 1
    plain = mavlink.MAVLink(None)
    m = plain.decode(bytearray(frame))
    assert m.get_type() == "ATTITUDE" and abs(m.roll - 0.1) < 1e-6
