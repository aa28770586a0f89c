"""Issue 24, the ground-station side: nobody who can send UDP to the GCS ports can flood the loop, use the
daemon as an amplifier, steer the streams of the configured ground station, or fill its log.

Real `python -m attctl run` and `python -m sitl` (tests/testkit.py `Harness`), real UDP sockets on
127.0.0.0/8 only (Linux lets a socket bind any 127.x.y.z address, so 1,500 "hosts" are 1,500 sockets on
distinct loopback addresses). Every wait is bounded; the figures each test measures are printed.

- finding 1: a HEARTBEAT from each of 1,500 sources, then a PARAM_SET / mode-request flood, while the
  daemon flies the SITL in real time at 1 kHz: the tick rate stays within 5 % of the quiet rate, no
  failsafe, the live ground station keeps its telemetry, the peer table stays bounded;
- finding 2: bytes out / bytes in for every request type a stranger (a sender that is not a peer) can
  send, ≤ 2; a stranger's SET_MESSAGE_INTERVAL / PARAM_SET ATC_SR_* change nothing the configured ground
  station receives; the parameter list goes to its requester only; message intervals are per link;
- finding 8: client-triggered notices (STATUSTEXT and log lines) are rate-limited;
- finding 12: PARAM_* with target_system 0 are ignored; refused unsigned frames are not in the tlog.
"""

from __future__ import annotations

import os
import socket
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from testkit import Harness, final_stats, read_state, recv

from attctl import procs

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2

ARM, SET_MODE, SET_INTERVAL, GET_INTERVAL, REQ_MSG = 400, 176, 511, 510, 512
REQ_CAPABILITIES, REQ_PROTOCOL_VERSION, PREFLIGHT_STORAGE = 520, 519, 245
HOLD = (4, 3)
ARMED = 128
KEY = bytes(range(32))


def _packer(src_system: int = 200, src_component: int = 190, key: bytes | None = None) -> mavlink2.MAVLink:
    p = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    if key is not None:
        p.signing.secret_key, p.signing.link_id, p.signing.sign_outgoing = key, 0, True
        p.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return p


def _pack(p: mavlink2.MAVLink, msg) -> bytes:
    return bytes(msg.pack(p))


def _drain_bytes(sock: socket.socket) -> tuple[int, int]:
    """(datagrams, bytes) waiting on a non-blocking socket, read and dropped."""
    n = size = 0
    while True:
        try:
            data = sock.recv(65535)
        except (BlockingIOError, InterruptedError):
            return n, size
        except OSError:  # ICMP port unreachable of an earlier send
            continue
        n += 1
        size += len(data)


def _loopback_socket(host: str) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, 0))
        s.setblocking(False)
    except OSError:
        s.close()
        raise
    return s


def _flood_hosts(n: int) -> list[str]:
    """`n` distinct loopback addresses, none of them 127.0.0.1 (where the test's own clients are)."""
    return [f"127.{1 + i // 62500}.{(i // 250) % 250 + 1}.{i % 250 + 1}" for i in range(n)]


def _ticks_in(t: np.ndarray, a: float, b: float) -> float:
    """Ticks per second recorded with control time in [a, b) (real time: the monotonic clock)."""
    return float(((t >= a) & (t < b)).sum()) / (b - a)


