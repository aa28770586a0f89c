"""Issue 24 on the SITL side: who may fly the plant, and the plant nobody flies.

Real processes (`python -m sitl`, `attctl run`, an attacker `python` script) over real UDP on 127.0.0.1.
The SITL serves one client (the first valid sender, or `sim.client`) until that client has been silent for
`sim.client_timeout` or its socket closed; with `signing.key_file` only validly signed senders count. Every
wait is bounded; what a stranger received is read after the SITL has stopped (nothing can still be on its way).
"""

from __future__ import annotations

import json
import os
import re
import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_sitl import DT_US, PY, ROOT, SimState, advance, connect, sitl
from testkit import Harness, read_csv_columns, sim_time, sitl_counters, wait_sim_time

from sitl.client import SimClient

FLIP = (0.0, 1.0, 0.0, 0.0)  # rotor 2 (left) alone at full speed: rolls the vehicle over within a second

ATTACKER = r'''
"""Tries to fly the SITL on port argv[1] for argv[2] s, as in issue 24 finding 3: a HEARTBEAT every 2 ms to
become its client, FLIP answering every state it is sent, and FLIP sprayed around the sim time it guesses
(argv[3] s at its start, then the wall clock). Prints one JSON line: datagrams sent, states received."""
import json, sys, time
from sitl.client import SimClient

port, seconds, t0 = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
flip = (0.0, 1.0, 0.0, 0.0)
c = SimClient(port)
sent = states = rounds = 0
start = time.monotonic()
while (now := time.monotonic()) - start < seconds:
    rounds += 1
    c.heartbeat()
    sent += 1
    st = c.recv_state(0.002)
    while st is not None:
        states += 1
        c.send_controls(st.t_us, flip)
        sent += 1
        st = c.recv_state(0.0005)
    if rounds % 10 == 0:
        guess = int(round((t0 + now - start) * 1000)) * 1000
        for k in range(-5, 6):
            c.send_controls(max(0, guess + k * 1000), flip)
            sent += 1
print(json.dumps({"sent": sent, "states": states}), flush=True)
'''


def _nothing_received(c: SimClient) -> bool:
    """True when nothing at all is queued on `c`'s socket (read without waiting)."""
    c.sock.setblocking(False)
    c._timeout = None
    try:
        c.sock.recvfrom(4096)
    except BlockingIOError:
        return True
    return False


def _key_file(tmp_path: Path, name: str = "sim.key", text: str = "sim link passphrase") -> Path:
    path = tmp_path / name
    path.write_text(text)
    os.chmod(path, 0o600)
    return path


# ---------------------------------------------------------------------------- finding 3: a stranger flies


def test_an_attacker_never_reaches_the_plant_the_daemon_flies(tmp_path: Path, harness: Harness) -> None:
    truth, state = tmp_path / "truth.csv", tmp_path / "state.csv"
    sitl_child = harness.sitl("sim.speed=1.0", f"truth.file={truth}", "truth.decimation=1")
    d = harness.daemon(sitl_child, None, "mode=HOLD", "safety.auto_arm=true", f"record.state_file={state}")
    assert wait_sim_time(state, 0.5, 30), d.text()[-2000:]
    script = tmp_path / "attacker.py"
    script.write_text(ATTACKER)
    t_start = sim_time(state)
    attacker = harness.group.start("attacker", [PY, str(script), str(sitl_child.ready["port"]), "3.0",
                                                f"{t_start:.3f}"], cwd=ROOT)
    assert attacker.wait(60) == 0, attacker.text()
    t_end = sim_time(state)
    report = json.loads(attacker.text().strip().splitlines()[-1])
    assert d.stop() == 0, d.text()[-2000:]
    assert sitl_child.stop() == 0
    cnt = sitl_counters(sitl_child.text())
    # The attacker was sent nothing and every datagram of its was counted and ignored.
    assert report["states"] == 0, report
    assert 0.9 * report["sent"] <= cnt["foreign"] <= report["sent"], (report, cnt)
    assert cnt["clients"] == 1, cnt
    # The daemon flew on through the attack, and the plant only ever flew its commands.
    assert t_end - t_start > 1.0, (t_start, t_end)
    col = {k: np.array(v) for k, v in read_csv_columns(truth).items()}
    during = (col["t"] >= t_start) & (col["t"] <= t_end)
    cmds = np.stack([col[f"c{i}"] for i in (1, 2, 3, 4)], axis=1)
    assert not np.any(np.all(cmds == np.array(FLIP), axis=1)), "the attacker's command reached the plant"
    assert np.all(col["armed"][during] == 1.0)
    assert np.abs(np.stack([col["phi"], col["theta"]])).max() < 0.05  # HOLD: level throughout


