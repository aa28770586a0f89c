"""attctl.daemon.tick.Tick with a recording controls sink: one pass, one send, one sample, every failsafe path.

The sink stands where the sim link's socket would be (the tick's only output); everything else — commander,
controller, setpoint parsing, the live settings — is the real code."""

from __future__ import annotations

from collections import Counter

import pytest

from attctl.config.schema import load_config
from attctl.config.sections import AttctlConfig
from attctl.control.commander import Commander
from attctl.control.controller import AttitudeController
from attctl.control.events import Result
from attctl.control.sample import TickSample
from attctl.control.setpoint import SetpointLimits, parse_setpoint
from attctl.control.vehicle import RejectedState, VehicleState
from attctl.daemon.loop import FixedRateClock, LoopStats
from attctl.daemon.tick import Tick
from attctl.params.table import LiveSettings


class Sink:
    """Records every HIL_ACTUATOR_CONTROLS the tick sends: (t_us, controls, armed)."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, tuple[float, ...], bool]] = []

    def send_controls(self, now: float, t_us: int, controls: tuple[float, float, float, float],
                      armed: bool) -> None:
        self.sent.append((t_us, tuple(controls), armed))

    def per_stamp(self) -> Counter[int]:
        return Counter(t for t, _, _ in self.sent)


class Settings:
    """The live settings as the parameter service holds them (`live`)."""

    def __init__(self, live: LiveSettings) -> None:
        self.live = live


def _tick(*sets: str, lockstep: bool = True, mode: str = "HOLD", auto_arm: bool = True) -> tuple[Tick, Sink]:
    cfg = load_config(AttctlConfig, None, list(sets))
    live = LiveSettings.from_config(cfg)
    ctl = AttitudeController(cfg.airframe.model(), live, idle_rotor_speed=100.0)
    sink = Sink()
    tick = Tick(Commander(mode, auto_arm=auto_arm), ctl, sink, LoopStats(), Settings(live), lockstep=lockstep,
                rate_hz=1000.0, lockstep_state_timeout=0.5)
    return tick, sink


def _state(k: int, now: float, angles=(0.05, -0.02, 0.1), rates=(0.0, 0.0, 0.0)) -> VehicleState:
    return VehicleState(k * 1e-3, angles, rates, now, k * 1000)


def test_a_pass_returns_its_sample_and_queues_what_it_says() -> None:
    tick, sink = _tick()
    sample = tick.on_state(_state(0, 10.0), 10.0)
    assert isinstance(sample, TickSample)
    assert sample.seq == 1 and sample.t == 0.0 and sample.status.armed and sample.status.mode == "HOLD"
    assert sample.attitude == (0.05, -0.02, 0.1) and sample.state_received == 10.0
    assert sink.sent == [(0, sample.out.controls, True)]
    notices, logs, status = tick.drain()
    assert any("Armed" in n.text for n in notices)  # auto-arm said, not published by the tick itself
    assert status is not None and status.armed and status.changed
    assert tick.drain() == ([], [], None)  # drained once


def test_lockstep_every_state_gets_exactly_one_command_through_every_failsafe() -> None:
    """Normal steps, a step mismatch run (sim_step_mismatch: on main its idle went out twice per stamp,
    [6000, 6000]), refused states (state_rejected), recovery: one HIL_ACTUATOR_CONTROLS per state stamp."""
    tick, sink = _tick()
    now = 0.0
    stamps = []
    for k in range(5):  # 0..4 ms
        now += 1e-3
        tick.on_state(_state(k, now), now)
        stamps.append(k * 1000)
    for k in (6, 8, 10, 12):  # a 2 ms step, four times: the third trips the failsafe
        now += 1e-3
        tick.on_state(_state(k, now), now)
        stamps.append(k * 1000)
    assert tick.commander.failsafe == "sim_step_mismatch"
    for k in (13, 14):  # the right step again: cleared
        now += 1e-3
        tick.on_state(_state(k, now), now)
        stamps.append(k * 1000)
    assert tick.commander.failsafe is None
    for k in (15, 16, 17):  # out of range: refused, answered with idle stamped with its own time
        now += 1e-3
        sample = tick.on_state(RejectedState(k * 1000, now), now)
        assert sample is not None and sample.status.failsafe == "state_rejected"
        stamps.append(k * 1000)
    assert sink.sent[-1] == (17000, (0.25,) * 4, True)  # idle 100 rad/s of 400, still armed
    for k in (18, 19):
        now += 1e-3
        tick.on_state(_state(k, now), now)
        stamps.append(k * 1000)
    assert tick.commander.failsafe is None
    per = sink.per_stamp()
    assert [t for t, _, _ in sink.sent] == stamps
    assert set(per.values()) == {1}, per


def test_a_repeated_state_is_answered_again_once() -> None:
    """A resend gets the same answer again and no second pass: no sample (no second record row), the law and
    the tick counter untouched — so a lockstep record does not depend on when the vehicle resent."""
    tick, sink = _tick()
    tick.on_state(_state(0, 1.0), 1.0)
    assert tick.on_state(_state(1, 1.001), 1.001) is not None
    ticks, seq = tick.stats.ticks, tick.seq
    assert tick.on_state(_state(1, 1.002), 1.002) is None  # a resend of the same stamp
    assert [t for t, _, _ in sink.sent] == [0, 1000, 1000]
    assert sink.sent[2][1:] == sink.sent[1][1:]  # the same controls and arming
    assert tick.counters["state_repeats"] == 1 and (tick.stats.ticks, tick.seq) == (ticks, seq)


def test_after_refused_states_arming_works_again_without_a_restart() -> None:
    """No failsafe latches: disarmed, the vehicle's states go out of range, then come back valid; arming is
    refused while they are refused and accepted once a valid state has arrived."""
    tick, sink = _tick(auto_arm=False)
    tick.on_state(_state(0, 1.0), 1.0)
    tick.on_state(RejectedState(1000, 1.001), 1.001)
    assert tick.arm(1.0015, True) is Result.TEMPORARILY_REJECTED
    tick.on_state(_state(2, 1.002), 1.002)
    assert tick.commander.failsafe is None
    assert tick.arm(1.0025, True) is Result.ACCEPTED
    assert [t for t, _, _ in sink.sent] == [0, 1000, 2000]


def test_real_time_state_loss_idles_in_the_pass_and_the_check_sends_nothing() -> None:
    """Real time: the state-age check raises state_lost without sending (on main the failsafe's own idle went
    out besides the tick's); each deadline sends exactly one command; a fresh state clears the failsafe."""
    tick, sink = _tick(lockstep=False)
    tick.on_state(_state(0, 0.0), 0.0)
    assert sink.sent == []  # real time: kept for the next deadline
    clock = FixedRateClock(1000.0, lambda: 0.0)
    tick.on_deadline(0.0005, clock)
    assert len(sink.sent) == 1 and sink.sent[0][2]
    tick.check_state_age(1.0)  # 1 s without a state (ATC_ST_TIMEOUT is far shorter)
    assert tick.commander.failsafe == "state_lost" and len(sink.sent) == 1
    sample = tick.on_deadline(1.0, clock)
    assert len(sink.sent) == 2 and sink.sent[-1][1] == (0.25,) * 4 and sample.status.failsafe == "state_lost"
    tick.on_state(_state(1000, 1.0004), 1.0004)
    tick.on_deadline(1.0005, clock)
    assert tick.commander.failsafe is None and len(sink.sent) == 3


def test_setpoints_arrive_as_values_and_refusals_are_counted() -> None:
    tick, _ = _tick(mode="OFFBOARD")
    limits = SetpointLimits(0.01, 0.8, 20.0, 6.0)
    sp, why = parse_setpoint(0, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5, limits, 0.0)
    tick.on_setpoint(0.0, sp, why)
    assert tick.setpoint is sp and tick.counters["setpoints"] == 1
    tick.on_setpoint(0.0, None, "thrust out of range")
    assert tick.counters["setpoint_rejected"] == 1 and tick.setpoint is sp
    notices, _, _ = tick.drain()
    assert [n.text for n in notices] == ["Setpoint rejected: thrust out of range"]


def test_stop_rotors_answers_the_newest_state_and_the_next() -> None:
    tick, sink = _tick()
    tick.on_state(_state(7, 1.0), 1.0)
    sink.sent.clear()
    tick.stop_rotors(1.1)
    assert sink.sent == [(7000, (0.0,) * 4, False), (8000, (0.0,) * 4, False)]
    assert not tick.commander.armed


@pytest.mark.parametrize("law", ["cbsc", "nftbsc", "snftbsc"])
def test_the_sample_carries_the_certificate_for_the_laws_it_applies_to(law: str) -> None:
    tick, _ = _tick(f"controller.law={law}")
    sample = tick.on_state(_state(0, 1.0), 1.0)
    assert sample is not None
    assert (sample.out.lyapunov is None) == (law == "cbsc")
