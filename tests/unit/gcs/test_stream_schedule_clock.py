"""The stream schedule on an explicit stream clock (attctl.gcs.streams.StreamClock, StreamScheduler.due(…, t=…)):
pure, both clocks passed in — `now` the monotonic time, `t` the stream time (sim time in lockstep).

Each stream goes out at its rate per stream-clock second whatever the stream clock's speed against the wall
clock, but HEARTBEAT (link liveness), at its rate per wall second; a stream clock that goes back restarts the
schedule (nothing stalls); the byte budget stays per wall second (a fast stream clock slows the streams, a slow
one does not); the lockstep stream clock follows sim time, runs on the wall clock while no state comes, and
never goes back. Also the N-output stream builders
(SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS) for 6 rotors. GCS links are built but never opened (no socket)."""

from __future__ import annotations

from collections import Counter

import pytest

from attctl.core.laws import Reference
from attctl.gcs.links import GcsLink, LinkPolicy, LinkSpec
from attctl.gcs.streams import STREAM_STALL_S, WALL_STREAMS, Snapshot, StreamClock, StreamScheduler, build
from attctl.mavlink import codec as mio

#: configs/default.yaml's stream rates (Hz)
RATES = {"heartbeat": 1.0, "sys_status": 1.0, "attitude": 50.0, "attitude_target": 50.0, "servo_output_raw": 10.0,
         "actuator_output_status": 10.0, "debug_vect": 50.0, "lyapunov": 5.0, "attitude_quaternion": 50.0}
DT = 1e-3  # s of stream time per call: one lockstep tick


def _expected(name: str, hz: float, stream_s: float, speed: float) -> float:
    """Messages of a stream in `stream_s` of stream time with the stream clock at `speed` × the wall clock."""
    return hz * (stream_s / speed if name in WALL_STREAMS else stream_s)


def _run(s: StreamScheduler, t0: float, seconds: float, speed: float, now0: float = 1000.0,
         rates: dict[str, float] = RATES) -> Counter[str]:
    """Call `due` once per DT of stream time for `seconds` of it, the wall clock running 1/speed as fast."""
    counts: Counter[str] = Counter()
    for k in range(int(round(seconds / DT))):
        t = t0 + k * DT
        counts.update(s.due(now0 + (t - t0) / speed, rates, limit=len(rates), t=t))
    return counts


@pytest.mark.parametrize("speed", [0.1, 0.5, 1.0, 4.0])
def test_each_stream_at_its_rate_per_stream_second_at_any_speed(speed: float) -> None:
    """10 s of stream time (sim time) with the wall clock at 10x, 2x, 1x and 0.25x its pace: the same counts
    (HEARTBEAT: 1 Hz of wall time)."""
    s = StreamScheduler(0.0)
    counts = _run(s, 0.0, 10.0, speed)
    for name, hz in RATES.items():
        assert abs(counts[name] - _expected(name, hz, 10.0, speed)) <= 1, (speed, name, counts[name])
    assert s.restarts == 0


def test_the_wall_clock_alone_does_not_make_streams_due() -> None:
    """The stream clock stands still (the plant paused): however much wall time passes, no stream of the stream
    clock is due again; HEARTBEAT goes on, once per wall second."""
    s = StreamScheduler(0.0)
    s.due(1000.0, RATES, limit=len(RATES), t=0.5)
    assert all(s.due(1000.0 + k, RATES, limit=len(RATES), t=0.5) == ["heartbeat"] for k in range(1, 50))
    assert s.next_at > 0.5 and s.next_wall_time(RATES, 0.0) == pytest.approx(1050.0)


def test_a_stream_clock_going_back_restarts_the_schedule() -> None:
    """A new plant run from t = 0 after 5 s: the streams go on at their rates from there instead of waiting
    5 s for the old due times."""
    s = StreamScheduler(0.0)
    _run(s, 0.0, 5.0, 1.0)
    counts = _run(s, 0.0, 2.0, 1.0, now0=2000.0)
    assert s.restarts == 1
    for name, hz in RATES.items():
        assert abs(counts[name] - 2 * hz) <= 1, (name, counts[name])  # (1x: HEARTBEAT alike)


def test_a_scheduler_built_on_another_clock_starts_at_the_first_stream_time() -> None:
    """Built at a monotonic time (1000 s) and then driven by sim time from 0: a restart, not a 1000 s wait."""
    s = StreamScheduler(1000.0)
    counts = _run(s, 0.0, 1.0, 1.0)
    assert abs(counts["attitude"] - 50) <= 1 and counts["heartbeat"] == 1


def test_restart_of_a_stream_is_due_at_the_next_call_on_the_stream_clock() -> None:
    """SET_MESSAGE_INTERVAL's restart comes with the handler's monotonic time (1234 s); the stream goes out at
    the next call, at stream time 3.0105, not at (or after) 1234."""
    s = StreamScheduler(0.0)
    _run(s, 0.0, 3.0, 1.0)
    s.due(1003.0105, RATES, limit=len(RATES), t=3.0105)
    assert "attitude" not in s.due(1003.0106, RATES, limit=len(RATES), t=3.0106)
    s.restart(("attitude",), 1234.0)
    assert s.next_at <= 3.0106
    assert "attitude" in s.due(1003.0107, RATES, limit=len(RATES), t=3.0107)


def _link(data_rate: float) -> GcsLink:
    lk = GcsLink(LinkSpec("gcs", "udpout:127.0.0.1:9", 0, "GCS link"), mio.MavCodec(1, 1), None,
                 LinkPolicy(data_rate=data_rate), Counter())
    for name in RATES:  # as the link learns them from what it sent: 100 bytes per burst
        lk.schedule.burst_bytes[name] = 100
    return lk


