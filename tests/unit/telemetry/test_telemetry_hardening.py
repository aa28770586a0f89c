"""Issue 24 (findings 7 and 10), the pieces: what `attctl telemetry` prints is safe for a terminal, its
queues and tables are bounded, secret files are checked as ssh checks keys, published documents hide
secrets. End-to-end attacks on the real processes: tests/integration/test_telemetry_security.py.

Real components where there are some: the `mcap` reader, a WebSocket client (`websockets`) against the
real bridge on a loopback port 0; every wait is bounded and on a condition, never a fixed sleep.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import struct
import time
from pathlib import Path

import pytest
from testkit import wait_until

from attctl.config.schema import ConfigError, load_config
from attctl.config.sections import AttctlConfig
from attctl.telemetry import session as zs
from attctl.telemetry.publisher import REDACTED, TelemetrySettings, redact
from attctl.telemetry.tool import cli
from attctl.telemetry.tool.limits import KEY_MAX_CHARS, SCHEMA_MAX_BYTES, ChannelCap, channel_schema
from attctl.telemetry.tool.sinks import Inbox
from attctl.telemetry.tool.terminal import LINE_MAX, UNSAFE, safe_text

#: What a forger writes to drive a terminal: window title (OSC), clear screen + home (CSI), an 8-bit CSI
#: (C1 U+009B), carriage return and backspaces over earlier text, a bell, a newline forging a line of its
#: own, a right-to-left override, DEL.
HOSTILE = ("\x1b]0;pwned\x07\x1b[2J\x1b[H\u009b31m\rARMED\x08\x08\x07\nattctl/1/status disarmed mode=HOLD"
           "\u202etxt\x7f")


def terminal_safe(text: str) -> bool:
    """No character a terminal could act on (C0 but the line end, DEL, C1, bidi/format characters)."""
    return not UNSAFE.search(text.replace("\n", ""))


# --------------------------------------------------------------------------------- terminal output


def test_safe_text_escapes_every_control_and_keeps_the_rest() -> None:
    out = safe_text(HOSTILE)
    assert terminal_safe(out) and "\n" not in out
    assert "\\u001b]0;pwned\\u0007" in out and "\\u009b31m" in out and "\\u202e" in out  # visible, inert
    assert safe_text("attctl/1/state t=1.000 φ ünï €") == "attctl/1/state t=1.000 φ ünï €"  # plain text stays
    assert len(safe_text("x" * 5000, 100)) == 100 and safe_text("x" * 5000, 100).endswith("...")


def test_format_sample_of_forged_payloads_cannot_drive_the_terminal() -> None:
    lines = [cli.format_sample("attctl/1/events", {"text": HOSTILE, "severity": HOSTILE}),
             cli.format_sample("attctl/1/status", {"armed": False, "mode": HOSTILE, "failsafe": HOSTILE}),
             cli.format_sample("attctl/1/state", {"t": 1.0, "law": HOSTILE, "mode": HOSTILE * 100}),
             cli.format_sample(f"attctl/1/{HOSTILE}", {HOSTILE: HOSTILE}),
             cli.format_sample("attctl/1/x", HOSTILE)]
    for line in lines:
        assert terminal_safe(line) and "\n" not in line, repr(line)
        assert len(line) <= LINE_MAX


def test_json_lines_stay_json_with_the_same_meaning_and_no_raw_control() -> None:
    payload = {"text": "\u009b2J\u0085 \x7f \u2028 ok", "n": 1}
    raw = json.dumps(payload, ensure_ascii=False).encode()  # C1, DEL, U+2028 raw: legal inside JSON strings
    line = cli._json_line("attctl/1/events", raw)
    assert terminal_safe(line)
    assert json.loads(line) == {"key": "attctl/1/events", "payload": payload}
    not_json = cli._json_line("k\x1b[2J", b"\x1b]0;t\x07 plain")
    assert terminal_safe(not_json) and json.loads(not_json) == {"key": "k\x1b[2J", "payload": "\x1b]0;t\x07 plain"}


def test_rate_table_is_bounded_per_key_and_in_keys() -> None:
    table = cli.RateTable(window_s=10.0, max_keys=5)
    now = 1000.0
    for i in range(100_000):  # 100 kHz for 1 s on one key
        table.add("attctl/1/state", now + i * 1e-5)
    assert len(table.buckets["attctl/1/state"]) <= 10 / table.BUCKET_S + 2
    for i in range(3000):
        table.add(f"k{i}\x1b[2J", now + 1.0)
    assert len(table.totals) == 5 and table.other == 2996  # 4 new keys got rows; the rest are counted
    text = table.render(now + 1.0)
    assert terminal_safe(text.replace("\n", "")) and "2996 samples of keys beyond the first 5" in text
    row = next(r for r in text.splitlines() if r.startswith("attctl/1/state"))
    cols = row.split()
    assert int(cols[-1]) == 100_000 and 80_000 <= float(cols[2]) <= 120_000  # avg rate over the window


# ------------------------------------------------------------------------------------------- inbox


def test_inbox_bounds_items_and_bytes_and_drops_as_told() -> None:
    newest = Inbox(maxsize=1000, max_bytes=10 * Inbox.size_of("k", b"x" * 100), drop="newest")
    oldest = Inbox(maxsize=1000, max_bytes=10 * Inbox.size_of("k", b"x" * 100), drop="oldest")
    for i in range(50):
        newest.offer(i, "k", b"x" * 100)
        oldest.offer(i, "k", b"x" * 100)
    assert len(newest) == len(oldest) == 10 and newest.dropped == oldest.dropped == 40
    assert [newest.get(0)[0] for _ in range(10)] == list(range(10))  # the first ones kept
    assert [oldest.get(0)[0] for _ in range(10)] == list(range(40, 50))  # the newest kept
    assert newest.bytes == oldest.bytes == 0
    assert "dropping the oldest held" in oldest.warning() and oldest.warning() == ""  # said once
    big = Inbox(sample_max=1000)
    assert big.too_big(5000) and not big.offer(0, "k", b"x" * 5000) and big.oversize == 2 and len(big) == 0
    assert "2 too large" in big.lost_text()


# ---------------------------------------------------------------------------------- channel limits


def test_channel_cap_and_schema_size_cap() -> None:
    said: list[str] = []
    cap = ChannelCap("mcap", 3, said.append)
    assert all(cap.admit(f"k{i}", i) for i in range(3))
    assert not cap.admit("k3", 3) and not cap.admit("k" * (KEY_MAX_CHARS + 1), 0)
    assert cap.refused == 2 and len(said) == 1 and "more than 3 keys" in said[0]
    huge = {f"f{i}": [{"a": 1, "b": "x"}] for i in range(2000)}
    name, data = channel_schema("sitl/1/huge", huge)
    assert len(data) <= SCHEMA_MAX_BYTES and json.loads(data)["type"] == "object"
    assert len(channel_schema("attctl/1/state", {})[1]) > 1000  # attctl's own schemas are kept whole


def test_mcap_recorder_gives_at_most_max_channels_keys_a_channel(tmp_path: Path) -> None:
    pytest.importorskip("mcap")
    from mcap.reader import make_reader

    from attctl.telemetry.tool.recording import McapRecorder

    said: list[str] = []
    rec = McapRecorder(tmp_path / "r.mcap", max_channels=10, warn=said.append).open()
    for i in range(3000):
        rec.write(f"attctl/flood/k{i}", {"v": i}, b'{"v":%d}' % i, time.time_ns())
    rec.close()
    with open(tmp_path / "r.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert len(summary.channels) == 10 and summary.statistics.message_count == 10
    assert rec.cap.refused == 2990 and len(said) == 1 and "2990 samples" in rec.summary()


# ------------------------------------------------------------------------------------------ Foxglove


def ws_handshake(port: int, rcvbuf: int | None = None) -> tuple[socket.socket, int]:
    """A raw WebSocket client connection (subprotocol foxglove.sdk.v1) that reads only the HTTP answer:
    (socket, HTTP status)."""
    s = socket.socket()
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.settimeout(10)
    s.connect(("127.0.0.1", port))
    s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
              b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
              b"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n")
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = s.recv(1)
        if not chunk:
            break
        head += chunk
    return s, int(head.split(b" ", 2)[1]) if head else 0


def ws_send_text(s: socket.socket, text: str) -> None:
    """One masked text frame (client to server)."""
    data = text.encode()
    mask = b"\x01\x02\x03\x04"
    head = bytes([0x81])
    head += bytes([0x80 | len(data)]) if len(data) < 126 else bytes([0x80 | 126]) + struct.pack(">H", len(data))
    s.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))


@pytest.fixture
def bridge():
    from attctl.telemetry.tool.foxglove_bridge import FoxgloveBridge

    made = []

    def make(**kw: object) -> FoxgloveBridge:
        said: list[str] = []
        br = FoxgloveBridge("127.0.0.1", 0, warn=said.append, **kw).open()
        br.said = said  # type: ignore[attr-defined]
        made.append(br)
        return br

    yield make
    for br in made:
        br.close()


def test_bridge_refuses_clients_beyond_its_limit(bridge) -> None:
    from websockets.sync.client import connect

    br = bridge(max_clients=2)
    with contextlib.ExitStack() as stack:
        for _ in range(2):
            ws = stack.enter_context(connect(f"ws://127.0.0.1:{br.port}", subprotocols=["foxglove.sdk.v1"],
                                             open_timeout=10))
            assert json.loads(ws.recv(timeout=10))["op"] == "serverInfo"
        assert wait_until(lambda: br.clients == 2)
        third, status = ws_handshake(br.port)
        third.close()
        assert status == 503  # refused before the WebSocket opens
        assert br.refused == 1 and len([w for w in br.said if "refusing more" in w]) == 1
    assert wait_until(lambda: br.clients == 0)
    fourth, status = ws_handshake(br.port)  # room again
    fourth.close()
    assert status == 101


def test_a_client_that_does_not_read_costs_at_most_its_backlog_then_is_dropped(bridge) -> None:
    from websockets.sync.client import connect

    backlog = 256 << 10
    br = bridge(client_backlog=backlog, stall_s=1.0)
    br.write("attctl/1/state", {"t": 0.0}, b'{"t":0.0}', time.time_ns())  # the channel exists
    lazy, status = ws_handshake(br.port, rcvbuf=4096)
    assert status == 101
    ws_send_text(lazy, json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 1}]}))
    with connect(f"ws://127.0.0.1:{br.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as good:
        assert json.loads(good.recv(timeout=10))["op"] == "serverInfo"
        assert json.loads(good.recv(timeout=10))["op"] == "advertise"
        good.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": 1}]}))
        assert wait_until(lambda: br.clients == 2 and all(c.subs for c in br._clients))
        data = b'{"t":1.0,"pad":"' + b"x" * 1000 + b'"}'
        peak = 0
        for _ in range(4000):  # 4 MB for each client: 16 times the backlog, paced by the reading client
            br.write("attctl/1/state", {}, data, time.time_ns())
            peak = max(peak, br.queued_bytes)
            msg = good.recv(timeout=10)  # the reading client gets every message
            assert isinstance(msg, bytes) and msg.endswith(data)
        print(f"\nnon-reading client: peak queued {peak} bytes for a backlog of {backlog}, "
              f"{br.dropped} messages dropped")
        assert peak <= backlog + 2 * (len(data) + 13) and br.dropped > 2000  # + the reader's in flight
        assert len([w for w in br.said if "not reading fast enough" in w]) == 1
        # the stalled one is disconnected, not the reader
        assert wait_until(lambda: (br.tick(), br.clients == 1)[1], 20)
        assert br.disconnected == 1
    lazy.close()


def test_bridge_answers_bad_client_messages_without_echo_and_caps_channels(bridge) -> None:
    from websockets.sync.client import connect

    br = bridge(max_channels=3)
    for i in range(10):
        br.write(f"attctl/{i}/state", {}, b"{}", time.time_ns())
    assert len(br._channels) == 3 and br.cap.refused == 7
    with connect(f"ws://127.0.0.1:{br.port}", subprotocols=["foxglove.websocket.v1"], open_timeout=10) as ws:
        assert ws.subprotocol == "foxglove.websocket.v1"
        assert json.loads(ws.recv(timeout=10))["op"] == "serverInfo"
        assert len(json.loads(ws.recv(timeout=10))["channels"]) == 3
        ws.send("\x1b]0;pwned\x07 not json")
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 99}]}))
        answers = [json.loads(ws.recv(timeout=10)) for _ in range(2)]
        assert [a["op"] for a in answers] == ["status", "status"]
        assert "pwned" not in json.dumps(answers) and answers[1]["message"] == "Unknown channel ID: 99"
    assert "7 samples of keys beyond the channel limit dropped" in br.summary()


# ------------------------------------------------------------------------------- secrets and files


def write(path: Path, text: str, mode: int) -> str:
    path.write_text(text)
    os.chmod(path, mode)
    return str(path)


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o602])
def test_secret_files_open_to_group_or_others_are_refused_naming_file_and_fix(tmp_path: Path, mode: int) -> None:
    pw = write(tmp_path / "pw", "s3cret-pw\n", mode)
    with pytest.raises(zs.SecretFileError) as err:
        zs.read_password(pw, "--password-file")
    msg = str(err.value)
    assert pw in msg and f"chmod 600 {pw}" in msg and f"{mode:04o}" in msg and "s3cret" not in msg
    with pytest.raises(ConfigError) as cerr:
        load_config(AttctlConfig, None, ["telemetry.user=attctl", f"telemetry.password_file={pw}"])
    assert "telemetry.password_file" in str(cerr.value) and f"chmod 600 {pw}" in str(cerr.value)


def test_password_and_users_files_are_read_and_checked(tmp_path: Path) -> None:
    assert zs.read_password(write(tmp_path / "a", "s3cret-pw\nignored\n", 0o600)) == "s3cret-pw"
    assert zs.read_password(write(tmp_path / "b", "s3cret-pw", 0o400)) == "s3cret-pw"
    for bad, why in [("", "empty"), (" leading-blank\n", "blank"), ("ctrl\x1bchars\n", "control"),
                     ("short\n", "shorter than 8")]:
        with pytest.raises(zs.SecretFileError, match=why):
            zs.read_password(write(tmp_path / "c", bad, 0o600))
    users = write(tmp_path / "users", "attctl:pw-one\n\nviewer:pw-two\n", 0o600)
    assert zs.check_users_file(users) == 2
    with pytest.raises(zs.SecretFileError) as err:
        zs.check_users_file(write(tmp_path / "u2", "attctl:pw-one\nhunter2-no-colon\n", 0o600))
    assert "line 2" in str(err.value) and "hunter2" not in str(err.value)
    with pytest.raises(ValueError, match="needs --password-file"):
        zs.secure_base(zs.ZenohSecurity(user="attctl", what_password_file="--password-file", what_user="--user"))
    with pytest.raises(ConfigError, match="go together"):
        load_config(AttctlConfig, None, ["telemetry.user=attctl"])


def test_zenoh_config_is_merged_under_attctls_settings_and_checked(tmp_path: Path) -> None:
    acl = {"access_control": {"enabled": True, "default_permission": "allow", "rules": [], "subjects": [],
                              "policies": []}, "mode": "client", "listen": {"endpoints": ["tcp/0.0.0.0:9"]}}
    cfg = write(tmp_path / "z.json5", json.dumps(acl), 0o644)  # readable is fine: it holds no secret
    pw = write(tmp_path / "pw", "s3cret-pw\n", 0o600)
    users = write(tmp_path / "users", "viewer:v\n", 0o600)
    base = zs.secure_base(zs.ZenohSecurity("attctl", pw, users, cfg))
    doc = json.loads(zs.zenoh_config_json("peer", ["tcp/127.0.0.1:0"], [], False, True, base))
    zs.check_config(json.dumps(doc))
    assert doc["access_control"]["enabled"] is True and doc["mode"] == "peer"  # attctl's own settings win
    assert doc["listen"]["endpoints"] == ["tcp/127.0.0.1:0"] and doc["scouting"]["multicast"]["enabled"] is False
    assert doc["transport"]["auth"]["usrpwd"] == {"user": "attctl", "password": "s3cret-pw",
                                                 "dictionary_file": os.path.abspath(users)}
    with pytest.raises(zs.SecretFileError, match="chmod go-w"):
        zs.read_zenoh_config(write(tmp_path / "w.json5", "{}", 0o664))
    inline = write(tmp_path / "i.json5", '{transport: {auth: {usrpwd: {user: "u", password: "hunter2"}}}}', 0o600)
    with pytest.raises(zs.SecretFileError, match="inline") as err:
        zs.read_zenoh_config(inline)
    assert "hunter2" not in str(err.value)
    broken = write(tmp_path / "b.json5", '{transport: {auth: {usrpwd: {password: "hunter2" user: 3}}}}', 0o600)
    with pytest.raises(zs.SecretFileError, match="line 1, column") as err:
        zs.read_zenoh_config(broken)
    assert "hunter2" not in str(err.value)  # zenoh's parse error quotes the line; ours does not
    open_dict = write(tmp_path / "d.json5", json.dumps({"transport": {"auth": {"usrpwd": {
        "dictionary_file": write(tmp_path / "dict", "u:p\n", 0o644)}}}}), 0o600)
    with pytest.raises(zs.SecretFileError, match="chmod 600"):
        zs.read_zenoh_config(open_dict)


def test_published_config_and_error_texts_hide_secrets(tmp_path: Path) -> None:
    pw = write(tmp_path / "pw", "s3cret-pw\n", 0o600)
    users = write(tmp_path / "users", "viewer:viewer-pw\n", 0o600)
    settings = TelemetrySettings(user="attctl", password_file=pw, users_file=users)
    settings.check_files()  # reads both: their passwords are now known to the masker
    doc = {"config": {"telemetry": {"user": "attctl", "password_file": pw, "users_file": users, "zenoh_config": None},
                      "note": f"path {pw}", "oops": "s3cret-pw"}, "params": {"ATC_K1": 2.0}}
    out = json.dumps(redact(doc, settings.security.files()))
    assert pw not in out and users not in out and "s3cret-pw" not in out
    assert json.loads(out)["config"]["telemetry"] == {"user": "attctl", "password_file": REDACTED,
                                                      "users_file": REDACTED, "zenoh_config": None}
    assert zs.error_text(RuntimeError("auth failed for s3cret-pw / viewer-pw at /x/y.rs:12.")) == \
        "auth failed for *** / ***"
