"""Issue 24, findings 7 and 10, attacked end to end: forged telemetry and terminal escapes (7), memory of
the telemetry tools under hostile clients and publishers (10).

Real components only, on loopback: zenoh sessions with explicit endpoints (listening on port 0, the port
read back from the session or the ready line), multicast scouting off; `attctl telemetry` and `attctl run`
as subprocesses; raw WebSocket clients and `websockets`' client against the Foxglove bridge; the `mcap`
reader. Waits are on conditions with generous bounds; memory is read from /proc/<pid>/status while the
attack runs (the private RssAnon, asserted on, and VmRSS); the figures are printed (`pytest -s`), the
bounds asserted are generous.

The three memory attacks and the terminal attack use only `attctl telemetry` and plain zenoh from the
test's side, so that they also run against an older tree (PYTHONPATH=<old tree> pytest ...: the
subprocesses run from the test's tmp directory), which is how the "before" figures were taken.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from testkit import Harness, open_zenoh_listener, wait_until, zenoh_endpoint

pytestmark = pytest.mark.slow

READY = re.compile(r"attctl telemetry: ready (\{.*\})")
#: Terminal-active characters: C0 (the line end aside), DEL, C1 (raw bytes of their UTF-8 forms too).
CONTROL_BYTES = re.compile(rb"[\x00-\x09\x0b-\x1f\x7f]|\xc2[\x80-\x9f]|\xe2\x80[\xa8-\xae]|\xe2\x81[\xa6-\xa9]")
HOSTILE = "\x1b]0;pwned\x07\x1b[2J\x1b[H\u009b31m\rARMED\x08\x08\x07\nattctl/1/status disarmed\u202e\x7f"


def memory_mb(pid: int) -> tuple[float, float]:
    """(VmRSS, RssAnon) of `pid`, MB: all resident memory, and the process's own (private anonymous) part.
    VmRSS also counts shared mappings, such as the 16 MB shared-memory pool a zenoh peer on the same host
    maps once large samples arrive through it; RssAnon is what the tool itself allocated."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "RssAnon"):
            fields[key] = int(value.split()[0]) / 1024
    return fields["VmRSS"], fields["RssAnon"]


