"""attctl.daemon.reporting.Reporter through its public API: what `record` keeps and hands on (the state CSV,
the Zenoh `state` document), what `uptime` and `state_age` say in lockstep and in real-time mode, and the
status hand-off (`status_changed`: the status document on Zenoh and a heartbeat on the GCS links).

Real objects throughout: the configuration, live settings, parameter service, GCS links (no link specs: no
socket, `broadcast` records the heartbeat), the sim link (never opened), a real `StateRecorder` writing a
temporary file, and a real `Telemetry` publishing on loopback to a zenoh client session of the test.
Samples are built as the tick builds them: `TickSample` with a `TickOutput` (attctl.control.sample,
attctl.control.controller)."""

from __future__ import annotations

import csv
import json
import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from attctl.config.schema import load_config
from attctl.config.sections import AttctlConfig
from attctl.control.commander import Status
from attctl.control.controller import TickOutput
from attctl.control.events import EventSink
from attctl.control.sample import TickSample
from attctl.daemon.loop import LoopStats
from attctl.daemon.recorder import StateRecorder
from attctl.daemon.reporting import Reporter
from attctl.daemon.sim_link import SimLink
from attctl.gcs.links import GcsLinks
from attctl.gcs.params import ParamService
from attctl.gcs.streams import StreamScheduler
from attctl.mavlink import codec as mio
from attctl.params.table import LiveSettings
from attctl.telemetry import EPHEMERAL_LOOPBACK, Telemetry, TelemetrySettings, zenoh_config_json

MAV = mio.MAV
START = 1000.0  # the daemon's start, monotonic s
ARMED = Status("OFFBOARD", "OFFBOARD", True, None, MAV.MAV_STATE_ACTIVE)


def _reporter(lockstep: bool = True, counters: tuple[Counter[str], ...] = ()) -> Reporter:
    cfg = load_config(AttctlConfig, None, [f"controller.lockstep={'true' if lockstep else 'false'}"])
    live = LiveSettings.from_config(cfg)
    gcs = GcsLinks((), 1, 1, None, 0)
    events = EventSink()
    params = ParamService(live, gcs, events, lambda _msg: None, lambda: 0.0)
    sim = SimLink("127.0.0.1:0", 1, 1, lockstep, 0.1, 35.0, events)
    return Reporter(cfg, Status(), 30.0, params, gcs, sim, StreamScheduler(START), LoopStats(), counters, START)


def _sample(t: float, seq: int = 1, received: float | None = START + 1.0, status: Status = ARMED,
            attitude: tuple[float, float, float] = (0.05, -0.02, 0.1), thrust: float = 9.81,
            saturated: bool = False) -> TickSample:
    out = TickOutput(z1=(0.01, -0.02, 0.03), torque_cmd=(0.1, 0.2, -0.3), torque=(0.1, 0.2, -0.25),
                     thrust=thrust, rotor_speed=(400.0, 410.0, 420.0, 430.0), controls=(0.5, 0.51, 0.52, 0.53),
                     saturated=saturated)
    return TickSample(t, seq, "nftbsc", status, attitude, (0.3, -0.2, 0.1), out, received)


# ------------------------------------------------------------------------------------------ no state yet


def test_before_any_sample_there_is_no_state_and_the_clock_starts_at_zero() -> None:
    rep = _reporter(lockstep=True)
    assert rep.state_age(START + 5.0) is None
    assert rep.uptime(START + 5.0) == 0.0  # lockstep: no tick yet, sim time 0 (not the 5 s of wall clock)
    assert _reporter(lockstep=False).uptime(START + 5.0) == pytest.approx(5.0)
    snap = rep.snapshot(START + 5.0)
    assert not snap.healthy and not snap.prearm_ok  # no state: neither healthy nor ready to arm
    doc = rep.status_doc(START + 5.0)
    assert doc["links"]["sim"] == {"state_age_ms": None, "healthy": False}
    assert rep.loop_doc(START + 5.0)["state_age_ms"] is None


def test_recording_without_telemetry_or_recorder_only_keeps_the_sample() -> None:
    rep = _reporter()
    s = _sample(2.5)
    rep.record(s)  # telemetry and recorder None: nothing to hand on, nothing raised
    assert rep.last is s and rep.status is ARMED


# ---------------------------------------------------------------------------------- what record() keeps