# ----------------------------------------------------------------------------------------------- signing


def test_with_signing_an_unsigned_sender_is_refused_even_as_the_first_client(tmp_path: Path) -> None:
    key_file = _key_file(tmp_path)
    from attctl.mavlink.signing import signing_key_from_file

    key = signing_key_from_file(key_file)
    with sitl(f"signing.key_file={key_file}", "sim.resend_timeout=0.2", "sim.heartbeat_hz=0") as s:
        unsigned, wrong = SimClient(s.port), SimClient(s.port, key=bytes(32))
        signed = SimClient(s.port, key=key)
        try:
            for _ in range(5):  # first in, but unsigned or wrongly signed: nobody's client
                unsigned.heartbeat()
                unsigned.send_controls(0, FLIP)
                wrong.heartbeat()
                wrong.send_controls(0, FLIP)
            c, st = signed, None
            for _ in range(25):
                c.heartbeat()
                st = c.recv_state(0.2)
                if st is not None:
                    break
            assert st is not None, "a signed client got no state"
            assert st.t_us == 0 and st.attitude == (0.0, 0.0, 0.0)  # nothing was applied before it
            again = c.recv_state(3.0)  # the state resent, signed anew (a replayed signature would be refused)
            assert again == st
            for _ in range(3):
                st = advance(c, st, [0.5] * 4)
            unsigned.send_controls(st.t_us, FLIP)  # the client's own sim time, from strangers: ignored
            wrong.send_controls(st.t_us, FLIP)
            st = advance(c, st, [0.5] * 4)
            assert c.refused == 0  # every state and heartbeat it took was validly signed
        finally:
            c.close()
        assert s.stop() == 0
        try:
            assert _nothing_received(unsigned) and _nothing_received(wrong)
        finally:
            unsigned.close()
            wrong.close()
    cnt = s.counters()
    assert cnt["clients"] == 1 and cnt["steps"] == 4, cnt
    assert cnt["unsigned_refused"] == 10 and cnt["bad_signature"] == 10, cnt
    assert cnt["foreign"] == 2, cnt