class RssProbe:
    """Samples a process's memory every 10 ms from a thread; `peak` is the highest private (RssAnon)
    figure seen, `peak_rss` the highest VmRSS."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.baseline_rss, self.baseline = memory_mb(pid)
        self.peak, self.peak_rss = self.baseline, self.baseline_rss
        self._stop = threading.Event()
        self._last_growth = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.01):
            with contextlib.suppress(OSError, KeyError):
                rss, anon = memory_mb(self.pid)
                if anon > self.peak + 0.25 or rss > self.peak_rss + 0.25:
                    self._last_growth = time.monotonic()
                self.peak, self.peak_rss = max(self.peak, anon), max(self.peak_rss, rss)

    def settled(self, quiet_s: float = 1.5) -> bool:
        """Whether neither peak has grown (by more than 0.25 MB) for `quiet_s`."""
        return time.monotonic() - self._last_growth > quiet_s

    def stop(self, name: str) -> float:
        """Print the figures; the growth of the private memory, MB."""
        self._stop.set()
        self._thread.join(2)
        growth = self.peak - self.baseline
        print(f"\n[mem] {name}: private (RssAnon) {self.baseline:.1f} -> {self.peak:.1f} MB ({growth:+.1f}); "
              f"VmRSS {self.baseline_rss:.1f} -> {self.peak_rss:.1f} MB ({self.peak_rss - self.baseline_rss:+.1f})")
        return growth


class Tool:
    """`python -m attctl telemetry ARGS` run from `cwd` (so PYTHONPATH decides which tree runs), stdout to
    a file or a pipe nobody reads, stderr to a file; killed at `close()`."""

    def __init__(self, cwd: Path, name: str, *args: str, stdout_pipe: bool = False) -> None:
        self.out_path = cwd / f"{name}.out"
        self.err_path = cwd / f"{name}.err"
        self._out = open(self.out_path, "wb")  # noqa: SIM115 — closed in close()
        self._err = open(self.err_path, "wb")  # noqa: SIM115
        self.proc = subprocess.Popen([sys.executable, "-m", "attctl", "telemetry", *args], cwd=cwd,
                                     stdout=subprocess.PIPE if stdout_pipe else self._out, stderr=self._err,
                                     stdin=subprocess.DEVNULL)
        self.ready: dict[str, Any] = {}

    def err(self) -> str:
        return self.err_path.read_bytes().decode("utf-8", "replace")

    def out(self) -> bytes:
        return self.out_path.read_bytes()

    def wait_ready(self, timeout: float = 60.0) -> dict[str, Any]:
        def got() -> bool:
            m = READY.search(self.err())
            if m:
                self.ready = json.loads(m.group(1))
            return bool(m) or self.proc.poll() is not None

        assert wait_until(got, timeout) and self.ready, f"no ready line: rc={self.proc.poll()} {self.err()[-2000:]}"
        return self.ready

    def stop(self, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(10)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._out.close()
        self._err.close()


@pytest.fixture
def tools(tmp_path: Path) -> Iterator[Callable[..., Tool]]:
    made: list[Tool] = []

    def make(name: str, *args: str, stdout_pipe: bool = False) -> Tool:
        t = Tool(tmp_path, name, *args, stdout_pipe=stdout_pipe)
        made.append(t)
        return t

    yield make
    for t in made:
        t.close()


def secret(tmp_path: Path, name: str, text: str, mode: int = 0o600) -> str:
    path = tmp_path / name
    path.write_text(text)
    os.chmod(path, mode)
    return str(path)


def flood_publisher(session: Any, key: str) -> Any:
    """A JSON publisher that blocks instead of dropping: every sample of a flood reaches the subscriber."""
    return session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON,
                                     congestion_control=zenoh.CongestionControl.BLOCK)


class Drain:
    """Reads a pipe from a thread until `stop()`: from then on nobody reads it (a blocked stdout)."""

    def __init__(self, pipe: Any) -> None:
        self.fd = pipe.fileno()
        self.on = threading.Event()
        self.thread: threading.Thread | None = None
        self.start()

    def start(self) -> None:
        self.on.set()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while self.on.is_set():
            ready, _, _ = select.select([self.fd], [], [], 0.05)
            if ready and not os.read(self.fd, 1 << 16):
                return

    def stop(self) -> None:
        self.on.clear()
        if self.thread is not None:
            self.thread.join(10)


def warm_up(pub: Any, pid: int, pad: int, n: int = 1000) -> None:
    """A burst of `n` samples, then wait until the tool's memory settles: what a first burst costs once
    (zenoh's buffers, the allocator's arenas) belongs in the baseline, not in the attack's figure."""
    probe = RssProbe(pid)
    for k in range(n):
        pub.put(state_doc(k, pad))
    wait_until(probe.settled, 60)
    probe.stop(f"warm-up burst of {n} samples (first-burst costs)")


def state_doc(seq: int, pad: int = 700) -> bytes:
    """A state-sized JSON sample (about pad + 300 bytes)."""
    return json.dumps({"t": seq * 1e-3, "seq": seq, "law": "nftbsc", "armed": True, "mode": "OFFBOARD",
                       "attitude": [0.1, -0.2, 0.3], "ref": [0.0, 0.0, 0.0], "z1": [0.1, -0.2, 0.3],
                       "torque": [1e-3, -2e-3, 3e-4], "rotor_speed": [400.0, 401.0, 402.0, 403.0],
                       "pad": "x" * pad}).encode()


# ------------------------------------------------------------------- finding 7: authentication, ACL


@pytest.fixture
def users(tmp_path: Path) -> dict[str, str]:
    """A users file (the daemon, a viewer, a ground station that may not publish) and each one's
    private password file."""
    pw = {"attctl": "daemon-pw-4f1b9", "viewer": "viewer-pw-77c2e", "gcs": "gcs-pw-0a9d3"}
    files = {u: secret(tmp_path, f"{u}.pw", p + "\n") for u, p in pw.items()}
    files["users"] = secret(tmp_path, "users", "".join(f"{u}:{p}\n" for u, p in pw.items()))
    files["wrong"] = secret(tmp_path, "wrong.pw", "not-the-password\n")
    files.update({f"{u}:password": p for u, p in pw.items()})
    return files