def _per_link(speed: float, data_rate: float, seconds: float = 4.0) -> tuple[Counter[str], float]:
    """What one link sends in the last `seconds` of stream time (after as many to settle: the rate factor
    follows the stream clock's speed within RATE_MULT_PERIOD of wall time), and its rate factor."""
    lk = _link(data_rate)
    s = StreamScheduler(0.0)
    s.attach([lk])
    counts: Counter[str] = Counter()
    for k in range(int(round(2 * seconds / DT))):
        t = k * DT
        for name in s.due(1000.0 + t / speed, RATES, limit=len(RATES), t=t):
            if name in lk.schedule.due and t >= seconds:
                counts[name] += 1
    return counts, lk.schedule.rate_mult


def test_on_a_link_the_rates_hold_per_stream_second_when_the_budget_allows() -> None:
    # the defaults: 266 bursts of 100 bytes per stream second = 26.6 kB; 4x that fits in 90 % of 1 MB/s
    for speed in (0.5, 4.0):
        counts, mult = _per_link(speed, 1e6)
        assert mult == 1.0
        for name, hz in RATES.items():
            assert abs(counts[name] - _expected(name, hz, 4.0, speed)) <= 1, (speed, name, counts[name])


def test_the_byte_budget_stays_per_wall_second_a_fast_stream_clock_slows_the_streams() -> None:
    """100 kB/s link: 26.6 kB per stream second fits at 1x (and 0.5x), not at 8x (213 kB per wall second):
    there the rate factor brings the streams' bytes per wall second within 90 % of the data rate."""
    for speed in (0.5, 1.0):
        assert _per_link(speed, 100_000.0)[1] == 1.0
    counts, mult = _per_link(8.0, 100_000.0, seconds=16.0)
    assert 0.3 < mult < 0.5, mult  # (90 kB/s − HEARTBEAT's 100 B/s) over 8 × 26.4 kB/s ≈ 0.43
    bytes_per_wall_s = 100 * sum(counts.values()) / (16.0 / 8.0)
    assert bytes_per_wall_s <= 0.9 * 100_000.0 * 1.05, bytes_per_wall_s
    assert bytes_per_wall_s >= 0.9 * 100_000.0 * 0.8, bytes_per_wall_s  # slowed to fit, not stopped
    assert abs(counts["heartbeat"] - 2) <= 1  # HEARTBEAT is never slowed: 1 Hz of wall time


# --------------------------------------------------------------------------------------- StreamClock
def test_lockstep_stream_clock_follows_sim_time_and_runs_free_without_states() -> None:
    c = StreamClock(True, start=100.0)
    assert c.time(100.0) == 0.0 and c.time(100.5) == pytest.approx(0.5)  # no plant yet: the wall clock
    c.on_state(0.0, 101.0)
    assert c.time(101.0) == pytest.approx(1.0) and not c.running_free(101.0)
    for k in range(1, 1001):  # 1 s of sim time in 2 s of wall time (sim.speed 0.5)
        c.on_state(k * 1e-3, 101.0 + 2e-3 * k)
    assert c.time(103.0) == pytest.approx(2.0)
    assert c.time(103.0 + STREAM_STALL_S) == pytest.approx(2.0)  # a pause shorter than the stall: it waits
    assert c.time(104.0 + STREAM_STALL_S) == pytest.approx(3.0) and c.running_free(104.0 + STREAM_STALL_S)
    c.on_state(1.001, 105.0 + STREAM_STALL_S)  # the plant goes on: from where the wall clock took the time
    assert c.time(105.0 + STREAM_STALL_S) == pytest.approx(4.001)
    before = c.time(105.1 + STREAM_STALL_S)
    c.on_state(0.0, 105.1 + STREAM_STALL_S)  # a new run from t = 0: the clock does not go back
    assert c.time(105.1 + STREAM_STALL_S) >= before
    c.on_state(0.001, 105.102 + STREAM_STALL_S)
    assert c.time(105.102 + STREAM_STALL_S) == pytest.approx(before + 0.001)


def test_real_time_stream_clock_is_the_monotonic_clock() -> None:
    c = StreamClock(False, start=100.0)
    c.on_state(5.0, 101.0)
    assert c.time(123.4) == 123.4 and c.running_free(123.4)


# ------------------------------------------------------------------------------------- N outputs
def _snap(controls: tuple[float, ...]) -> Snapshot:
    return Snapshot(1.5, (2, 12, 129, 0, 4), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                    Reference((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.4, controls,
                    (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True, True, 10, 0)


def _decoded(name: str, snap: Snapshot):
    (msg, args), = build(name, snap)
    m, = mio.MavCodec(255, 190).decode(mio.MavCodec(1, 1).encode(msg, *args))
    return m


def test_servo_output_raw_and_actuator_output_status_for_six_rotors() -> None:
    controls = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
    m = _decoded("servo_output_raw", _snap(controls))
    assert m.port == 0
    servos = [getattr(m, f"servo{i}_raw") for i in range(1, 17)]
    assert servos == [1000, 1200, 1400, 1600, 1800, 2000] + [0] * 10
    a = _decoded("actuator_output_status", _snap(controls))
    assert a.active == 6
    assert a.actuator[:6] == pytest.approx(list(controls)) and list(a.actuator[6:]) == [0.0] * 26


def test_servo_output_raw_fills_the_extension_fields_up_to_sixteen_outputs() -> None:
    m = _decoded("servo_output_raw", _snap((0.5,) * 12))
    assert [getattr(m, f"servo{i}_raw") for i in range(1, 17)] == [1500] * 12 + [0] * 4
    one = _decoded("actuator_output_status", _snap((0.25,)))
    assert one.active == 1 and one.actuator[0] == pytest.approx(0.25)