def test_a_key_file_others_may_read_is_refused_at_start_up(tmp_path: Path) -> None:
    import subprocess

    key_file = _key_file(tmp_path)
    os.chmod(key_file, 0o644)
    r = subprocess.run([PY, "-m", "sitl", "--set", "sim.port=0", "--set", f"signing.key_file={key_file}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "signing.key_file" in r.stderr and "chmod 600" in r.stderr, r.stderr


# ---------------------------------------------------------------------- one client at a time, and after it


def test_a_silent_client_gives_way_after_the_timeout_and_not_before() -> None:
    with sitl("sim.client_timeout=3", "sim.resend_timeout=30", "sim.heartbeat_hz=0") as s:
        a, st = connect(s.port)
        b = SimClient(s.port)
        try:
            st = advance(a, st, [0.5] * 4)
            b.heartbeat()  # a is alive: b is ignored...
            st = advance(a, st, [0.5] * 4)  # ...and a still flies (its answer came after b's heartbeat)
            assert _nothing_received(b)
            # a falls silent (its socket stays open): after sim.client_timeout b is served, where a left
            got: SimState | None = None
            deadline = time.monotonic() + 30
            while got is None and time.monotonic() < deadline:
                b.heartbeat()
                got = b.recv_state(0.2)
            assert got == st, (got, st)
            a.send_controls(st.t_us, FLIP)  # a came back: now it is the stranger
            nxt = advance(b, got, [0.5] * 4)
            assert nxt.t_us == st.t_us + DT_US
        finally:
            a.close()
            b.close()
        assert s.stop() == 0
    cnt = s.counters()
    assert cnt["clients"] == 2 and cnt["steps"] == 3 and cnt["client_gone"] == 0, cnt
    assert cnt["foreign"] >= 2, cnt
    assert "silent for 3 s: replaced" in s.stderr


def test_a_restarted_daemon_is_served_without_waiting_for_the_timeout(tmp_path: Path, harness: Harness) -> None:
    # sim.client_timeout is an hour: only noticing that the first daemon's socket closed lets the second in.
    sitl_child = harness.sitl("sim.speed=1.0", "sim.client_timeout=3600")
    first, second = tmp_path / "first.csv", tmp_path / "second.csv"
    d1 = harness.daemon(sitl_child, None, "mode=HOLD", f"record.state_file={first}", name="daemon1")
    assert wait_sim_time(first, 0.3, 30), d1.text()[-2000:]
    assert d1.stop() == 0
    t_stop = sim_time(first)
    d2 = harness.daemon(sitl_child, None, "mode=HOLD", f"record.state_file={second}", name="daemon2")
    assert wait_sim_time(second, t_stop + 0.3, 60), (sitl_child.text()[-2000:], d2.text()[-2000:])
    assert d2.stop() == 0
    assert sitl_child.stop() == 0
    assert "went away (port unreachable)" in sitl_child.text()
    cnt = sitl_counters(sitl_child.text())
    assert cnt["clients"] == 2 and cnt["client_gone"] >= 1, cnt


def test_only_the_configured_client_is_served() -> None:
    a = SimClient(9)  # bound first, so that its port can be the SITL's sim.client; pointed at the SITL below
    try:
        with sitl(f"sim.client=127.0.0.1:{a.local_address[1]}", "sim.heartbeat_hz=0") as s:
            b = SimClient(s.port)
            a.remote = ("127.0.0.1", s.port)
            try:
                for _ in range(3):
                    b.heartbeat()  # first, valid, and not the one configured
                st = None
                for _ in range(25):
                    a.heartbeat()
                    st = a.recv_state(0.2)
                    if st is not None:
                        break
                assert st is not None and st.t_us == 0
                advance(a, st, [0.5] * 4)
            finally:
                s.stop()
                try:
                    assert _nothing_received(b)
                finally:
                    b.close()
    finally:
        a.close()
    cnt = s.counters()
    assert cnt["clients"] == 1 and cnt["foreign"] == 3 and cnt["steps"] == 1, cnt


def test_realtime_streams_to_its_client_only() -> None:
    with sitl("sim.mode=realtime", "sim.state_rate_hz=200", speed="1.0") as s:
        a, st = connect(s.port)
        b = SimClient(s.port)
        try:
            b.heartbeat()
            a.send_controls(0, [0.5] * 4, lockstep=False)
            got = [a.recv_state(2.0) for _ in range(20)]
            assert all(g is not None for g in got)
        finally:
            s.stop()
            try:
                assert _nothing_received(b)
            finally:
                a.close()
                b.close()
    cnt = s.counters()
    assert cnt["clients"] == 1 and cnt["foreign"] == 1, cnt


# ------------------------------------------------------------------------------------- finding 12 (SITL part)


def test_a_default_sitl_left_disarmed_stays_at_rest(tmp_path: Path, harness: Harness) -> None:
    # The default SITL with a disarmed daemon for 25 s of sim time (from the paper's x(0) it tumbled out of the
    # range the daemon accepts after ~16-19 s).
    truth, state = tmp_path / "truth.csv", tmp_path / "state.csv"
    sitl_child = harness.sitl("sim.speed=max", "sim.duration=25", f"truth.file={truth}", "truth.decimation=50")
    d = harness.daemon(sitl_child, None, f"record.state_file={state}")  # HOLD, not armed
    assert sitl_child.wait(180) == 0, sitl_child.text()[-2000:]
    assert d.stop() == 0, d.text()[-2000:]
    col = {k: np.array(v) for k, v in read_csv_columns(truth).items()}
    assert col["t"][-1] >= 25.0 - 0.05 - 1e-9 and np.all(col["armed"] == 0.0)
    assert np.all(np.stack([col[k] for k in ("phi", "theta", "psi", "p", "q", "r")]) == 0.0)
    cnt = sitl_counters(sitl_child.text())
    assert cnt["steps"] == 25000 and cnt["state_clamped"] == 0, cnt


@pytest.mark.skipif(sys.platform != "linux", reason="IP_RECVERR is Linux's")
def test_the_sitl_socket_queues_icmp_errors() -> None:
    # What the immediate hand-over rests on: the SITL's socket has IP_RECVERR on.
    from sitl.config import load_sitl_config
    from sitl.server import SitlServer

    srv = SitlServer(load_sitl_config(None, ["sim.port=0"]), log=open(os.devnull, "w"))  # noqa: SIM115
    try:
        assert srv._recverr and srv.sock.getsockopt(socket.IPPROTO_IP, 11) == 1
    finally:
        srv.log.close()
        srv.link.close()
        srv.truth.close()


def test_a_signing_daemon_flies_a_signing_sitl_and_an_unsigned_one_cannot(tmp_path: Path, harness: Harness) -> None:
    """The same key file for `attctl sitl` and `attctl run`: the daemon's sim link signs its controls and
    heartbeats and takes only signed states, so the pair flies every step; a daemon without the key gets no
    step of a signing SITL, and a signing daemon takes no state from an unsigned SITL."""
    key = _key_file(tmp_path)
    s = harness.sitl("sim.speed=max", "sim.duration=1", f"signing.key_file={key}")
    d = harness.daemon(s, None, "mode=TRAJECTORY", "safety.auto_arm=true", f"signing.key_file={key}")
    assert s.wait(60) == 0, s.text()[-1500:]
    c = sitl_counters(s.text())
    assert c["steps"] == 1000 and c["unsigned_refused"] == 0 and c["bad_signature"] == 0, c
    assert d.stop() == 0
    # an unsigned daemon against the signing SITL: refused, the plant does not step
    s2 = harness.sitl("sim.speed=max", "sim.duration=1", f"signing.key_file={key}", "sim.status_period=0.1",
                      name="sitl2")
    d2 = harness.daemon(s2, None, "mode=TRAJECTORY", "safety.auto_arm=true", name="daemon2")
    assert s2.wait_for(re.compile(r"unsigned_refused=[1-9]"), 30), s2.text()[-1500:]  # its hellos, refused
    assert d2.stop() == 0
    assert s2.stop() == 0
    c2 = sitl_counters(s2.text())
    assert c2["steps"] == 0 and c2["unsigned_refused"] > 0, c2
    # a signing daemon against an unsigned SITL: no state taken
    s3 = harness.sitl("sim.speed=max", "sim.duration=1", name="sitl3")
    d3 = harness.daemon(s3, None, "mode=TRAJECTORY", "safety.auto_arm=true", f"signing.key_file={key}",
                        name="daemon3")
    assert d3.wait_for("Refused unsigned or wrongly signed traffic on the sim link", 20), d3.text()[-1500:]
    assert d3.stop() == 0