def test_record_keeps_the_sample_and_its_status_for_the_documents() -> None:
    rep = _reporter()
    rep.record(_sample(0.25, status=ARMED, received=START + 2.0))
    assert rep.status is ARMED
    assert rep.heartbeat_args()[2] & MAV.MAV_MODE_FLAG_SAFETY_ARMED
    assert rep.state_age(START + 2.5) == pytest.approx(0.5)
    doc = rep.status_doc(START + 2.5)
    assert doc["armed"] is True and doc["mode"] == "OFFBOARD" and doc["failsafe"] is None
    assert doc["links"]["sim"] == {"state_age_ms": pytest.approx(500.0), "healthy": True}
    snap = rep.snapshot(START + 2.5)
    assert snap.angles == (0.05, -0.02, 0.1) and snap.rates == (0.3, -0.2, 0.1)
    assert snap.thrust_norm == pytest.approx(9.81 / 30.0)  # normalised by thrust_max
    assert snap.healthy and snap.prearm_ok
    disarmed = Status("HOLD", "HOLD", False, "state_timeout", MAV.MAV_STATE_CRITICAL)
    rep.record(_sample(0.26, seq=2, status=disarmed))  # the newest sample wins
    assert rep.status is disarmed and not rep.heartbeat_args()[2] & MAV.MAV_MODE_FLAG_SAFETY_ARMED
    assert rep.status_doc(START + 2.5)["links"]["sim"]["healthy"] is False


def test_counters_sum_every_source() -> None:
    a, b = Counter({"state_rejected": 2, "x": 1}), Counter({"state_rejected": 3, "cmd_refused": 4})
    rep = _reporter(counters=(a, b))
    assert rep.counters() == {"state_rejected": 5, "x": 1, "cmd_refused": 4}
    a["x"] += 1  # read live, not copied at construction
    assert rep.counters()["x"] == 2
    assert rep.snapshot(START).errors == 9  # the reject/refused counters: SYS_STATUS's error count


# -------------------------------------------------------------------------------------------- uptime()


def test_uptime_in_lockstep_is_the_sim_time_of_the_newest_tick() -> None:
    rep = _reporter(lockstep=True)
    rep.record(_sample(3.0))
    # the wall clock ran 40 s since the start, the simulation 3 s: MAVLink time_boot_ms says 3 s
    assert rep.uptime(START + 40.0) == 3.0
    assert rep.uptime(START + 41.0) == 3.0  # it moves with the ticks, not with the wall clock
    rep.record(_sample(3.5, seq=2))
    assert rep.uptime(START + 41.0) == 3.5
    assert rep.snapshot(START + 41.0).uptime_s == 3.5


def test_uptime_in_real_time_is_the_monotonic_time_since_the_start() -> None:
    rep = _reporter(lockstep=False)
    rep.record(_sample(3.0))
    assert rep.uptime(START + 40.0) == pytest.approx(40.0)  # the sample's t plays no part
    assert rep.uptime(START + 41.5) == pytest.approx(41.5)
    assert rep.snapshot(START + 41.5).uptime_s == pytest.approx(41.5)


# ------------------------------------------------------------------------------ the CSV hand-off (real file)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_every_recorded_sample_becomes_one_csv_row(tmp_path: Path) -> None:
    path = tmp_path / "state.csv"
    rec = StateRecorder(path)
    rec.open()
    rep = _reporter()
    rep.recorder = rec
    for k in range(5):
        rep.record(_sample(k * 1e-3, seq=k + 1, thrust=9.0 + k, saturated=k == 3))
    rec.close()
    rows = _rows(path)
    assert len(rows) == 5  # one row per tick: the record is not decimated like the telemetry
    assert [float(r["t"]) for r in rows] == pytest.approx([0.0, 0.001, 0.002, 0.003, 0.004])
    assert [float(r["thrust"]) for r in rows] == [9.0, 10.0, 11.0, 12.0, 13.0]
    assert [r["saturated"] for r in rows] == ["0", "0", "0", "1", "0"]
    first = rows[0]
    assert first["mode"] == "OFFBOARD" and first["armed"] == "1"
    assert (float(first["roll"]), float(first["pitch"]), float(first["yaw"])) == (0.05, -0.02, 0.1)
    assert float(first["p"]) == 0.3 and float(first["z1_pitch"]) == -0.02


def test_non_finite_values_reach_the_csv_as_nan_and_inf(tmp_path: Path) -> None:
    path = tmp_path / "state.csv"
    rec = StateRecorder(path)
    rec.open()
    rep = _reporter()
    rep.recorder = rec
    rep.record(_sample(0.0, attitude=(math.nan, math.inf, -math.inf), thrust=math.nan))
    rep.record(_sample(0.001, seq=2))
    rec.close()
    bad, good = _rows(path)
    assert math.isnan(float(bad["roll"])) and float(bad["pitch"]) == math.inf and float(bad["yaw"]) == -math.inf
    assert math.isnan(float(bad["thrust"]))
    assert float(good["roll"]) == 0.05  # one bad tick does not spoil the next row


# ------------------------------------------------------------------------- the Zenoh hand-off (real zenoh)


