"""Zenoh telemetry over real zenoh sessions on loopback (explicit endpoints, multicast scouting off).

Publisher: attctl.telemetry.Telemetry. Subscribers: an in-process zenoh session and the `attctl telemetry`
CLI as a subprocess. Ports: a publisher that listens binds port 0 and the test reads the port it got
from `Telemetry.endpoints` (the locators zenoh really bound); nothing picks a port and closes it.
Every wait is bounded; subprocesses are killed in `finally`.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import zenoh
from testkit import Harness, LateTcpListener, refusing_tcp_socket, wait_until, zenoh_endpoint

from attctl import telemetry as tm
from attctl.telemetry import Telemetry, TelemetrySettings

REPO = Path(__file__).resolve().parents[2]
STATE_FIELDS = {
    "t": float, "seq": int, "law": str, "armed": bool, "mode": str, "attitude": 3, "rates": 3, "ref": 3,
    "ref_rate": 3, "z1": 3, "z2": 3, "torque": 3, "torque_applied": 3, "thrust": float, "rotor_speed": 4,
    "saturated": bool,
}


#: Listen here: an OS-chosen loopback port, read back with `bound`.
ANY_PORT = tm.EPHEMERAL_LOOPBACK


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def bound(tel: Telemetry) -> str:
    """The loopback tcp endpoint an opened publisher really listens on (its port as bound)."""
    assert tel.active, "telemetry did not open"
    [ep] = [loc for loc in tel.endpoints["listen"] if loc.startswith("tcp/127.0.0.1:")]
    assert int(ep.rsplit(":", 1)[1]) > 0, ep
    return ep


class Sink:
    """An in-process zenoh peer subscribing to `key`, connected to `connect`."""

    def __init__(self, connect: list[str], key: str = "attctl/**", mode: str = "peer") -> None:
        cfg = zenoh.Config.from_json5(tm.zenoh_config_json(mode, [], connect, False, True))
        self.session = zenoh.open(cfg)
        self.samples: list[tuple[str, str, object]] = []
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber(key, self._on)

    def _on(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.samples.append((str(s.key_expr), str(s.encoding), json.loads(s.payload.to_bytes())))

    def of(self, key: str) -> list[object]:
        with self.lock:
            return [p for k, _, p in self.samples if k == key]

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def closer() -> Iterator[list]:
    things: list = []
    yield things
    for th in reversed(things):
        th.close()


def make_sample(t: float, seq: int) -> dict:
    """A state sample as the daemon builds it: numpy arrays and scalars, one non-finite value."""
    return {
        "t": t, "seq": seq, "law": "nftbsc", "armed": np.bool_(True), "mode": "TRAJECTORY",
        "attitude": np.array([0.1, -0.2, 0.3]), "rates": np.array([0.01, 0.02, np.nan]),
        "ref": np.zeros(3), "ref_rate": [0.0, 0.0, 0.0], "z1": np.array([0.1, -0.2, 0.3]),
        "z2": np.array([1.0, np.inf, -1.0]), "torque": np.array([1e-3, -2e-3, 3e-4]),
        "torque_applied": np.array([1e-3, -2e-3, 3e-4]), "thrust": np.float64(7.36),
        "rotor_speed": np.array([400.0, 401.0, 402.0, 403.0], dtype=np.float32), "saturated": False,
    }


def connect_probe(tel: Telemetry, sink: Sink, timeout: float = 10.0) -> None:
    """Publish probe events until the sink has one: the two sessions are matched."""
    key = f"{tel.settings.key_prefix}/events"

    def got() -> bool:
        tel.publish_event("probe")
        return bool(sink.of(key))

    assert wait_until(got, timeout, poll=0.05), "subscriber never connected"


def check_state(p: dict) -> None:
    assert set(p) == set(STATE_FIELDS)
    for name, kind in STATE_FIELDS.items():
        v = p[name]
        if isinstance(kind, int):
            assert isinstance(v, list) and len(v) == kind, name
            assert all(x is None or (isinstance(x, float) and math.isfinite(x)) for x in v), (name, v)
        elif kind is float:
            assert isinstance(v, float) and math.isfinite(v), name
        else:
            assert type(v) is kind, (name, v)


# ----------------------------------------------------------------------------------------- publisher


def test_state_decimated_to_state_hz_with_every_field_typed(closer: list) -> None:
    tel = Telemetry(TelemetrySettings(listen=(ANY_PORT,), key_prefix="attctl/7", state_hz=50.0),
                    log=print).open()
    closer.append(tel)
    assert tel.active
    sink = Sink([bound(tel)])
    closer.append(sink)
    connect_probe(tel, sink)

    dt = 0.001  # a 1 kHz tick, 1 s of sim time → 50 samples at 50 Hz
    for k in range(1000):
        t = 10.0 + k * dt
        tel.publish_state(t, make_sample(t, k))
    assert wait_until(lambda: len(sink.of("attctl/7/state")) >= 50, 10.0)
    time.sleep(0.2)
    states = sink.of("attctl/7/state")
    assert len(states) == 50
    ts = [s["t"] for s in states]
    assert np.allclose(np.diff(ts), 0.02, atol=1.5e-3)
    assert [s["seq"] for s in states] == list(range(0, 1000, 20))
    for s in states:
        check_state(s)
    first = states[0]
    assert first["rates"][2] is None and first["z2"][1] is None  # NaN / Inf → null
    assert first["rotor_speed"] == [400.0, 401.0, 402.0, 403.0]
    assert first["armed"] is True and first["thrust"] == pytest.approx(7.36)
    encodings = {e for k, e, _ in sink.samples if k.endswith("/state")}
    assert encodings == {"application/json"}
    st = tel.stats()
    assert st["active"] and st["dropped"] == 0 and st["keys"]["state"] == 50


def test_every_call_when_state_hz_zero_and_time_reset(closer: list) -> None:
    tel = Telemetry(TelemetrySettings(listen=(ANY_PORT,), key_prefix="attctl/3", state_hz=0.0)).open()
    closer.append(tel)
    ep = bound(tel)
    sink = Sink([ep])
    closer.append(sink)
    connect_probe(tel, sink)
    for k in range(30):
        tel.publish_state(k * 1e-3, make_sample(k * 1e-3, k))
    assert wait_until(lambda: len(sink.of("attctl/3/state")) >= 30)
    assert [s["seq"] for s in sink.of("attctl/3/state")] == list(range(30))

    # decimated publisher: sim time restarting (a new run) resynchronises instead of going silent
    # configured like vehicles 2..N of the demo (listen [], connect to vehicle 1): it still listens on an
    # ephemeral loopback port, which gossip hands to the sink — zenoh peers do not relay for peers
    tel2 = Telemetry(TelemetrySettings(listen=(), connect=(ep,), key_prefix="attctl/4",
                                       state_hz=10.0)).open()
    closer.append(tel2)
    connect_probe(tel2, sink)
    for t, seq in [(5.0, 0), (5.05, 1), (5.1, 2), (0.0, 3), (0.05, 4), (0.1, 5), (float("nan"), 6)]:
        tel2.publish_state(t, make_sample(t, seq))
    assert wait_until(lambda: len(sink.of("attctl/4/state")) >= 4)
    time.sleep(0.2)
    assert [s["seq"] for s in sink.of("attctl/4/state")] == [0, 2, 3, 5]


def test_loop_status_events_truth_and_config_query(closer: list) -> None:
    tel = Telemetry(TelemetrySettings(listen=(ANY_PORT,), key_prefix="attctl/2")).open()
    closer.append(tel)
    ep = bound(tel)
    sitl = Telemetry(TelemetrySettings(listen=(), connect=(ep,), key_prefix="sitl/2")).open()
    closer.append(sitl)
    sink = Sink([ep], key="**")
    closer.append(sink)
    connect_probe(tel, sink)
    connect_probe(sitl, sink)

    loop = {"rate_hz": 1000.0, "ticks": 1000, "overruns": 0,
            "lateness_us": {"p50": 12.0, "p99": 40.0, "max": 90.0},
            "compute_us": {"p50": np.float64(30.0), "p99": 55.0, "max": float("inf")}, "state_age_ms": 0.4}
    status = {"armed": True, "mode": "HOLD", "failsafe": None, "links": {"sim": True, "gcs": False}}
    tel.publish_loop(loop)
    loop["ticks"] = -1  # a snapshot was taken: later mutation does not leak into the published sample
    tel.publish_status(status)
    tel.publish_event("setpoint lost: holding level attitude", "warning")
    sitl.publish("truth", {"t": 1.0, "attitude": np.array([0.0, 0.1, 0.2])})

    assert wait_until(lambda: sink.of("attctl/2/loop") and sink.of("attctl/2/status")
                    and len(sink.of("attctl/2/events")) >= 2 and sink.of("sitl/2/truth"))
    got_loop = sink.of("attctl/2/loop")[0]
    assert got_loop["ticks"] == 1000 and got_loop["compute_us"] == {"p50": 30.0, "p99": 55.0, "max": None}
    assert sink.of("attctl/2/status")[0] == status
    ev = sink.of("attctl/2/events")[-1]
    assert ev["text"] == "setpoint lost: holding level attitude" and ev["severity"] == "warning"
    assert isinstance(ev["wall_time"], float)
    assert sink.of("sitl/2/truth")[0] == {"t": 1.0, "attitude": [0.0, 0.1, 0.2]}

    def query(selector: str) -> list[tuple[str, object]]:
        out = []
        for reply in sink.session.get(selector, timeout=5.0):
            if reply.ok is not None:
                out.append(("ok", json.loads(reply.ok.payload.to_bytes())))
            else:
                out.append(("err", json.loads(reply.err.payload.to_bytes())))
        return out

    assert query("attctl/2/config") == [("err", {"error": "no config provider"})]
    tel.set_config_provider(lambda: {"controller": {"law": "nftbsc", "k1": 2.0, "exponent": Fraction(1, 7),
                                                    "gains": np.array([1.0, 2.0])},
                                     "params": {"ATC_K1": np.float32(2.0), "bad": float("nan")}})
    assert query("attctl/2/config") == [("ok", {"controller": {"law": "nftbsc", "k1": 2.0, "exponent": "1/7",
                                                              "gains": [1.0, 2.0]},
                                                "params": {"ATC_K1": 2.0, "bad": None}})]

    def broken() -> dict:
        raise RuntimeError("params locked")

    tel.set_config_provider(broken)
    [(kind, body)] = query("attctl/2/config")
    assert kind == "err" and "params locked" in body["error"]
    assert tel.active


# ------------------------------------------------------------------------------------------ failures


def test_unreachable_connect_and_failing_listen_never_raise(closer: list) -> None:
    held = refusing_tcp_socket()  # bound, not listening: connections are refused, and the port stays ours
    closer.append(held)
    dead = endpoint(held.getsockname()[1])
    sample = make_sample(0.0, 0)

    logs: list[str] = []
    peer = Telemetry(TelemetrySettings(listen=(), connect=(dead,), state_hz=0.0), log=logs.append).open()
    closer.append(peer)
    assert peer.active and not logs  # a peer keeps retrying the endpoint in the background

    client_logs: list[str] = []
    client = Telemetry(TelemetrySettings(mode="client", connect=(dead,)), log=client_logs.append).open()
    closer.append(client)
    assert not client.active
    assert len(client_logs) == 1 and client_logs[0].startswith("telemetry off:")

    bad_logs: list[str] = []
    bad = Telemetry(TelemetrySettings(listen=("tcp/127.0.0.1:99999",)), log=bad_logs.append).open()
    closer.append(bad)
    assert not bad.active and bad_logs[0].startswith("telemetry off:")

    start = time.monotonic()
    for tel in (peer, client, bad):
        for k in range(500):
            tel.publish_state(k * 1e-3, sample)
        tel.publish_loop({"ticks": 1})
        tel.publish_status({"armed": False})
        tel.publish_event("x")
        tel.publish("truth", {"t": 0.0})
    assert time.monotonic() - start < 5.0  # hang detector, not a speed assertion
    assert peer.active and peer.stats()["errors"] == 0
    assert client.stats() == {"active": False, "published": 0, "dropped": 0, "errors": 0, "queued": 0,
                              "keys": {}}
    assert not Telemetry(TelemetrySettings(enabled=False)).open().active


def test_session_failure_at_runtime_turns_telemetry_off(closer: list) -> None:
    logs: list[str] = []
    hub = Telemetry(TelemetrySettings(listen=(ANY_PORT,), key_prefix="attctl/1", state_hz=0.0)).open()
    closer.append(hub)
    ep = bound(hub)
    tel = Telemetry(TelemetrySettings(listen=(ep,), key_prefix="attctl/2", state_hz=0.0),
                    log=logs.append).open()
    closer.append(tel)
    sink = Sink([ep])
    closer.append(sink)
    connect_probe(tel, sink)

    hub.close()  # the peer it connected through vanishes: publishing goes on, nothing raises
    for k in range(100):
        tel.publish_state(k * 1e-3, make_sample(k * 1e-3, k))
    assert wait_until(lambda: tel.stats()["published"] >= 100)
    assert tel.active and tel.stats()["errors"] == 0

    tel._session.close()  # the session itself dies under the publisher
    for k in range(100):
        tel.publish_state(1.0 + k * 1e-3, make_sample(1.0, k))
    assert wait_until(lambda: not tel.active)
    assert any(m.startswith("telemetry off:") for m in logs)
    tel.publish_state(2.0, make_sample(2.0, 0))
    tel.publish_event("still fine")


def test_close_is_idempotent_bounded_and_flushes() -> None:
    tel = Telemetry(TelemetrySettings(listen=(ANY_PORT,), key_prefix="attctl/5", state_hz=0.0)).open()
    sink = Sink([bound(tel)])
    try:
        connect_probe(tel, sink)
        for k in range(200):
            tel.publish_state(k * 1e-3, make_sample(k * 1e-3, k))
        start = time.monotonic()
        tel.close()
        tel.close()
        assert time.monotonic() - start < 5.0
        assert not tel.active
        assert tel.stats()["published"] + tel.stats()["dropped"] >= 200 + 1
        tel.publish_state(1.0, make_sample(1.0, 0))  # no-op after close
        tel.publish_event("after close")
        assert wait_until(lambda: len(sink.of("attctl/5/state")) == 200, 5.0)
    finally:
        tel.close()
        sink.close()


def test_bounded_queue_drops_and_counts_when_full() -> None:
    tel = Telemetry(TelemetrySettings(listen=("tcp/127.0.0.1:0",), key_prefix="attctl/6", state_hz=0.0)).open()
    try:
        assert tel.active
        sample = make_sample(0.0, 0)
        offered = 3 * tm.QUEUE_MAX  # back to back: far faster than the thread can encode them
        for k in range(offered):
            tel.publish_state(k * 1e-6, sample)
        assert tel.stats()["queued"] <= tm.QUEUE_MAX
        assert wait_until(lambda: tel.stats()["queued"] == 0, 20.0)
        st = tel.stats()
        assert st["dropped"] > 0 and st["published"] + st["dropped"] == offered and st["active"]
    finally:
        tel.close()


def test_encode_json_and_settings_validation() -> None:
    data = json.loads(tm.encode_json({"a": np.array([[1.0, np.nan]]), "b": (np.int64(3), np.float32(0.5)),
                                      "c": float("-inf"), 4: Fraction(1, 7), "d": np.bool_(False)}))
    assert data == {"a": [[1.0, None]], "b": [3, 0.5], "c": None, "4": "1/7", "d": False}
    with pytest.raises(ValueError, match="telemetry.mode"):
        TelemetrySettings(mode="router")
    with pytest.raises(ValueError, match="telemetry.state_hz"):
        TelemetrySettings(state_hz=float("nan"))
    with pytest.raises(ValueError, match="telemetry.key_prefix"):
        TelemetrySettings(key_prefix="attctl/*")
    assert TelemetrySettings(listen=["tcp/127.0.0.1:1"]).listen == ("tcp/127.0.0.1:1",)


# ----------------------------------------------------------------------------- many vehicles and CLI


def cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "attctl", "telemetry", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, timeout: float = 20.0) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
        return proc.returncode, out, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


class Feeder:
    """Publishes state at ~`hz` (wall clock) on each Telemetry from a background thread until stopped."""

    def __init__(self, tels: list[Telemetry], hz: float = 200.0) -> None:
        self.tels, self.dt = tels, 1.0 / hz
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        k = 0
        end = time.monotonic() + 30.0
        while not self.stop.is_set() and time.monotonic() < end:
            for tel in self.tels:
                tel.publish_state(k * self.dt, make_sample(k * self.dt, k))
            if k % 50 == 0:
                for tel in self.tels:
                    tel.publish_status({"armed": True, "mode": "HOLD", "failsafe": None, "links": {}})
            k += 1
            time.sleep(self.dt)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)


def test_listen_in_use_fallback_one_subscriber_and_cli_see_both(closer: list) -> None:
    logs: list[str] = []
    v1 = Telemetry(TelemetrySettings(listen=(ANY_PORT,), key_prefix="attctl/1", state_hz=0.0),
                   log=logs.append).open()
    closer.append(v1)
    ep = bound(v1)  # vehicle 1 holds the port; vehicle 2 is told to listen there too
    v2 = Telemetry(TelemetrySettings(listen=(ep,), key_prefix="attctl/2", state_hz=0.0), log=logs.append).open()
    closer.append(v2)
    assert v1.active and v2.active
    assert v1.endpoints == {"listen": [ep], "connect": []}
    assert len(logs) == 1 and ep in logs[0] and "connecting to it" in logs[0]
    # it connects to vehicle 1 and listens on another OS-chosen port of the same address (as bound)
    assert ep in v2.endpoints["connect"] and bound(v2) != ep and len(v2.endpoints["listen"]) == 1

    procs = [cli("--connect", ep, "--json", "--count", "60", "--duration", "15"),
             cli("--connect", ep, "--count", "60", "--duration", "15"),
             cli("--connect", ep, "--key", "attctl/*/state", "--rate", "--duration", "4.5")]
    sink = Sink([ep])
    closer.append(sink)
    feeder = Feeder([v1, v2])
    closer.append(feeder)
    try:
        assert wait_until(lambda: sink.of("attctl/1/state") and sink.of("attctl/2/state"))
        results = [finish(p) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    (rc_j, out_j, err_j), (rc_r, out_r, err_r), (rc_t, out_t, err_t) = results
    assert (rc_j, rc_r, rc_t) == (0, 0, 0), (err_j, err_r, err_t)

    rows = [json.loads(line) for line in out_j.splitlines()]
    assert len(rows) == 60
    assert {r["key"] for r in rows if r["key"].endswith("/state")} == {"attctl/1/state", "attctl/2/state"}
    for r in rows:
        if r["key"].endswith("/state"):
            check_state(r["payload"])

    lines = out_r.splitlines()
    assert len(lines) == 60
    state_lines = [ln for ln in lines if "/state " in ln]
    assert {ln.split()[0] for ln in state_lines} == {"attctl/1/state", "attctl/2/state"}
    assert all(" t=" in ln and "law=nftbsc" in ln and "ARMED" in ln and "torque=[" in ln for ln in state_lines)
    status_lines = [ln for ln in lines if "/status " in ln]
    assert all("mode=HOLD" in ln and "failsafe=-" in ln for ln in status_lines)

    tables = [t for t in out_t.split("\n\n") if t.strip()]
    assert len(tables) >= 2
    last = {ln.split()[0]: ln.split() for ln in tables[-1].splitlines()[1:]}
    assert set(last) == {"attctl/1/state", "attctl/2/state"}  # the key filter kept status out
    for cols in last.values():
        assert float(cols[1]) > 0 and int(cols[-1]) > 0


def test_cli_client_waits_for_router_then_receives_and_queries(closer: list) -> None:
    # The client starts before anything answers at its endpoint: a port this test holds, refusing
    # connections until the publisher (listening on an OS-chosen port) is up, then relaying to it.
    late = LateTcpListener()
    closer.append(late)
    ep = late.endpoint
    proc = cli("--mode", "client", "--connect", ep, "--json", "--count", "5", "--duration", "30")
    try:
        first_err: list[str] = []
        reader = threading.Thread(target=lambda: first_err.append(proc.stderr.readline()), daemon=True)
        reader.start()
        reader.join(20.0)  # nothing listens yet: the client says so once and keeps retrying quietly
        assert first_err and "waiting for a zenoh router/peer" in first_err[0]
        time.sleep(1.2)
        assert proc.poll() is None
        tel = Telemetry(TelemetrySettings(listen=(ANY_PORT,), key_prefix="attctl/9", state_hz=0.0)).open()
        closer.append(tel)
        late.forward_to(int(bound(tel).rsplit(":", 1)[1]))  # something answers at ep now
        tel.set_config_provider(lambda: {"law": "cbsc"})
        feeder = Feeder([tel], hz=50.0)
        closer.append(feeder)
        rc, out, err = finish(proc, 35.0)
        assert rc == 0, err
        assert "waiting" not in err  # said once only
        assert late.relayed >= 1  # it came through the endpoint it was told, once something answered there
        assert len(out.splitlines()) == 5
        assert all(json.loads(ln)["key"].startswith("attctl/9/") for ln in out.splitlines())

        rc, out, err = finish(cli("--connect", ep, "--query", "attctl/9/config", "--duration", "10"))
        assert rc == 0, err
        assert [json.loads(ln) for ln in out.splitlines()] == [{"key": "attctl/9/config",
                                                                 "payload": {"law": "cbsc"}}]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_cli_listening_on_port_0_reports_the_bound_endpoint_on_its_ready_line(harness: Harness,
                                                                             closer: list) -> None:
    """`attctl telemetry --listen tcp/127.0.0.1:0`: the ready line (stderr, JSON) carries the endpoint it
    bound; a publisher connecting there reaches it."""
    sub = harness.telemetry("--listen", ANY_PORT, "--json", "--count", "5", "--duration", "30", name="sub")
    ep = zenoh_endpoint(sub)
    assert sub.ready == {"key": "attctl/**", "zenoh_listen": [ep], "zenoh_connect": []}
    tel = Telemetry(TelemetrySettings(listen=(), connect=(ep,), key_prefix="attctl/12", state_hz=0.0)).open()
    closer.append(tel)
    feeder = Feeder([tel], hz=50.0)
    closer.append(feeder)
    assert sub.wait(30) == 0, sub.text()
    rows = [json.loads(ln) for ln in sub.text().splitlines() if ln.startswith('{"key":')]
    assert len(rows) == 5 and all(r["key"].startswith("attctl/12/") for r in rows), sub.text()


def test_cli_usage_errors() -> None:
    assert tm.main(["--key", "attctl/**/", "--duration", "1"]) == 2
    assert tm.main(["--count", "0"]) == 2
    assert tm.main(["--duration", "-1"]) == 2
    assert tm.main(["--mode", "client", "--listen", "tcp/127.0.0.1:1"]) == 2
    with pytest.raises(SystemExit) as exc:
        tm.main(["--mode", "router"])
    assert exc.value.code == 2


def test_sitl_publishes_truth_on_zenoh(harness) -> None:
    """`truth.zenoh: true`: the SITL publishes its true state on sitl/<sysid>/truth (real zenoh, loopback).

    The test's own zenoh peer listens (on an OS-chosen port it reads back); the SITL and the daemon connect
    to it."""
    from testkit import open_zenoh_listener

    session, ep = open_zenoh_listener()
    got = []
    try:
        sub = session.declare_subscriber("sitl/4/truth")
        sitl = harness.sitl("sim.speed=1.0", "truth.zenoh=true", f"truth.zenoh_connect=[{ep}]", "sim.sysid=4")
        d = harness.daemon(sitl, None, "links.sysid=4", "mode=TRAJECTORY", "safety.auto_arm=true",
                           "telemetry.enabled=true", "telemetry.listen=[]", f"telemetry.connect=[{ep}]")
        # both also listen (an OS-chosen loopback port each) and report the port they bound
        assert len({ep, zenoh_endpoint(sitl), zenoh_endpoint(d)}) == 3
        end = time.monotonic() + 20
        while time.monotonic() < end and len(got) < 20:
            s = sub.try_recv()
            if s is None:
                time.sleep(0.01)
                continue
            got.append(json.loads(s.payload.to_bytes()))
        sub.undeclare()
        assert len(got) >= 20, d.text()[-1000:] + sitl.text()[-1000:]
    finally:
        session.close()
    assert {"t", "phi", "theta", "psi", "p", "q", "r", "w1", "u2"} <= set(got[0])
    ts = [g["t"] for g in got]
    assert all(b > a for a, b in zip(ts, ts[1:], strict=False))
    assert all(math.isfinite(g["phi"]) for g in got)