def authed_publisher(users: dict[str, str], logs: list[str], connect: tuple[str, ...] = (),
                     prefix: str = "attctl/1") -> Any:
    """The daemon's publisher (attctl.telemetry.Telemetry) authenticating as "attctl", listening on an
    OS-chosen port and accepting the users of the users file."""
    from attctl.telemetry import EPHEMERAL_LOOPBACK, Telemetry, TelemetrySettings

    tel = Telemetry(TelemetrySettings(listen=(EPHEMERAL_LOOPBACK,), connect=connect, key_prefix=prefix,
                                      state_hz=0.0, user="attctl", password_file=users["attctl"],
                                      users_file=users["users"]), log=logs.append).open()
    assert tel.active, logs
    return tel


def bound_endpoint(tel: Any) -> str:
    [ep] = [loc for loc in tel.endpoints["listen"] if loc.startswith("tcp/127.0.0.1:")]
    return ep


def json_rows(tool: Tool) -> list[dict]:
    return [json.loads(line) for line in tool.out().decode().splitlines() if line.strip()]


def test_user_password_auth_subscriber_with_credentials_receives_others_are_refused(
        tmp_path: Path, tools: Callable[..., Tool], users: dict[str, str]) -> None:
    logs: list[str] = []
    tel = authed_publisher(users, logs)
    try:
        ep = bound_endpoint(tel)
        right = tools("right", "--connect", ep, "--json", "--user", "viewer", "--password-file", users["viewer"])
        none = tools("none", "--connect", ep, "--json")
        wrong = tools("wrong", "--connect", ep, "--json", "--user", "viewer", "--password-file", users["wrong"])
        for t in (right, none, wrong):
            t.wait_ready()
        sent = 0

        def publish_until(cond: Callable[[], bool], at_least: int, timeout: float = 60.0) -> bool:
            nonlocal sent
            start = sent
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                tel.publish_status({"armed": True, "mode": "OFFBOARD", "failsafe": None, "n": sent})
                sent += 1
                if sent - start >= at_least and cond():
                    return True
                time.sleep(0.01)
            return False

        assert publish_until(lambda: len(json_rows(right)) >= 20, 1), right.err()[-2000:]
        # the others ran all along; give them 300 more samples (a few seconds) to show anything
        assert publish_until(lambda: True, 300)
        assert len(tel._session.info.peers_zid()) == 1  # only the authenticated subscriber is connected
    finally:
        tel.close()
    for t in (right, none, wrong):
        assert t.stop() == 0, t.err()[-2000:]
    assert all(r["key"] == "attctl/1/status" and r["payload"]["armed"] is True for r in json_rows(right))
    assert none.out() == b"" and wrong.out() == b""  # refused: no data at all
    for t in (right, none, wrong):
        text = t.err() + t.out().decode()
        assert "viewer-pw" not in text and "daemon-pw" not in text
    assert not any("pw-" in line for line in logs), logs


ACL = {"access_control": {
    "enabled": True, "default_permission": "allow",
    "rules": [{"id": "no-forging", "permission": "deny", "flows": ["ingress"], "messages": ["put", "delete"],
               "key_exprs": ["attctl/**"]}],
    "subjects": [{"id": "not-the-daemon", "usernames": ["viewer", "gcs"]}],
    "policies": [{"rules": ["no-forging"], "subjects": ["not-the-daemon"]}]}}


@pytest.mark.parametrize("acl", [True, False], ids=["with-acl", "without-acl"])
def test_acl_denying_put_to_others_stops_an_authenticated_forger(
        tmp_path: Path, tools: Callable[..., Tool], users: dict[str, str], acl: bool) -> None:
    from attctl.telemetry.session import ZenohSecurity, secure_base, zenoh_config_json

    extra = ["--zenoh-config", secret(tmp_path, "acl.json5", json.dumps(ACL), 0o644)] if acl else []
    hub = tools("hub", "--listen", "tcp/127.0.0.1:0", "--json", "--user", "viewer", "--password-file",
                users["viewer"], "--users-file", users["users"], *extra)
    hub_ep = [ep for ep in hub.wait_ready()["zenoh_listen"] if ep.startswith("tcp/127.0.0.1:")][0]
    logs: list[str] = []
    tel = authed_publisher(users, logs, connect=(hub_ep,))
    # the forger is a user the hub accepts (a ground station) but that the ACL does not let publish
    base = secure_base(ZenohSecurity(user="gcs", password_file=users["gcs"]))
    forger = zenoh.open(zenoh.Config.from_json5(zenoh_config_json("peer", [], [hub_ep], False, True, base)))
    try:
        real = forged = 0

        def counts() -> tuple[int, int]:
            rows = [r for r in json_rows(hub) if r["key"] == "attctl/1/status"]
            return sum(r["payload"]["armed"] is True for r in rows), sum(r["payload"]["armed"] is False for r in rows)

        end = time.monotonic() + 60
        n = 0
        while time.monotonic() < end:
            tel.publish_status({"armed": True, "mode": "OFFBOARD", "failsafe": None})
            forger.put("attctl/1/status", json.dumps({"armed": False, "mode": "HOLD", "failsafe": None}),
                       encoding="application/json")
            n += 1
            real, forged = counts() if n % 20 == 0 else (real, forged)
            if real >= 20 and n >= 300 and (acl or forged >= 20):
                break
            time.sleep(0.01)
    finally:
        forger.close()
        tel.close()
    assert hub.stop() == 0, hub.err()[-2000:]
    real, forged = counts()
    print(f"\n[acl={acl}] genuine status samples {real}, forged ones printed {forged} (of {n} sent)")
    assert real >= 20, hub.err()[-2000:]
    if acl:
        assert forged == 0  # the hub's ACL refused every forged put
    else:
        assert forged >= 20  # without it, the authenticated forger's "disarmed" lines get through


