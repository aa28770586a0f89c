"""attctl.control.controller: one tick's mathematics without sockets (reference by mode, law, allocation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from attctl.config.schema import load_config
from attctl.config.sections import AttctlConfig
from attctl.control.controller import AttitudeController, TickOutput
from attctl.control.setpoint import SetpointLimits, parse_setpoint
from attctl.core.allocation import Mixer
from attctl.core.laws import AttitudeState, LawParams, law_torque
from attctl.core.model import Airframe
from attctl.core.reference import paper_reference
from attctl.params.table import LiveSettings, set_param

AF = Airframe()


def _controller(*sets: str) -> tuple[AttitudeController, LiveSettings]:
    cfg = load_config(AttctlConfig, None, list(sets))
    live = LiveSettings.from_config(cfg)
    return AttitudeController(cfg.airframe.model(), live, idle_rotor_speed=cfg.safety.idle_rotor_speed), live


def test_trajectory_tick_is_the_law_and_eq4_of_the_array_core() -> None:
    ctl, _ = _controller()
    state = AttitudeState((0.3, 0.2, 0.1), (0.4, -0.2, 0.05))
    out = ctl.update(2.5, 1e-3, state, "TRAJECTORY", 0.5, None, armed=True)
    ref = paper_reference(2.0)
    np.testing.assert_allclose(out.ref.angle, ref.angle, rtol=1e-12)
    u, z1, z2 = law_torque("nftbsc", np.array(state.angles), np.array(state.rates), ref.angle, ref.rate, ref.accel,
                           LawParams(), AF.inertia_array, AF.drag_array, AF.rotor_inertia, AF.residual_rotor_speed)
    np.testing.assert_allclose(out.torque_cmd, u, rtol=1e-12)
    np.testing.assert_allclose(out.z1, z1, rtol=1e-12)
    al = Mixer.from_airframe(AF).allocate(AF.hover_thrust, u)
    np.testing.assert_allclose(out.rotor_speed, al.rotor_speed, rtol=1e-9)
    np.testing.assert_allclose(out.controls, al.rotor_speed / AF.rotor_speed_max, rtol=1e-9)
    assert out.saturated == bool(al.saturated)
    assert out.thrust == pytest.approx(float(al.thrust), rel=1e-9)


def test_disarmed_tick_commands_zero_and_follows_the_attitude() -> None:
    ctl, _ = _controller()
    state = AttitudeState((0.3, -0.2, 1.0), (0.1, 0.0, 0.0))
    out = ctl.update(0.0, 1e-3, state, "HOLD", 0.0, None, armed=False)
    assert out.controls == (0.0,) * 4 and out.torque == (0.0, 0.0, 0.0) and out.thrust == 0.0
    assert ctl.filter.angle == state.angles and ctl.hold_yaw == 1.0  # arming starts without a jump


def test_hold_flies_level_at_the_entry_yaw_through_the_filter() -> None:
    ctl, _ = _controller()
    ctl.reset((0.2, 0.1, 0.7), (0.0, 0.0, 0.0))
    refs = [ctl.update(k * 1e-3, 1e-3, AttitudeState((0.2, 0.1, 0.7), (0.0,) * 3), "HOLD", 0.0, None, True).ref
            for k in range(3000)]
    assert abs(refs[0].angle[0] - 0.2) < 1e-3  # starts where the vehicle is
    assert abs(refs[-1].angle[0]) < 1e-3 and abs(refs[-1].angle[1]) < 1e-3 and refs[-1].angle[2] == pytest.approx(0.7)


def test_offboard_thrust_and_rate_only_setpoints() -> None:
    ctl, live = _controller()
    lim = SetpointLimits(0.05, live.max_tilt, 50.0, live.ref_rate_limit)
    sp, why = parse_setpoint(128 | 1 | 2, (1, 0, 0, 0), (0.0, 0.0, 0.5), 0.5, lim, t=0.0)  # yaw rate + thrust
    assert why is None and sp.angles is None and sp.rate_ff == (0.0, 0.0, 0.5)
    ctl.reset((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    state = AttitudeState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for k in range(1000):
        out = ctl.update(k * 1e-3, 1e-3, state, "OFFBOARD", 0.0, sp, True)
    assert out.ref.angle[2] > 0.3  # the yaw target integrates the commanded rate
    assert out.thrust == pytest.approx(0.5 * AF.max_thrust, rel=1e-6) or out.saturated


def test_setpoint_refusals_name_the_problem() -> None:
    lim = SetpointLimits(0.05, 1.0, 50.0, 6.0)
    for args, reason in [(((0, 0, 0, 0),), "quaternion"), (((math.nan, 0, 0, 1),), "quaternion")]:
        sp, why = parse_setpoint(0, args[0], (0.0, 0.0, 0.0), 0.5, lim, 0.0)
        assert sp is None and reason in why
    sp, why = parse_setpoint(0, (1, 0, 0, 0), (0.0, math.inf, 0.0), 0.5, lim, 0.0)
    assert sp is None and "body rate" in why
    sp, why = parse_setpoint(0, (1, 0, 0, 0), (0.0, 0.0, 0.0), 1.5, lim, 0.0)
    assert sp is None and "thrust" in why
    sp, why = parse_setpoint(255, (1, 0, 0, 0), (0.0, 0.0, 0.0), 0.5, lim, 0.0)
    assert sp is None and "ignores everything" in why
    sp, why = parse_setpoint(0, (1, 0, 0, 0), (0.0, 0.0, 9.0), 0.5, lim, 0.0)
    assert why is None and sp.rate_ff == (0.0, 0.0, 6.0)  # feed-forward clipped to the rate limit


def test_configure_applies_a_changed_law_once() -> None:
    ctl, live = _controller()
    law = ctl.law
    ctl.configure(live)
    assert ctl.law is law  # same version: nothing rebuilt
    live2 = set_param(live, "ATC_LAW", 0)
    ctl.configure(live2)
    assert ctl.law is not law and ctl.law.name == "cbsc"


def test_idle_keeps_the_record_and_commands_idle_speed() -> None:
    ctl, _ = _controller("safety.idle_rotor_speed=100")
    last = TickOutput(z1=(0.1, 0.2, 0.3))
    out = ctl.idle(last, armed=True)
    assert out.z1 == (0.1, 0.2, 0.3) and out.controls == (0.25,) * 4 and out.rotor_speed == (100.0,) * 4
    assert ctl.idle(last, armed=False).controls == (0.0,) * 4


def test_non_finite_torque_is_never_emitted() -> None:
    ctl, _ = _controller()
    out = ctl.update(0.0, 1e-3, AttitudeState((0.0, 0.0, 0.0), (math.nan, 0.0, 0.0)), "HOLD", 0.0, None, True)
    assert all(math.isfinite(c) and 0.0 <= c <= 1.0 for c in out.controls)
    assert ctl.counters["nonfinite_torque"] == 1


def _fly(ctl: AttitudeController, t0: float, n: int) -> None:
    """n ticks of 1 ms in TRAJECTORY from a tilted, spinning state (the observer has something to estimate)."""
    for k in range(n):
        t = t0 + k * 1e-3
        ctl.update(t, 1e-3, AttitudeState((0.3, -0.2, 0.1), (0.5, 0.2, -0.1)), "TRAJECTORY", 0.0, None, True)


def test_a_stream_rate_change_in_flight_keeps_the_law_and_its_estimate() -> None:
    """PARAM_SET ATC_SR_ATT (a telemetry rate) is not the controller's: the law object, SNFTBSC's disturbance
    estimate and the Lyapunov monitor stay as they are (on main it rebuilt all three: d̂ went to [0, 0, 0])."""
    ctl, live = _controller("controller.law=snftbsc")
    _fly(ctl, 0.0, 50)
    law, monitor = ctl.law, ctl.monitor
    d_hat = list(law.d_hat)  # type: ignore[attr-defined]
    assert any(abs(v) > 1e-3 for v in d_hat)
    ctl.configure(set_param(live, "ATC_SR_ATT", 10.0))
    assert ctl.law is law and ctl.monitor is monitor
    assert list(law.d_hat) == d_hat  # type: ignore[attr-defined]


def test_a_gain_change_in_flight_goes_into_the_running_law() -> None:
    """PARAM_SET ATC_K1 pushes the gain into the running SNFTBSC (its setter): the estimate is kept and the
    next tick computes with the new gain — the same torque as a law built with that gain and the same state."""
    ctl, live = _controller("controller.law=snftbsc")
    _fly(ctl, 0.0, 50)
    law, monitor = ctl.law, ctl.monitor
    d_hat = list(law.d_hat)  # type: ignore[attr-defined]
    live2 = set_param(live, "ATC_K1", 3.5)
    ctl.configure(live2)
    assert ctl.law is law and ctl.monitor is monitor and list(law.d_hat) == d_hat  # type: ignore[attr-defined]
    assert law.params.k1 == 3.5 and monitor is not None and monitor.k1 == 3.5
    # the same law, built with k1 = 3.5 and given the running one's observer state, gives the same torque
    twin, _ = _controller("controller.law=snftbsc", "controller.k1=3.5")
    for name in ("w_hat", "d_hat", "_u_prev", "_t_prev"):
        setattr(twin.law, name, _copy(getattr(law, name)))
    state = AttitudeState((0.3, -0.2, 0.1), (0.5, 0.2, -0.1))
    a = ctl.update(0.05, 1e-3, state, "TRAJECTORY", 0.0, None, True)
    b = twin.update(0.05, 1e-3, state, "TRAJECTORY", 0.0, None, True)
    assert a.torque_cmd == b.torque_cmd
    assert a.torque_cmd != _controller("controller.law=snftbsc")[0].update(
        0.05, 1e-3, state, "TRAJECTORY", 0.0, None, True).torque_cmd


def _copy(v: object) -> object:
    return list(v) if isinstance(v, list) else v