# ---------------------------------------------------------------------------------- finding 1
@pytest.mark.slow
def test_heartbeat_flood_and_request_flood_leave_the_1khz_loop_alone(tmp_path: Path, harness: Harness) -> None:
    """Finding 1. The daemon flies the real-time SITL at 1 kHz (HOLD, armed); a ground station at the
    configured address and one more that announced itself with HEARTBEATs (an admitted peer) watch. Ten
    cycles of 1.5 s quiet, then 1.5 s of flood: one HEARTBEAT from each of 1,500 loopback addresses, then
    PARAM_SET (accepted, refused, ATC_SR_ATT = 1000) and DO_SET_MODE requests (modes not ours, bad
    numbers) at 1,000 a second from 16 more. The median over the cycles of (tick rate in the flood window /
    tick rate in the quiet window before it) is at least 0.95 (adjacent windows: the machine's own load
    drifts more slowly than that), the failsafe is never on, both ground stations keep getting ATTITUDE,
    and only the few spoofed senders that found a free place were sent more than twice what they sent.
    (The spoofed senders that found a place keep it for links.peer_timeout, 10 s, into the next quiet
    windows: three more targets of the streams, about 1 % of a core.)"""
    state = tmp_path / "state.csv"
    sitl = harness.sitl("sim.mode=realtime", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "controller.lockstep=false", "controller.rate_hz=1000", "mode=HOLD",
                       "safety.auto_arm=true", f"record.state_file={state}", extra=["--duration", "200"])
    gcs_local = d.ready["gcs_local_port"]
    target = ("127.0.0.1", gcs_local)
    peer = harness.gcs(source_system=250, talk_to=gcs_local)
    hosts = _flood_hosts(1500)
    flooders: list[socket.socket] = []
    writers = [_loopback_socket(f"127.200.0.{i + 1}") for i in range(16)]
    try:
        assert recv(m, "HEARTBEAT", 20, lambda h: h.system_status == 4 and h.base_mode & ARMED) is not None, \
            d.text()[-2000:]
        peer.mav.heartbeat_send(6, 8, 0, 0, 4)
        assert recv(peer, "ATTITUDE", 5) is not None, "the announced ground station gets no telemetry"
        hb = _packer(201)
        hb_pkt = _pack(hb, hb.heartbeat_encode(6, 8, 0, 0, 4))
        pw = _packer(202)
        storm = [_pack(pw, pw.param_set_encode(1, 1, b"ATC_K1", 2.0 + 0.001 * (i % 2), 9)) for i in range(2)]
        storm += [_pack(pw, pw.param_set_encode(1, 1, b"ATC_K1", -5.0, 9)),  # refused: out of range
                  _pack(pw, pw.param_set_encode(1, 1, b"ATC_SR_ATT", 1000.0, 9)),
                  _pack(pw, pw.command_long_encode(1, 1, SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0)),  # POSCTL: not ours
                  _pack(pw, pw.command_long_encode(1, 1, SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0)),  # ACRO
                  _pack(pw, pw.command_long_encode(1, 1, SET_MODE, 0, 1, 4.5, 0, 0, 0, 0, 0))]  # bad numbers
        flooders += [_loopback_socket(host) for host in hosts]
        got = [0] * len(hosts)
        last_hb = [0.0]
        peer_silent = [0, 0.0]  # spans of more than 0.5 s without ATTITUDE at the announced ground station

        def tend() -> None:
            """The announced ground station's 2 Hz HEARTBEAT; every receiving socket read (and counted)."""
            now = time.monotonic()
            if now - last_hb[0] >= 0.5:
                last_hb[0] = now
                peer.mav.heartbeat_send(6, 8, 0, 0, 4)
            while (msg := peer.recv_match(blocking=False)) is not None:
                if msg.get_type() == "ATTITUDE":
                    peer_silent[1] = now
            if peer_silent[1] and now - peer_silent[1] > 0.5:
                peer_silent[0] += 1
                peer_silent[1] = now
            while m.recv_match(blocking=False) is not None:
                pass
            for w in writers:
                _drain_bytes(w)

        def quiet(seconds: float) -> tuple[float, float]:
            t0 = time.monotonic()
            while time.monotonic() < t0 + seconds:
                tend()
                time.sleep(0.01)
            return t0, time.monotonic()

        def flood(seconds: float, offered: float = 1000.0) -> tuple[float, float, int]:
            """The 1,500 HEARTBEATs, then `offered` requests a second for `seconds`."""
            t0 = time.monotonic()
            for f in flooders:
                f.sendto(hb_pkt, target)
            k = 0
            while time.monotonic() < t0 + seconds:
                if k > offered * (time.monotonic() - t0):
                    tend()
                    time.sleep(0.002)
                    continue
                for _ in range(20):
                    writers[k % len(writers)].sendto(storm[k % len(storm)], target)
                    k += 1
            for i, f in enumerate(flooders):
                got[i] += _drain_bytes(f)[1]
            return t0, time.monotonic(), len(hosts) + k

        quiet(2.0)  # settle
        pairs: list[tuple[tuple[float, float], tuple[float, float]]] = []
        sent_total = 0
        cycles = 10
        for _ in range(cycles):
            qw = quiet(1.5)
            a, b, n = flood(1.5)
            pairs.append((qw, (a, b)))
            sent_total += n
        quiet(1.0)
        for i, f in enumerate(flooders):
            got[i] += _drain_bytes(f)[1]
        configured_ok = recv(m, "ATTITUDE", 3) is not None
        assert d.stop() == 0, d.text()[-2000:]
        stats = final_stats(d.text())
        cols = read_state(state)
        t = np.array(cols["t"])
        q = [_ticks_in(t, *qw) for qw, _ in pairs]
        f = [_ticks_in(t, *fw) for _, fw in pairs]
        ratio = float(np.median([fi / qi for fi, qi in zip(f, q, strict=True)]))
        sent_each = cycles * len(hb_pkt)
        amplified = sum(1 for g in got if g > 2 * sent_each)
        print(f"\nticks/s quiet {[round(r) for r in q]}\n        flood {[round(r) for r in f]}: median flood/quiet "
              f"{ratio:.3f} ({100 * (ratio - 1):+.1f} %); {sent_total} datagrams sent; "
              f"{sum(1 for g in got if g)} of {len(hosts)} spoofed sources were sent {sum(got)} bytes "
              f"({amplified} more than twice their {sent_each} bytes); the announced ground station went "
              f"{peer_silent[0]} times 0.5 s without ATTITUDE; lateness_us {stats['lateness_us']}; "
              f"counters {stats['counters']}")
        text = d.text()
        assert "FAILSAFE" not in text.split("Armed", 1)[-1], text[-2000:]
        assert ratio >= 0.95, (q, f, stats)
        assert configured_ok, "the configured ground station lost its telemetry"
        assert peer_silent[0] == 0, "the announced ground station lost its telemetry during the flood"
        in_run = t > pairs[0][0][0]
        assert min(np.array(cols["armed"])[in_run]) == 1.0
        assert all(md == "HOLD" for md, r in zip(cols["mode"], in_run, strict=True) if r)
        # four places, one the announced ground station's; a place is kept for 10 s, a cycle is 3 s
        assert amplified <= 3 * (cycles // 3 + 1), amplified
    finally:
        for s in flooders + writers:
            s.close()


# ---------------------------------------------------------------------------------- finding 2
def _stranger_requests(p: mavlink2.MAVLink) -> dict[str, list[bytes]]:
    """Every kind of request a ground station can send, as a stranger sends it (five of each, where repeating
    makes sense): what it is called in the table → its datagrams."""
    def cmd(c: int, *a: float) -> bytes:
        args = list(a) + [0.0] * (7 - len(a))
        return _pack(p, p.command_long_encode(1, 1, c, 0, *args))

    def ftp(opcode: int) -> bytes:
        return _pack(p, p.file_transfer_protocol_encode(0, 1, 1, bytes([1, 0, 0, opcode] + [0] * 247)))

    five = 5
    return {
        "HEARTBEAT (no place left)": [_pack(p, p.heartbeat_encode(6, 8, 0, 0, 4))] * five,
        "PARAM_REQUEST_LIST": [_pack(p, p.param_request_list_encode(1, 1))] * five,
        "PARAM_REQUEST_READ by name": [_pack(p, p.param_request_read_encode(1, 1, b"ATC_K1", -1))] * five,
        "PARAM_REQUEST_READ by index": [_pack(p, p.param_request_read_encode(1, 1, b"", 3))] * five,
        "PARAM_SET ATC_K1 (accepted)": [_pack(p, p.param_set_encode(1, 1, b"ATC_K1", 2.0, 9))] * five,
        "PARAM_SET ATC_K1 = -5 (refused)": [_pack(p, p.param_set_encode(1, 1, b"ATC_K1", -5.0, 9))] * five,
        "PARAM_SET ATC_SR_ATT = 1000": [_pack(p, p.param_set_encode(1, 1, b"ATC_SR_ATT", 1000.0, 9))] * five,
        "COMMAND_LONG ARM": [cmd(ARM, 1)] * five,
        "COMMAND_LONG DISARM": [cmd(ARM, 0)] * five,
        "COMMAND_LONG DO_SET_MODE HOLD": [cmd(SET_MODE, 1, 4, 3)] * five,
        "COMMAND_LONG DO_SET_MODE POSCTL": [cmd(SET_MODE, 1, 3, 0)] * five,
        "COMMAND_LONG SET_MESSAGE_INTERVAL": [cmd(SET_INTERVAL, 30, 1000)] * five,
        "COMMAND_LONG GET_MESSAGE_INTERVAL": [cmd(GET_INTERVAL, 30)] * five,
        "COMMAND_LONG REQUEST_MESSAGE ATTITUDE": [cmd(REQ_MSG, 30)] * five,
        "COMMAND_LONG REQUEST_MESSAGE AUTOPILOT_VERSION": [cmd(REQ_MSG, 148)] * five,
        "COMMAND_LONG REQUEST_MESSAGE PROTOCOL_VERSION": [cmd(REQ_MSG, 300)] * five,
        "COMMAND_LONG REQUEST_MESSAGE MESSAGE_INTERVAL": [cmd(REQ_MSG, 244, 30)] * five,
        "COMMAND_LONG REQUEST_AUTOPILOT_CAPABILITIES": [cmd(REQ_CAPABILITIES, 1)] * five,
        "COMMAND_LONG REQUEST_PROTOCOL_VERSION": [cmd(REQ_PROTOCOL_VERSION, 1)] * five,
        "COMMAND_LONG PREFLIGHT_STORAGE write": [cmd(PREFLIGHT_STORAGE, 1)] * five,
        "COMMAND_LONG unknown command": [cmd(31337)] * five,
        "COMMAND_INT REQUEST_MESSAGE AUTOPILOT_VERSION": [
            _pack(p, p.command_int_encode(1, 1, 0, REQ_MSG, 0, 0, 148, 0, 0, 0, 0, 0, 0))] * five,
        "TIMESYNC": [_pack(p, p.timesync_encode(0, 1000 + i)) for i in range(five)],
        "MISSION_REQUEST_LIST": [_pack(p, p.mission_request_list_encode(1, 1, 0))] * five,
        "MISSION_COUNT": [_pack(p, p.mission_count_encode(1, 1, 3, 0))] * five,
        "MISSION_CLEAR_ALL": [_pack(p, p.mission_clear_all_encode(1, 1, 0))] * five,
        "FILE_TRANSFER_PROTOCOL ListDirectory": [ftp(3)] * five,
        "FILE_TRANSFER_PROTOCOL None": [ftp(0)] * five,
        "FILE_TRANSFER_PROTOCOL OpenFileRO (refused)": [_pack(p, p.file_transfer_protocol_encode(
            0, 1, 1, bytes([1, 0, 0, 4, 15] + [0] * 7) + b"/parameter.json".ljust(239, b"\0")))] * five,
        "FILE_TRANSFER_PROTOCOL BurstReadFile": [ftp(15)] * five,
        "SET_MODE (not ours)": [_pack(p, p.set_mode_encode(1, 1, 99))] * five,
        "SET_ATTITUDE_TARGET": [_pack(p, p.set_attitude_target_encode(0, 1, 1, 0, [1.0, 0.0, 0.0, 0.0],
                                                                      0.0, 0.0, 0.0, 0.5))] * five,
        "REQUEST_DATA_STREAM": [_pack(p, p.request_data_stream_encode(1, 1, 0, 50, 1))] * five,
    }


def _collect(sock: socket.socket, quiet_s: float = 1.0, limit_s: float = 6.0) -> tuple[int, list]:
    """(bytes, messages) arriving on `sock` until none has for `quiet_s` (at most `limit_s`)."""
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    size, msgs = 0, []
    end = time.monotonic() + limit_s
    last = time.monotonic()
    while time.monotonic() < end and time.monotonic() - last < quiet_s:
        try:
            data = sock.recv(65535)
        except (BlockingIOError, InterruptedError):
            time.sleep(0.01)
            continue
        except OSError:
            continue
        last = time.monotonic()
        size += len(data)
        msgs += [m for m in (rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
    return size, msgs


def _rate(m, seconds: float) -> tuple[float, dict[str, int]]:
    """(bytes a second, messages by type) arriving at pymavlink connection `m` over `seconds`."""
    size, types = 0, Counter()
    while m.recv_match(blocking=False) is not None:
        pass
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = m.recv_match(blocking=True, timeout=0.05)
        if msg is not None:
            size += len(msg.get_msgbuf())
            types[msg.get_type()] += 1
    return size / seconds, dict(types)


def test_nothing_a_stranger_sends_is_amplified_more_than_twice(tmp_path: Path, harness: Harness) -> None:
    """Finding 2. For every request type, a stranger (a sender that is neither the configured remote nor an
    admitted peer: here the four places of the GCS link are held by live ground stations, so even its
    HEARTBEAT finds none) receives at most twice the bytes it sent. Its SET_MESSAGE_INTERVAL and PARAM_SET
    ATC_SR_ATT change nothing the configured ground station receives, nothing is persisted, and its
    PARAM_REQUEST_LIST sends the list to nobody. Commands from a sender that never sends a HEARTBEAT (a plain
    pymavlink script) are still answered. The table of ratios is printed (docs/security.md has it)."""
    pfile = tmp_path / "params.yaml"
    m = harness.gcs()
    d = harness.daemon(procs.port_of(harness.udp_socket()), m, extra=["--params", str(pfile)])
    target = ("127.0.0.1", d.ready["gcs_local_port"])
    holders = [_loopback_socket(f"127.10.0.{i + 1}") for i in range(4)]
    strangers: list[socket.socket] = []
    try:
        assert m.wait_heartbeat(timeout=15), d.text()[-1500:]
        hp = _packer(240)
        hold = _pack(hp, hp.heartbeat_encode(6, 8, 0, 0, 4))
        last_hold = [0.0]

        def hold_places() -> None:
            if time.monotonic() - last_hold[0] >= 1.0:
                last_hold[0] = time.monotonic()
                for h in holders:
                    h.sendto(hold, target)
                    _drain_bytes(h)

        hold_places()
        end = time.monotonic() + 5
        while time.monotonic() < end and not all(_drain_bytes(h)[0] for h in holders):
            time.sleep(0.05)  # each holder is a peer once telemetry reaches it
        before = _rate(m, 2.0)
        table: list[tuple[str, int, int, float, list[str]]] = []
        for k, (kind, packets) in enumerate(_stranger_requests(_packer(200)).items()):
            hold_places()
            s = _loopback_socket(f"127.20.{k // 250}.{k % 250 + 1}")
            strangers.append(s)
            sent = 0
            for pkt in packets:
                s.sendto(pkt, target)
                sent += len(pkt)
                time.sleep(0.05)
            got, msgs = _collect(s)
            table.append((kind, sent, got, got / sent, sorted({x.get_type() for x in msgs})))
        hold_places()
        after = _rate(m, 2.0)
        m.mav.param_request_read_send(1, 1, b"ATC_SR_ATT", -1)
        sr = recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_SR_ATT")
        assert d.stop() == 0
        c = final_stats(d.text())["counters"]
        width = max(len(r[0]) for r in table)
        print(f"\n{'request from a stranger':{width}}  bytes in  bytes out  out/in  answered with")
        for kind, sent, got, ratio, types in table:
            print(f"{kind:{width}}  {sent:8d}  {got:9d}  {ratio:6.2f}  {', '.join(types) or '-'}")
        print(f"configured ground station: {before} before, {after} after (B/s, messages); counters {c}")
        worst = max(table, key=lambda r: r[3])
        assert worst[3] <= 2.0, worst
        answered = {kind: types for kind, _, _, _, types in table}
        for kind in ("COMMAND_LONG ARM", "COMMAND_LONG DO_SET_MODE HOLD", "COMMAND_LONG SET_MESSAGE_INTERVAL"):
            assert "COMMAND_ACK" in answered[kind], (kind, answered[kind])  # a HEARTBEAT-less script is answered
        assert answered["PARAM_REQUEST_READ by name"] == ["PARAM_VALUE"]
        assert answered["HEARTBEAT (no place left)"] == ["HEARTBEAT"]
        assert answered["PARAM_REQUEST_LIST"] == []
        assert 0.7 * before[0] <= after[0] <= 1.3 * before[0], (before, after)  # the stranger changed no rate
        assert sr is not None and sr.param_value == 50.0
        assert "ATC_SR_ATT" not in (pfile.read_text() if pfile.exists() else "")
        assert c.get("param_list_refused", 0) == 5 and c.get("param_refused_not_peer", 0) == 5, c
    finally:
        for s in holders + strangers:
            s.close()


def test_a_gcs_remote_off_loopback_needs_an_explicit_bind(tmp_path: Path) -> None:
    """Binding: a GCS link whose remote is not on loopback is refused (exit 2, naming links.gcs and links.bind)
    unless links.bind says which address to bind; nothing binds every interface by itself."""
    import subprocess

    from testkit import PY, ROOT

    base = [PY, "-m", "attctl", "run", "--check-config", "--set", "telemetry.enabled=false"]
    out = subprocess.run([*base, "--set", "links.gcs=udpout:192.0.2.7:14550"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2, out.stderr[-1500:]
    assert "192.0.2.7 is not on loopback" in out.stderr and "links.bind" in out.stderr, out.stderr[-1500:]
    ok = subprocess.run([*base, "--set", "links.gcs=udpout:192.0.2.7:14550", "--set", "links.bind=0.0.0.0"],
                        cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr[-1500:]
    assert "bind: 0.0.0.0" in ok.stdout


# ---------------------------------------------------------------------------------- findings 8 and 12
def test_client_triggered_notices_and_log_lines_are_rate_limited(harness: Harness) -> None:
    """Finding 8: 100 refused DO_SET_MODE in a second (one mode, and 100 different modes), 100 accepted and
    100 refused PARAM_SETs: a few STATUSTEXT and log lines each, not hundreds (PX4: once a second)."""
    m = harness.gcs()
    d = harness.daemon(procs.port_of(harness.udp_socket()), m)
    try:
        assert m.wait_heartbeat(timeout=15), d.text()[-1500:]
        bursts = {
            "one mode not ours": [m.mav.command_long_encode(1, 1, SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0)] * 100,
            "100 modes not ours": [m.mav.command_long_encode(1, 1, SET_MODE, 0, 1, 100 + i, 0, 0, 0, 0, 0)
                                   for i in range(100)],
            "PARAM_SET accepted": [m.mav.param_set_encode(1, 1, b"ATC_K2", 2.0 + 0.01 * (i % 2), 9)
                                   for i in range(100)],
            "PARAM_SET refused": [m.mav.param_set_encode(1, 1, b"ATC_K2", -1.0, 9)] * 100,
        }
        said: dict[str, tuple[int, int]] = {}
        for kind, msgs in bursts.items():
            lines_before = len(d.text().splitlines())
            texts = 0
            t0 = time.monotonic()
            for msg in msgs:
                m.mav.send(msg)
                time.sleep(0.008)  # 100 in about a second
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                st = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.05)
                texts += st is not None and st.chunk_seq == 0  # a notice longer than 50 bytes comes in chunks
            said[kind] = (texts, len(d.text().splitlines()) - lines_before)
            assert time.monotonic() - t0 < 5
        assert d.stop() == 0
        print(f"\n100 requests in a second → (STATUSTEXT, log lines): {said}")
        for kind, (texts, lines) in said.items():
            assert 1 <= texts <= 3 and lines <= 3, (kind, texts, lines)
    finally:
        d.close()


def test_arming_and_offboard_refusals_are_rate_limited(harness: Harness) -> None:
    """Finding 8, the commander's part: 100 refused ARM (no vehicle state) and 100 refused OFFBOARD (no
    setpoint stream) in a second each: a few STATUSTEXT and log lines, not a hundred."""
    m = harness.gcs()
    d = harness.daemon(procs.port_of(harness.udp_socket()), m)
    try:
        assert m.wait_heartbeat(timeout=15), d.text()[-1500:]
        said = {}
        for kind, msg in (("ARM refused", m.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)),
                          ("OFFBOARD refused", m.mav.command_long_encode(1, 1, SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))):
            lines_before = len(d.text().splitlines())
            texts = 0
            for _ in range(100):
                m.mav.send(msg)
                time.sleep(0.008)
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                st = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.05)
                texts += st is not None and st.chunk_seq == 0
            said[kind] = (texts, len(d.text().splitlines()) - lines_before)
        assert d.stop() == 0
        print(f"\n100 refused requests in a second → (STATUSTEXT, log lines): {said}")
        for kind, (texts, lines) in said.items():
            assert 1 <= texts <= 3 and lines <= 3, (kind, texts, lines)
    finally:
        d.close()


def test_parameter_messages_for_system_0_are_ignored_and_refused_frames_not_recorded(tmp_path: Path,
                                                                                       harness: Harness) -> None:
    """Finding 12: PARAM_SET / PARAM_REQUEST_READ / PARAM_REQUEST_LIST with target_system 0 are not for us (PX4
    requires an exact match); with signing on, an unsigned PARAM_SET from a stranger is refused and is not in
    the tlog, while the signed one from the ground station is."""
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(KEY)
    key_file.chmod(0o600)
    tlog = tmp_path / "gcs.tlog"
    m = harness.gcs()
    m.setup_signing(KEY, sign_outgoing=True, link_id=0)
    d = harness.daemon(procs.port_of(harness.udp_socket()), m, f"signing.key_file={key_file}",
                       extra=["--tlog", str(tlog)])
    target = ("127.0.0.1", d.ready["gcs_local_port"])
    stranger = _loopback_socket("127.30.0.1")
    try:
        assert recv(m, "HEARTBEAT", 15) is not None, d.text()[-1500:]
        m.mav.param_set_send(0, 1, b"ATC_K1", 3.0, 9)
        m.mav.param_request_read_send(0, 1, b"ATC_K1", -1)
        m.mav.param_request_list_send(0, 1)
        assert recv(m, "PARAM_VALUE", 1.5) is None
        plain = _packer(77)
        stranger.sendto(_pack(plain, plain.param_set_encode(1, 1, b"ATC_K1", 7.0, 9)), target)
        m.mav.param_request_read_send(1, 1, b"ATC_K1", -1)
        p = recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1")
        assert p is not None and p.param_value == 2.0
        m.mav.param_set_send(1, 1, b"ATC_K1", 4.0, 9)
        assert recv(m, "PARAM_VALUE", 3, lambda x: x.param_id == "ATC_K1" and x.param_value == 4.0)
        assert d.stop() == 0
        c = final_stats(d.text())["counters"]
        from pymavlink import mavutil

        log = mavutil.mavlink_connection(str(tlog))
        sets = []
        while (msg := log.recv_match(type="PARAM_SET")) is not None:
            sets.append((msg.get_srcSystem(), msg.target_system, msg.param_value))
        print(f"\nPARAM_SET frames in the tlog (source, target, value): {sets}; counters {c}")
        assert c.get("wrong_target", 0) == 3 and c.get("unsigned_refused", 0) == 1, c
        assert (77, 1, 7.0) not in sets and (255, 1, 4.0) in sets
    finally:
        stranger.close()
