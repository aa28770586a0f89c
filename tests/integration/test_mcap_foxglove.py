"""`attctl telemetry --mcap` and `--foxglove` with the real components, on loopback only.

- a real flight (SITL + daemon subprocesses, lockstep) recorded by an `attctl telemetry --mcap` subprocess,
  read back with the `mcap` reader: channels, schemas, message count, fields, times;
- a recorder killed with SIGKILL: its file reads up to its last chunk;
- `--foxglove`: a WebSocket client speaking the Foxglove protocol (subprotocol foxglove.sdk.v1) gets
  serverInfo, an advertise per key as vehicles appear, and the messages it subscribed to.

Zenoh endpoints are explicit loopback tcp endpoints, multicast scouting off. Whoever listens binds port 0
and reports the port it got: `attctl telemetry --listen tcp/127.0.0.1:0` on its ready line (`zenoh_listen`),
an in-process `Telemetry` in `endpoints`; the WebSocket server binds port 0 and reports it on its ready
line too. Children run under the `harness` fixture (attctl.procs): every wait is bounded, every child is
stopped at teardown.
"""

from __future__ import annotations

import json
import math
import re
import signal
import struct
import time
from collections import Counter
from pathlib import Path

import pytest
from testkit import PY, ROOT, Harness, zenoh_endpoint

from attctl.telemetry import EPHEMERAL_LOOPBACK, Telemetry, TelemetrySettings

pytest.importorskip("mcap")
from attctl.telemetry.schemas import schema_for
from attctl.telemetry.tool.recording import FLUSH_S, read_mcap

pytestmark = pytest.mark.slow


def wait_for_key(ep: str, key: str, timeout: float) -> bool:
    """Whether a sample on `key` arrives within `timeout` s at a zenoh client connected to `ep`."""
    import threading

    import zenoh

    from attctl.telemetry import zenoh_config_json

    seen = threading.Event()
    with zenoh.open(zenoh.Config.from_json5(zenoh_config_json("client", [], [ep], False, True))) as session:
        session.declare_subscriber(key, lambda _s: seen.set())
        return seen.wait(timeout)


def listening_publisher(key_prefix: str) -> tuple[Telemetry, str]:
    """An in-process publisher listening on an OS-chosen loopback port: (publisher, the endpoint it bound)."""
    tel = Telemetry(TelemetrySettings(listen=(EPHEMERAL_LOOPBACK,), key_prefix=key_prefix, state_hz=0.0),
                    log=print).open()
    assert tel.active, "telemetry did not open"
    [ep] = [loc for loc in tel.endpoints["listen"] if loc.startswith("tcp/127.0.0.1:")]
    assert not ep.endswith(":0"), ep
    return tel, ep


def state_sample(t: float, seq: int) -> dict:
    return {"t": t, "seq": seq, "law": "nftbsc", "armed": True, "mode": "TRAJECTORY",
            "attitude": [0.1, -0.2, 0.3], "rates": [0.0, 0.0, float("nan")], "ref": [0.0, 0.0, 0.0],
            "ref_rate": [0.0, 0.0, 0.0], "z1": [0.1, -0.2, 0.3], "z2": [0.0, 0.0, 0.0],
            "torque": [1e-3, -2e-3, 3e-4], "torque_applied": [1e-3, -2e-3, 3e-4], "thrust": 7.36,
            "rotor_speed": [400.0, 401.0, 402.0, 403.0], "saturated": False}


def declared(schema: dict, payload: dict, where: str) -> None:
    """Every field of `payload` is a property of `schema`, of its type (null allowed: non-finite floats)."""
    kinds = {"number": (int, float), "integer": (int,), "string": (str,), "boolean": (bool,), "array": (list,),
             "object": (dict,)}
    for name, value in payload.items():
        assert name in schema["properties"], f"{where}.{name} is not in the schema"
        prop = schema["properties"][name]
        if value is None:
            continue
        assert isinstance(value, kinds[prop["type"]]), (where, name, value)
        if prop["type"] in ("number", "integer"):
            assert not isinstance(value, bool), (where, name)
        if prop["type"] == "object" and prop["properties"]:
            declared(prop, value, f"{where}.{name}")
        if prop["type"] == "array":
            item = prop["items"]["type"]
            assert all(v is None or isinstance(v, kinds[item]) for v in value), (where, name, value)
            if "minItems" in prop:
                assert prop["minItems"] <= len(value) <= prop["maxItems"], (where, name, value)