class Listener:
    """A zenoh client session subscribed to `<prefix>/**`: the JSON documents received, per key suffix."""

    def __init__(self, endpoint: str, prefix: str) -> None:
        self.got: dict[str, list[dict]] = {}
        self._cond = threading.Condition()
        self.session = zenoh.open(zenoh.Config.from_json5(zenoh_config_json("client", [], [endpoint], False, True)))
        self.sub = self.session.declare_subscriber(f"{prefix}/**", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        suffix = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._cond:
            self.got.setdefault(suffix, []).append(json.loads(sample.payload.to_bytes()))
            self._cond.notify_all()

    def wait(self, cond: Callable[[], bool], timeout: float = 15.0) -> bool:
        end = time.monotonic() + timeout
        with self._cond:
            while not cond():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@pytest.fixture
def zenoh_pair() -> Iterator[tuple[Telemetry, Listener]]:
    """A real Telemetry (state_hz 100) on an OS-chosen loopback port, and a listener already matched to it."""
    prefix = "attctl/77"
    tel = Telemetry(TelemetrySettings(listen=(EPHEMERAL_LOOPBACK,), key_prefix=prefix, state_hz=100.0),
                    log=lambda _m: None).open()
    assert tel.active, "telemetry did not open"
    lis = Listener(tel.endpoints["listen"][0], prefix)
    try:
        # warm up until the subscription has reached the publisher (samples before that are not routed)
        assert lis.wait(lambda: _warm(tel, lis), 20.0)
        with lis._cond:
            lis.got.clear()
        yield tel, lis
    finally:
        lis.close()
        tel.close()


def _warm(tel: Telemetry, lis: Listener) -> bool:
    if lis.got.get("loop"):
        return True
    tel.publish_loop({"warmup": True})
    lis._cond.wait(0.1)
    return bool(lis.got.get("loop"))


def test_recorded_samples_reach_zenoh_as_state_documents_decimated_by_tick_time(
        zenoh_pair: tuple[Telemetry, Listener]) -> None:
    tel, lis = zenoh_pair
    rep = _reporter()
    rep.telemetry = tel
    for k in range(50):  # 50 ticks of 1 ms sim time at state_hz 100: one in ten is published
        rep.record(_sample(k * 1e-3, seq=k + 1, thrust=float(k)))
    assert lis.wait(lambda: len(lis.got.get("state", [])) >= 5)
    time.sleep(0.3)  # anything more would arrive now
    docs = lis.got["state"]
    assert [d["seq"] for d in docs] == [1, 11, 21, 31, 41]
    assert [d["t"] for d in docs] == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04])
    d = docs[1]
    assert d["thrust"] == 10.0 and d["armed"] is True and d["mode"] == "OFFBOARD" and d["law"] == "nftbsc"
    assert d["attitude"] == [0.05, -0.02, 0.1] and d["torque_cmd"] == [0.1, 0.2, -0.3]
    assert d["torque_applied"] == [0.1, 0.2, -0.25]


def test_non_finite_values_reach_zenoh_as_null(zenoh_pair: tuple[Telemetry, Listener]) -> None:
    tel, lis = zenoh_pair
    rep = _reporter()
    rep.telemetry = tel
    rep.record(_sample(0.0, attitude=(math.nan, math.inf, 0.1), thrust=-math.inf))
    rep.record(_sample(0.01, seq=2))
    assert lis.wait(lambda: len(lis.got.get("state", [])) >= 2)
    bad, good = lis.got["state"]
    assert bad["attitude"] == [None, None, 0.1] and bad["thrust"] is None  # strict JSON: never NaN/Infinity
    assert good["attitude"] == [0.05, -0.02, 0.1] and good["thrust"] == 9.81


def test_a_status_change_goes_to_zenoh_and_to_the_gcs_heartbeat(zenoh_pair: tuple[Telemetry, Listener]) -> None:
    tel, lis = zenoh_pair
    rep = _reporter()
    rep.telemetry = tel
    rep.record(_sample(1.0, received=START + 1.0))
    failsafe = Status("HOLD", "OFFBOARD", True, "setpoint_timeout", MAV.MAV_STATE_CRITICAL, changed=True)
    rep.status_changed(START + 1.25, failsafe)
    assert lis.wait(lambda: bool(lis.got.get("status")))
    doc = lis.got["status"][0]
    assert doc["mode"] == "HOLD" and doc["requested_mode"] == "OFFBOARD" and doc["failsafe"] == "setpoint_timeout"
    assert doc["links"]["sim"] == {"state_age_ms": pytest.approx(250.0), "healthy": False}
    hb = rep.gcs.last_heartbeat  # the heartbeat broadcast at once
    assert hb == rep.heartbeat_args() and hb[4] == MAV.MAV_STATE_CRITICAL
