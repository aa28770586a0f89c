"""The SITL's set-up (issue 24): the default initial state at rest and its presets, `sim.client`, the signing key
file, and the server's choice of client fed datagrams directly (a real UDP socket on 127.0.0.1, no loop)."""

from __future__ import annotations

import io
import math
import os
import time
from pathlib import Path

import pytest

from attctl.config.sections import SafetyConfig
from attctl.mavlink.codec import MAV, FastEncoder, MavCodec
from attctl.mavlink.signing import SigningState
from sitl.admission import load_signing_key
from sitl.config import ConfigError, SitlConfig, load_sitl_config, parse_client
from sitl.plant import PAPER_X0
from sitl.server import SitlServer
from sitl.vehicle import Vehicle

MAX_RATE = SafetyConfig().max_rate  # rad/s: what the daemon accepts from the vehicle


# ------------------------------------------------------------------------------------------- initial state


def test_the_default_initial_state_is_at_rest_and_the_paper_preset_is_x0() -> None:
    ini = SitlConfig().initial
    assert ini.preset == "rest" and ini.angles0 == (0.0, 0.0, 0.0) and ini.rates0 == (0.0, 0.0, 0.0)
    paper = load_sitl_config(None, ["initial.preset=paper"]).initial
    assert (*paper.angles0, *paper.rates0) == tuple(float(v) for v in PAPER_X0)
    for model in ("paper", "rigid_body"):
        v = Vehicle(load_sitl_config(None, [f"plant.model={model}"]))
        assert v.observe()[:6] == (0.0,) * 6


def test_explicit_values_replace_the_presets_own() -> None:
    ini = load_sitl_config(None, ["initial.preset=paper", "initial.rates=[0,0,1]"]).initial
    assert ini.angles0 == tuple(float(v) for v in PAPER_X0[:3]) and ini.rates0 == (0.0, 0.0, 1.0)
    ini = load_sitl_config(None, ["initial.attitude=[0.1,0,0]"]).initial
    assert ini.angles0 == (0.1, 0.0, 0.0) and ini.rates0 == (0.0, 0.0, 0.0)
    for sets, key in ((["initial.preset=upside_down"], "initial.preset"), (["initial.rates=[1,2]"], "initial.rates"),
                      (["initial.attitude=[11,0,0]"], "initial.attitude")):
        with pytest.raises(ConfigError, match=key):
            load_sitl_config(None, sets)


def _worst_rate_disarmed(cfg: SitlConfig, seconds: float) -> tuple[float, float]:
    """Step a disarmed vehicle: (max |body rate| reported, max |angle| reported) over `seconds` of sim time."""
    v = Vehicle(cfg)
    v.set_command((0.0,) * 4, False)
    worst_rate = worst_angle = 0.0
    for _ in range(int(round(seconds / cfg.sim.dt))):
        v.step(False)
        o = v.observe()
        worst_angle = max(worst_angle, abs(o[0]), abs(o[1]), abs(o[2]))
        worst_rate = max(worst_rate, abs(o[3]), abs(o[4]), abs(o[5]))
    return worst_rate, worst_angle


@pytest.mark.parametrize("model", ["paper", "rigid_body"])
def test_a_disarmed_default_vehicle_stays_at_rest(model: str) -> None:
    # Issue 24, finding 12: from the paper's x(0) the disarmed default plant tumbled until its rates left
    # the range the daemon accepts (~16-19 s). At rest nothing moves, however long it is left.
    rate, angle = _worst_rate_disarmed(load_sitl_config(None, [f"plant.model={model}"]), 25.0)
    assert rate == 0.0 and angle == 0.0


def test_the_paper_preset_disarmed_still_tumbles_out_of_range() -> None:
    # What the paper's x(0) does when nobody flies it (why it is no longer the default): kept for `attctl demo`,
    # which flies from it at once.
    rate, _ = _worst_rate_disarmed(load_sitl_config(None, ["initial.preset=paper"]), 25.0)
    assert not rate <= MAX_RATE  # NaN counts as out of range too


# ------------------------------------------------------------------------------------------------ sim.client


def test_sim_client_is_a_loopback_host_and_port() -> None:
    assert parse_client("127.0.0.1:5000") == ("127.0.0.1", 5000)
    assert parse_client("localhost:5000") == ("127.0.0.1", 5000)
    assert parse_client("[::1]:5000") == ("::1", 5000)
    assert load_sitl_config(None, ["sim.client=127.0.0.1:14560"]).sim.client == "127.0.0.1:14560"
    for bad in ("10.0.0.1:5000", "127.0.0.1", "127.0.0.1:0", "127.0.0.1:70000", "127.0.0.1:x"):
        with pytest.raises(ConfigError, match="sim.client"):
            load_sitl_config(None, [f"sim.client={bad}"])
    with pytest.raises(ConfigError, match="sim.client_timeout"):
        load_sitl_config(None, ["sim.client_timeout=0"])


# ------------------------------------------------------------------------------------------------ key file


def _key_file(tmp_path: Path, mode: int, text: str = "correct horse battery staple") -> Path:
    path = tmp_path / "sim.key"
    path.write_text(text)
    os.chmod(path, mode)
    return path