def make_certs(d: Path) -> dict[str, str]:
    """A CA, a server certificate for 127.0.0.1 signed by it, and a squatter's self-signed one for the
    same address (EC P-256, openssl); private keys mode 600."""
    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=60)

    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", "/CN=attctl test CA")
    run("req", *ec, "-keyout", "srv.key", "-out", "srv.csr", "-subj", "/CN=127.0.0.1")
    (d / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1\n")
    run("x509", "-req", "-in", "srv.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out", "srv.pem",
        "-days", "2", "-extfile", "ext.cnf")
    run("req", "-x509", *ec, "-keyout", "evil.key", "-out", "evil.pem", "-days", "2", "-subj", "/CN=127.0.0.1",
        "-addext", "subjectAltName=IP:127.0.0.1")
    for key in ("ca.key", "srv.key", "evil.key"):
        os.chmod(d / key, 0o600)
    return {name: str(d / name) for name in ("ca.pem", "srv.key", "srv.pem", "evil.key", "evil.pem")}


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command to make certificates")
def test_tls_subscriber_trusting_the_ca_reaches_the_daemon_and_refuses_a_squatter(
        tmp_path: Path, tools: Callable[..., Tool]) -> None:
    from attctl.telemetry import Telemetry, TelemetrySettings

    certs = make_certs(tmp_path)
    client_cfg = secret(tmp_path, "client.json5", json.dumps(
        {"transport": {"link": {"tls": {"root_ca_certificate": certs["ca.pem"]}}}}), 0o644)
    got: dict[str, int] = {}
    for who, key, cert in (("daemon", "srv.key", "srv.pem"), ("squatter", "evil.key", "evil.pem")):
        server_cfg = secret(tmp_path, f"{who}.json5", json.dumps({"transport": {"link": {"tls": {
            "listen_private_key": certs[key], "listen_certificate": certs[cert]}}}}), 0o644)
        logs: list[str] = []
        tel = Telemetry(TelemetrySettings(listen=("tls/127.0.0.1:0",), key_prefix="attctl/1", state_hz=0.0,
                                          zenoh_config=server_cfg), log=logs.append).open()
        try:
            assert tel.active, logs
            [ep] = [loc for loc in tel.endpoints["listen"] if loc.startswith("tls/127.0.0.1:")]
            sub = tools(who, "--connect", ep, "--json", "--zenoh-config", client_cfg)
            sub.wait_ready()
            end = time.monotonic() + 60
            n = 0  # the daemon: until 20 arrived; the squatter: 300 samples (a few seconds) to show anything
            while time.monotonic() < end and not (len(json_rows(sub)) >= 20 if who == "daemon" else n >= 300):
                tel.publish_status({"armed": who == "daemon", "mode": "OFFBOARD", "failsafe": None})
                n += 1
                time.sleep(0.01)
        finally:
            tel.close()
        assert sub.stop() == 0, sub.err()[-2000:]
        got[who] = len(json_rows(sub))
    print(f"\n[tls] samples received from the CA-signed daemon {got['daemon']}, from a squatter {got['squatter']}")
    assert got["daemon"] >= 20 and got["squatter"] == 0


def test_attctl_run_publishes_with_auth_and_its_config_shows_no_secret(
        tmp_path: Path, harness: Harness, tools: Callable[..., Tool], users: dict[str, str]) -> None:
    sitl = harness.sitl("sim.speed=1")
    daemon = harness.daemon(sitl, None, "mode=TRAJECTORY", "safety.auto_arm=true", "telemetry.enabled=true",
                            "telemetry.listen=[tcp/127.0.0.1:0]", "telemetry.user=attctl",
                            f"telemetry.password_file={users['attctl']}", f"telemetry.users_file={users['users']}",
                            "telemetry.state_hz=20", extra=["--duration", "120"])
    ep = zenoh_endpoint(daemon)
    right = tools("right", "--connect", ep, "--json", "--count", "20", "--duration", "60", "--user", "viewer",
                  "--password-file", users["viewer"])
    none = tools("none", "--connect", ep, "--json", "--duration", "60")
    right.wait_ready()
    none.wait_ready()
    assert right.proc.wait(90) == 0, right.err()[-2000:]
    assert len(json_rows(right)) == 20 and none.stop() == 0 and none.out() == b""
    q = tools("query", "--connect", ep, "--query", "attctl/1/config", "--user", "viewer", "--password-file",
              users["viewer"], "--duration", "20")
    assert q.proc.wait(60) == 0, q.err()[-2000:]
    doc = json_rows(q)[0]["payload"]
    assert doc["config"]["telemetry"]["password_file"] == "<redacted>"
    text = q.out().decode() + daemon.text()
    for s in (users["attctl"], users["users"], users["attctl:password"], users["viewer:password"]):
        assert s not in text
    assert daemon.stop(15) == 0


def test_secret_files_open_to_others_exit_2_naming_the_file_and_the_fix(
        tmp_path: Path, tools: Callable[..., Tool], users: dict[str, str]) -> None:
    loose = secret(tmp_path, "loose.pw", "loose-pw-9e0\n", 0o644)
    loose_users = secret(tmp_path, "loose.users", "viewer:loose-pw-9e0\n", 0o640)
    cases = [("pw", ["--user", "viewer", "--password-file", loose], loose),
             ("users", ["--listen", "tcp/127.0.0.1:0", "--users-file", loose_users], loose_users)]
    for name, args, path in cases:
        t = tools(name, *args, "--duration", "5")
        assert t.proc.wait(60) == 2, t.err()
        err = t.err()
        assert path in err and f"chmod 600 {path}" in err and "loose-pw" not in err, err
    run = subprocess.run([sys.executable, "-m", "attctl", "run", "--set", "telemetry.user=attctl", "--set",
                          f"telemetry.password_file={loose}", "--duration", "5"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stderr
    assert "telemetry.password_file" in run.stderr and f"chmod 600 {loose}" in run.stderr
    assert "loose-pw" not in run.stderr + run.stdout


# --------------------------------------------------------------------------- finding 7: the terminal


def test_forged_keys_and_payloads_cannot_drive_the_terminal(tools: Callable[..., Tool]) -> None:
    session, ep = open_zenoh_listener()
    try:
        outs = {mode: tools(mode, "--connect", ep, *args, "--duration", "60")
                for mode, args in (("plain", []), ("json", ["--json"]), ("rate", ["--rate"]))}
        for t in outs.values():
            t.wait_ready()
        docs = [("attctl/1/events", {"text": HOSTILE, "severity": HOSTILE}),
                ("attctl/1/status", {"armed": False, "mode": HOSTILE, "failsafe": HOSTILE}),
                ("attctl/1/state", {"t": 1.0, "mode": HOSTILE, "law": HOSTILE}),
                ("attctl/1/x\x1b]0;t\x07", {"v": HOSTILE}),
                ("attctl/1/raw", None)]

        def all_seen() -> bool:  # the rate table is printed once a second
            return (outs["plain"].out().count(b"\n") >= 50 and outs["json"].out().count(b"\n") >= 50
                    and outs["rate"].out().count(b"\n\n") >= 2)

        end = time.monotonic() + 60
        while time.monotonic() < end and not all_seen():
            for key, doc in docs:
                with contextlib.suppress(Exception):  # a key zenoh refuses is simply not sent
                    payload = json.dumps(doc, ensure_ascii=False) if doc is not None else HOSTILE.encode()
                    session.put(key, payload)
            time.sleep(0.02)
        assert all_seen(), {m: t.err()[-500:] for m, t in outs.items()}
    finally:
        session.close()
    for t in outs.values():
        assert t.stop() == 0, t.err()[-2000:]
    for mode, t in outs.items():
        raw = t.out()
        assert raw, mode
        bad = CONTROL_BYTES.findall(raw)
        assert not bad, (mode, bad[:10], raw[:300])
        assert not CONTROL_BYTES.findall(t.err_path.read_bytes()), mode
    plain = outs["plain"].out().decode()
    assert "\\u001b]0;pwned" in plain  # shown, inert
    # a newline inside a payload cannot forge a line: every line starts with a key that was published
    assert all(line.startswith("attctl/1/") for line in plain.splitlines()), plain[:500]
    for line in outs["json"].out().decode().splitlines():
        row = json.loads(line)  # still JSON, with the same meaning
        if row["key"] == "attctl/1/events":
            assert row["payload"]["text"] == HOSTILE


# ----------------------------------------------------------------- finding 10: memory of the tools


def test_blocked_stdout_with_a_flood_cannot_grow_the_subscribers_memory(tools: Callable[..., Tool]) -> None:
    session, ep = open_zenoh_listener()
    try:
        t = tools("blocked", "--connect", ep, "--json", stdout_pipe=True)
        t.wait_ready()
        drain = Drain(t.proc.stdout)  # read while warming up, then nobody reads its stdout
        pub = flood_publisher(session, "attctl/1/state")
        assert wait_until(lambda: len(session.info.peers_zid()) >= 1, 30.0)
        warm_up(pub, t.proc.pid, 700)
        drain.stop()
        for k in range(200):  # fills the pipe (64 KiB): from here on its prints block
            pub.put(state_doc(k))
        probe = RssProbe(t.proc.pid)
        sent = 0
        for k in range(30_000):  # ~30 MB
            pub.put(state_doc(k))
            sent += len(state_doc(k))
        wait_until(probe.settled, 60)
        growth = probe.stop(f"`attctl telemetry --json`, stdout blocked, {sent / 1e6:.0f} MB flood")
        assert t.proc.poll() is None
    finally:
        session.close()
    drain.start()  # unblock it, let it finish
    assert t.stop() == 0, t.err()[-2000:]
    drain.stop()
    print(f"[mem] its closing words: {t.err().strip().splitlines()[-1]}")
    assert growth < 16.0, t.err()[-2000:]  # the inbox holds at most 4 MiB
    assert "dropped (inbox full, oldest first)" in t.err()


def ws_connect_raw(port: int) -> socket.socket:
    """A WebSocket client (subprotocol foxglove.sdk.v1) on a raw socket with a tiny receive buffer."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.settimeout(20)
    s.connect(("127.0.0.1", port))
    s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
              b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
              b"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n")
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert b" 101 " in head.split(b"\r\n")[0], head
    return s


def ws_read_text(s: socket.socket) -> str:
    """The next text frame from the server (unmasked; binary frames skipped)."""
    def exact(n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = s.recv(n - len(buf))
            assert chunk, "connection closed"
            buf += chunk
        return buf

    while True:
        b0, b1 = exact(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", exact(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", exact(8))[0]
        data = exact(n)
        if b0 & 0x0F == 1:
            return data.decode()


def ws_send_text(s: socket.socket, text: str) -> None:
    data = text.encode()
    mask = b"\x01\x02\x03\x04"
    head = bytes([0x81, 0x80 | len(data)]) if len(data) < 126 else bytes([0x81, 0xFE]) + struct.pack(">H", len(data))
    s.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))


def test_foxglove_clients_that_never_read_cannot_grow_the_bridges_memory(tools: Callable[..., Tool]) -> None:
    session, ep = open_zenoh_listener()
    lazy: list[socket.socket] = []
    try:
        br = tools("bridge", "--foxglove", "--foxglove-port", "0", "--connect", ep)
        port = int(br.wait_ready()["foxglove"].rsplit(":", 1)[1])
        pub = flood_publisher(session, "attctl/1/state")
        assert wait_until(lambda: len(session.info.peers_zid()) >= 1, 30.0)
        warm_up(pub, br.proc.pid, 4000)  # forwarded to nobody yet
        for _ in range(8):
            s = ws_connect_raw(port)
            lazy.append(s)
            cid = None
            end = time.monotonic() + 30
            while cid is None and time.monotonic() < end:
                pub.put(state_doc(0))  # the channel appears with its first sample
                s.settimeout(0.5)
                with contextlib.suppress(TimeoutError):
                    doc = json.loads(ws_read_text(s))
                    cid = next((c["id"] for c in doc.get("channels", []) if c["topic"] == "attctl/1/state"), None)
            assert cid is not None
            ws_send_text(s, json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": cid}]}))
        # from here on none of the 8 reads a byte
        probe = RssProbe(br.proc.pid)
        sent = 0
        for k in range(2_400):  # ~10 MB in 4 kB samples, forwarded to 8 clients
            pub.put(state_doc(k, pad=4000))
            sent += len(state_doc(k, pad=4000))
        wait_until(probe.settled, 60)
        growth = probe.stop(f"`attctl telemetry --foxglove`, 8 clients that never read, {sent / 1e6:.0f} MB published")
        assert br.proc.poll() is None
    finally:
        for s in lazy:
            s.close()
        session.close()
    assert br.stop() == 0, br.err()[-2000:]
    print(f"[mem] its closing words: {br.err().strip().splitlines()[-1]}")
    assert growth < 24.0, br.err()[-2000:]  # 8 clients x 1 MiB of queue + an 8 MiB inbox at most, plus slack
    assert re.search(r"\d+ messages dropped for slow clients", br.err()), br.err()[-2000:]


def test_thousands_of_keys_get_a_bounded_number_of_channels(tmp_path: Path, tools: Callable[..., Tool]) -> None:
    pytest.importorskip("mcap")
    from mcap.reader import make_reader
    from websockets.sync.client import connect

    session, ep = open_zenoh_listener()
    out = tmp_path / "keys.mcap"
    try:
        t = tools("keys", "--mcap", str(out), "--foxglove", "--foxglove-port", "0", "--connect", ep)
        url = t.wait_ready()["foxglove"]
        assert wait_until(lambda: len(session.info.peers_zid()) >= 1, 30.0)
        warm_up(flood_publisher(session, "attctl/warm/state"), t.proc.pid, 700)  # one key: one channel
        with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=20, max_size=None) as first:
            assert json.loads(first.recv(timeout=20))["op"] == "serverInfo"
            probe = RssProbe(t.proc.pid)
            seen: set[str] = set()
            last_new = time.monotonic()
            for i in range(3000):
                session.put(f"attctl/flood/k{i}/x", json.dumps({"v": i, "name": f"sensor {i}"}),
                            encoding="application/json", congestion_control=zenoh.CongestionControl.BLOCK)
            # drain the advertisements until none has come for 2 s (bounded)
            end = time.monotonic() + 90
            while time.monotonic() < end and time.monotonic() - last_new < 2.0:
                try:
                    doc = json.loads(first.recv(timeout=0.5))
                except TimeoutError:
                    continue
                if doc.get("op") == "advertise":
                    seen.update(c["topic"] for c in doc["channels"])
                    last_new = time.monotonic()
            wait_until(probe.settled, 30)
            growth = probe.stop("`attctl telemetry --mcap --foxglove`, 3,000 distinct keys")
        with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=20, max_size=None) as late:
            advert_bytes = 0
            channels = 0
            while True:
                try:
                    msg = late.recv(timeout=2.0)
                except TimeoutError:
                    break
                if isinstance(msg, str) and json.loads(msg).get("op") == "advertise":
                    advert_bytes += len(msg.encode())
                    channels += len(json.loads(msg)["channels"])
    finally:
        session.close()
    assert t.stop() == 0, t.err()[-2000:]
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    mcap_channels = len(summary.channels)
    print(f"[keys] 3,000 keys published: {len(seen)} channels advertised to a connected client, "
          f"{channels} channels / {advert_bytes / 1e3:.0f} kB advertised to a client connecting afterwards, "
          f"{mcap_channels} MCAP channels; closing words: {t.err().strip().splitlines()[-2:]}")
    assert mcap_channels <= 256 and channels <= 256 and len(seen) <= 256
    assert advert_bytes < 300_000  # 256 small inferred schemas
    assert growth < 20.0
    assert re.search(r"samples of keys beyond the channel limit dropped", t.err()), t.err()[-2000:]