# ------------------------------------------------------------------------------------------------ MCAP


def test_real_flight_recorded_to_mcap_and_read_back(tmp_path: Path, harness: Harness) -> None:
    from mcap.reader import make_reader

    out = tmp_path / "flight.mcap"
    # the recorder listens first (on an OS-chosen port, reported on its ready line), so that it sees the
    # whole flight (the daemon connects to it)
    rec = harness.telemetry("--mcap", str(out), "--listen", EPHEMERAL_LOOPBACK, name="recorder")
    assert rec.wait_for("mcap: recording attctl/** to", 30), rec.text()
    ep = zenoh_endpoint(rec)
    assert rec.ready["mcap"] == str(out) and rec.ready["zenoh_listen"] == [ep]
    sitl = harness.sitl("sim.speed=max", "sim.duration=3")
    daemon = harness.daemon(sitl, None, "mode=TRAJECTORY", "safety.auto_arm=true",
                            "telemetry.enabled=true", "telemetry.listen=[]", f"telemetry.connect=[{ep}]",
                            "telemetry.state_hz=100", extra=["--duration", "120"])
    sitl.wait(120)  # lockstep: the SITL stops by itself at sim time 3 s
    assert sitl.returncode == 0, sitl.text()[-2000:]
    # `loop` is published once a second of wall time, and at full speed the flight may take less: keep
    # the daemon until a loop sample has been seen (on the endpoint its ready line reports) before stopping it
    assert wait_for_key(zenoh_endpoint(daemon), "attctl/1/loop", 30), daemon.text()[-2000:]
    assert daemon.stop(15) == 0, daemon.text()[-2000:]
    rec.send_signal(signal.SIGTERM)  # a clean close: summary and footer
    assert rec.wait(30) == 0, rec.text()[-2000:]
    text = rec.text()
    n_said = int(re.search(r"mcap: \S+: (\d+) messages on (\d+) channels", text).group(1))

    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()  # a complete file: summary section and footer
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert {"attctl/1/state", "attctl/1/loop", "attctl/1/status", "attctl/1/events"} <= set(topics), topics
        for topic, ch in topics.items():
            assert ch.message_encoding == "json"
            sch = summary.schemas[ch.schema_id]
            assert sch.encoding == "jsonschema"
            name, expected = schema_for(topic)
            assert sch.name == name and json.loads(sch.data) == json.loads(json.dumps(expected)), topic
            assert "publish_time" in ch.metadata and ch.metadata["zenoh_key"] == topic
        messages = [(ch.topic, m) for _s, ch, m in reader.iter_messages(log_time_order=False)]
    assert stats.message_count == len(messages) == n_said
    counts = Counter(t for t, _ in messages)
    assert {topics[t].id: c for t, c in counts.items()} == dict(stats.channel_message_counts)
    # 3 s of sim time at state_hz=100: the whole flight, every sample (the recorder listened first)
    assert 290 <= counts["attctl/1/state"] <= 302, counts
    assert stats.chunk_count >= 1 and len(summary.chunk_indexes) == stats.chunk_count

    states = [(m, json.loads(m.data)) for t, m in messages if t == "attctl/1/state"]
    schema_of = {t: json.loads(summary.schemas[ch.schema_id].data) for t, ch in topics.items()}
    for topic, m in messages:
        declared(schema_of[topic], json.loads(m.data), topic)
    ts = [p["t"] for _, p in states]
    assert all(b > a for a, b in zip(ts, ts[1:], strict=False)) and max(ts) >= 2.95, ts[-3:]
    assert [m.sequence for m, _ in states] == [p["seq"] for _, p in states]
    for m, p in states:
        assert m.publish_time == round(p["t"] * 1e9)  # the control clock (sim time), ns
        assert abs(m.log_time / 1e9 - time.time()) < 600  # receive time: Unix ns
        for field in ("attitude", "ref", "z1", "torque", "torque_applied"):
            assert len(p[field]) == 3 and all(isinstance(v, float) and math.isfinite(v) for v in p[field])
        assert len(p["rotor_speed"]) == 4 and p["law"] == "nftbsc"
    assert any(p["armed"] for _, p in states) and states[-1][1]["mode"] == "TRAJECTORY"
    assert max(abs(v) for v in states[-1][1]["z1"]) < 0.05  # it tracked
    log_times = [m.log_time for _, m in messages]
    assert log_times == sorted(log_times)  # receive order
    events = [json.loads(m.data) for t, m in messages if t == "attctl/1/events"]
    assert any("Armed" in e["text"] for e in events), events
    ev = next(m for t, m in messages if t == "attctl/1/events")
    assert ev.publish_time == round(json.loads(ev.data)["wall_time"] * 1e9)
    loop = [m for t, m in messages if t == "attctl/1/loop"]
    assert all(m.publish_time == m.log_time for m in loop)

    # the matplotlib picture of the layout's panels, from this file
    png = tmp_path / "flight.png"
    import subprocess

    done = subprocess.run([PY, str(ROOT / "docs" / "mcap_plot.py"), str(out), "-o", str(png)], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert png.read_bytes().startswith(b"\x89PNG")


def test_sigkilled_recorder_file_reads_to_its_last_chunk(tmp_path: Path, harness: Harness) -> None:
    from mcap.reader import make_reader
    from mcap.records import Chunk, Footer
    from mcap.stream_reader import StreamReader

    out = tmp_path / "cut.mcap"
    tel, ep = listening_publisher("attctl/5")
    assert tel.active
    try:
        rec = harness.telemetry("--mcap", str(out), "--connect", ep, name="recorder")
        assert rec.wait_for("mcap: recording", 30), rec.text()
        seq = 0
        sizes: list[int] = []
        t0 = time.monotonic()
        # 200 Hz of state until the file has grown three times (three chunks written), at most 60 s
        while time.monotonic() - t0 < 60:
            tel.publish_state(seq * 0.005, state_sample(seq * 0.005, seq))
            seq += 1
            size = out.stat().st_size if out.exists() else 0
            if not sizes or size != sizes[-1]:
                sizes.append(size)
            if len(sizes) >= 5:  # header, then the metadata record, then >= 3 chunks
                break
            time.sleep(0.005)
        assert len(sizes) >= 5, sizes
        killed_ns = time.time_ns()
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
    finally:
        tel.close()

    # no summary, no footer: the seeking reader cannot open it (whatever mcap raises for that)
    with open(out, "rb") as f, pytest.raises(Exception):  # noqa: B017
        make_reader(f).get_summary()
    records = []
    with open(out, "rb") as f:
        try:
            for r in StreamReader(f, emit_chunks=True).records:
                records.append(r)
        except Exception:  # the cut tail
            pass
    chunks = [r for r in records if isinstance(r, Chunk)]
    assert len(chunks) >= 2 and not any(isinstance(r, Footer) for r in records)

    got = list(read_mcap(out))
    assert got, "nothing readable"
    assert {ch.topic for _s, ch, _m in got} == {"attctl/5/state"}
    seqs = [json.loads(m.data)["seq"] for _s, _ch, m in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # a clean prefix: no hole, nothing garbled
    # everything but the open chunk made it: the last message is at most about FLUSH_S before the kill
    lag_s = (killed_ns - got[-1][2].log_time) / 1e9
    assert 0 <= lag_s < FLUSH_S + 4.0, lag_s


@pytest.mark.parametrize("how", ["SIGINT", "duration"])
def test_recorder_closes_cleanly(tmp_path: Path, harness: Harness, how: str) -> None:
    from mcap.reader import make_reader

    out = tmp_path / "rec.mcap"
    tel, ep = listening_publisher("attctl/3")
    extra = ["--duration", "4"] if how == "duration" else []
    try:
        rec = harness.telemetry("--mcap", str(out), "--connect", ep, *extra, name="recorder")
        assert rec.wait_for("mcap: recording", 30), rec.text()
        k = 0
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            tel.publish_state(k * 0.01, state_sample(k * 0.01, k))
            if k % 50 == 0:
                tel.publish_event(f"e{k}")
            k += 1
            time.sleep(0.01)
        if how == "SIGINT":
            rec.send_signal(signal.SIGINT)
        assert rec.wait(30) == 0, rec.text()
    finally:
        tel.close()
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        n = summary.statistics.message_count
        assert n == sum(1 for _ in reader.iter_messages()) > 50
    assert f"{n} messages" in rec.text()


# -------------------------------------------------------------------------------------------- Foxglove


def test_foxglove_websocket_client_gets_server_info_advertise_and_messages(harness: Harness) -> None:
    pytest.importorskip("foxglove")
    from websockets.sync.client import connect

    tel, ep = listening_publisher("attctl/9")
    tel2 = None
    try:
        bridge = harness.telemetry("--foxglove", "--foxglove-port", "0", "--connect", ep, name="bridge")
        assert bridge.wait_for("foxglove: serving", 30), bridge.text()
        port = int(re.search(r"foxglove: serving \S+ on ws://127\.0\.0\.1:(\d+)", bridge.text()).group(1))
        assert bridge.ready["foxglove"] == f"ws://127.0.0.1:{port}" and bridge.ready["zenoh_connect"] == [ep]
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            info = json.loads(ws.recv(timeout=10))
            assert info["op"] == "serverInfo" and info["name"] == "attctl"
            channels: dict[str, dict] = {}
            seq = 0
            # foxglove-sdk queues a channel's advertisement before it records the channel for the client,
            # so a subscribe sent the instant the advertisement arrives can be refused ("Unknown channel
            # ID: N") when the server thread is preempted in between (seen under CPU load). The channel
            # is known a moment later: a client subscribes again, as this one does (a few times at most).
            subscribe: dict[int, str] = {}  # channel id -> its subscribe message
            resubscribed: list[int] = []

            def pump_until(cond, timeout: float = 20.0) -> list:
                """Publish state samples while reading the socket until cond(received) holds."""
                nonlocal seq
                got: list = []
                end = time.monotonic() + timeout
                while time.monotonic() < end and not cond(got):
                    tel.publish_state(seq * 0.01, state_sample(seq * 0.01, seq))
                    if tel2 is not None:
                        tel2.publish_state(seq * 0.01, state_sample(seq * 0.01, seq))
                    seq += 1
                    try:
                        msg = ws.recv(timeout=0.02)
                    except TimeoutError:
                        continue
                    if isinstance(msg, str):
                        doc = json.loads(msg)
                        if doc["op"] == "advertise":
                            channels.update({c["topic"]: c for c in doc["channels"]})
                        m = re.fullmatch(r"Unknown channel ID: (\d+)", str(doc.get("message", "")))
                        if doc["op"] == "status" and m and int(m.group(1)) in subscribe and len(resubscribed) < 5:
                            resubscribed.append(int(m.group(1)))
                            ws.send(subscribe[int(m.group(1))])
                    got.append(msg)
                return got

            pump_until(lambda _g: "attctl/9/state" in channels)
            ch = channels["attctl/9/state"]  # advertised when the first sample arrived
            assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
            assert ch["schemaName"] == "attctl.State"
            schema = json.loads(ch["schema"])
            assert schema["type"] == "object" and "attitude" in schema["properties"]
            subscribe[ch["id"]] = json.dumps({"op": "subscribe", "subscriptions": [{"id": 42, "channelId": ch["id"]}]})
            ws.send(subscribe[ch["id"]])
            got = pump_until(lambda g: sum(isinstance(m, bytes) for m in g) >= 20)
            data = [m for m in got if isinstance(m, bytes)]
            if resubscribed:
                print(f"subscribed again after the SDK's 'Unknown channel ID' for channels {resubscribed}")
            assert len(data) >= 20, ([m for m in got if isinstance(m, str)][:5], resubscribed, tel.stats(),
                                     bridge.text()[-1500:])
            seqs = []
            for m in data:
                op, sub_id, ts = struct.unpack_from("<BIQ", m)
                assert (op, sub_id) == (1, 42)  # messageData on our subscription
                assert abs(ts / 1e9 - time.time()) < 600  # log time = receive time, Unix ns
                payload = json.loads(m[13:])
                assert payload["rates"][2] is None and payload["law"] == "nftbsc"
                seqs.append(payload["seq"])
            assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)

            # a second vehicle appears: its channel is advertised to the connected client
            tel2 = Telemetry(TelemetrySettings(listen=(), connect=(ep,), key_prefix="attctl/10", state_hz=0.0),
                             log=print).open()
            pump_until(lambda _g: "attctl/10/state" in channels, 30)
            assert channels["attctl/10/state"]["id"] != ch["id"]
        bridge.send_signal(signal.SIGINT)
        assert bridge.wait(30) == 0, bridge.text()
        assert re.search(r"foxglove: \d+ messages forwarded on 2 channels", bridge.text()), bridge.text()
    finally:
        tel.close()
        if tel2 is not None:
            tel2.close()