def test_a_private_key_file_is_read_and_signing_off_without_one(tmp_path: Path) -> None:
    assert load_signing_key(SitlConfig()) is None
    key = load_signing_key(load_sitl_config(None, [f"signing.key_file={_key_file(tmp_path, 0o600)}"]))
    assert key is not None and len(key) == 32


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o620])
def test_a_key_file_others_may_read_or_write_is_refused(tmp_path: Path, mode: int) -> None:
    cfg = load_sitl_config(None, [f"signing.key_file={_key_file(tmp_path, mode)}"])
    with pytest.raises(ConfigError, match=r"signing\.key_file: .*chmod 600"):
        load_signing_key(cfg)


def test_a_missing_or_empty_key_file_is_refused_naming_the_key(tmp_path: Path) -> None:
    for cfg in (load_sitl_config(None, [f"signing.key_file={tmp_path / 'none.key'}"]),
                load_sitl_config(None, [f"signing.key_file={_key_file(tmp_path, 0o600, '')}"]),
                load_sitl_config(None, [f"signing.key_file={tmp_path}"])):
        with pytest.raises(ConfigError, match="signing.key_file"):
            load_signing_key(cfg)


# ----------------------------------------------------------------------------- the server's choice of client


def _server(*sets: str) -> SitlServer:
    return SitlServer(load_sitl_config(None, ["sim.port=0", "sim.heartbeat_hz=0", *sets]), log=io.StringIO())


def _controls(t_us: int, value: float) -> bytes:
    return FastEncoder(255, 190).packer("hil_actuator_controls")(t_us, 1, *([value] * 4), *([0.0] * 12), 128)


A, B = ("127.0.0.1", 40001), ("127.0.0.1", 40002)


def test_the_first_valid_sender_is_served_and_a_stranger_is_ignored_unread() -> None:
    srv = _server()
    try:
        assert srv._receive(b"\xfd garbage", B) == []  # not valid: nobody becomes the client
        assert srv.client is None and srv.counters.malformed == 1
        assert srv._receive(_controls(0, 0.5), A) == [(0, (0.5,) * 4 + (0.0,) * 12, 128)]  # all 16 controls
        assert srv.client == A and srv.counters.clients == 1
        assert srv._receive(_controls(0, 1.0), B) == []  # while A is alive, B is counted and dropped
        assert srv._receive(MavCodec(255, 190).encode("heartbeat", MAV.MAV_TYPE_GCS, 0, 0, 0, 0), B) == []
        assert srv.client == A and srv.counters.foreign == 2 and srv.counters.actuator_in == 1
        assert srv._actuators(_controls(0, 0.25), A) == [(0, (0.25,) * 4 + (0.0,) * 12, 128)]  # the client's fast path
        srv.client_seen -= srv.client_timeout + 0.01  # A has been silent for longer than sim.client_timeout
        assert srv._receive(_controls(0, 1.0), B) == [(0, (1.0,) * 4 + (0.0,) * 12, 128)]
        assert srv.client == B and srv.counters.clients == 2
        assert isinstance(srv.log, io.StringIO) and "silent for 3 s: replaced" in srv.log.getvalue()
    finally:
        srv.link.close()
        srv.truth.close()


def test_a_configured_client_is_the_only_one_served_even_when_silent() -> None:
    srv = _server(f"sim.client={A[0]}:{A[1]}")
    try:
        assert srv._receive(_controls(0, 1.0), B) == [] and srv.client is None and srv.counters.foreign == 1
        assert srv._receive(_controls(0, 0.5), A) != [] and srv.client == A
        srv.client_seen = -math.inf
        assert srv._receive(_controls(0, 1.0), B) == [] and srv.client == A and srv.counters.foreign == 2
    finally:
        srv.link.close()
        srv.truth.close()


def test_with_signing_only_signed_senders_count(tmp_path: Path) -> None:
    key_file = _key_file(tmp_path, 0o600)
    srv = _server(f"signing.key_file={key_file}")
    assert srv.signing is not None
    key = srv.signing.key
    try:
        assert srv._receive(_controls(0, 1.0), A) == [] and srv.client is None  # unsigned, even as the first
        wrong = MavCodec(255, 190, signing_key=bytes(32), link_id=1)
        assert srv._receive(wrong.encode("hil_actuator_controls", 0, [1.0] * 16, 128, 1), A) == []
        assert srv.client is None and srv.counters.unsigned_refused == 1 and srv.counters.bad_signature == 1
        # a recording replayed into a SITL started since: validly signed, but before the SITL started
        recorded = MavCodec(255, 190, link_id=7, signing=SigningState(key, clock=lambda: time.time() - 30.0))
        assert srv._receive(recorded.encode("heartbeat", MAV.MAV_TYPE_GCS, 0, 0, 0, 0), B) == []
        assert srv.client is None and srv.counters.bad_signature == 2
        good = MavCodec(255, 190, signing_key=key, link_id=1)
        pkt = good.encode("hil_actuator_controls", 0, [0.5] * 16, 128, 1)
        assert srv._receive(pkt, A) == [(0, [0.5] * 16, 128)] and srv.client == A
        assert srv._receive(pkt, A) == [] and srv.counters.bad_signature == 3  # the same packet again: a replay
        assert srv._actuators(_controls(0, 1.0), A) == []  # no unsigned fast path for the client either
        assert srv.counters.unsigned_refused == 2
        # what we send is signed, a resend signed anew
        rx = MavCodec(255, 190, signing_key=key, link_id=1)
        first, again = srv._state, srv._build_state()
        assert first != again
        assert [rx.signature_state(m) for m in rx.decode(first) + rx.decode(again)] == ["signed"] * 4
    finally:
        srv.link.close()
        srv.truth.close()
