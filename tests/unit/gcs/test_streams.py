"""attctl.gcs.streams.StreamScheduler: staggered phases, a bounded number of streams per call, exact rates."""

from __future__ import annotations

from attctl.config.sections import STREAMS
from attctl.gcs.streams import STREAMS_PER_CALL, StreamScheduler

#: configs/default.yaml's stream rates (Hz)
RATES = {"heartbeat": 1.0, "sys_status": 1.0, "attitude": 50.0, "attitude_target": 50.0, "servo_output_raw": 10.0,
         "actuator_output_status": 10.0, "debug_vect": 50.0, "lyapunov": 5.0, "attitude_quaternion": 50.0,
         "extended_sys_state": 1.0, "system_time": 1.0}


def test_rates_are_the_defaults() -> None:
    from attctl.config.schema import load_config
    from attctl.config.sections import AttctlConfig

    cfg = load_config(AttctlConfig, None, [])
    assert {sp.name for sp in STREAMS} == set(RATES)
    assert {n: float(getattr(cfg.streams, n)) for n in RATES} == RATES


def test_streams_per_call_bounded_and_most_overdue_first() -> None:
    s = StreamScheduler(0.0)
    for name in s.next_due:
        s.next_due[name] = 0.0
    s.next_due[STREAMS[3].name] = -0.5  # the most overdue
    first = s.due(1.0, RATES)
    assert len(first) == STREAMS_PER_CALL and first[0] == STREAMS[3].name
    seen = set(first)
    for _ in range(10):
        seen.update(s.due(1.0, RATES))
    assert seen == {n for n, hz in RATES.items() if hz > 0}  # the rest go out on the following calls


def test_rates_kept_and_no_two_streams_on_one_tick_at_the_defaults() -> None:
    """Called every 1 ms for 10 s: each stream goes out at its rate, and with the staggered phases no call
    has more than one stream to send (the burst that made a 1 kHz loop overrun every 200 ms)."""
    s = StreamScheduler(0.0)
    counts = dict.fromkeys(RATES, 0)
    most = 0
    for k in range(10_000):
        due = s.due(k * 1e-3, RATES, limit=len(RATES))
        most = max(most, len(due))
        for n in due:
            counts[n] += 1
    assert most == 1, most
    for n, hz in RATES.items():
        assert abs(counts[n] - 10 * hz) <= 1, (n, counts[n])
