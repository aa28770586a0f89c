"""SITL disturbances and faults, real-time mode and the NPZ truth record, over real UDP.

Each fault is checked against what it should do to the trajectory (noise statistics,
delay length, disturbance torque effect, mismatch, rotor failure, loss, lag).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from test_sitl import DT_US, SimState, connect, const, fly, sitl

from sitl.config import SitlConfig
from sitl.truth import TRUTH_COLUMNS

AF = SitlConfig().airframe
AT_REST = ("airframe.residual_rotor_speed=0", "faults.mismatch.drag_scale=[0,0,0]", "initial.rates=[0,0,0]",
           "initial.attitude=[0.1,-0.2,0.3]")


def _arr(states: list[SimState]) -> tuple[np.ndarray, np.ndarray]:
    return np.array([s.attitude for s in states]), np.array([s.rates for s in states])


def test_sensor_noise_and_bias_statistics() -> None:
    std_a, std_r = np.array([0.01, 0.02, 0.005]), np.array([0.1, 0.05, 0.2])
    bias_a, bias_r = np.array([0.02, -0.01, 0.0]), np.array([0.0, 0.3, -0.1])
    sets = (*AT_REST, "faults.seed=3", f"faults.noise.angle_std={std_a.tolist()}",
            f"faults.noise.rate_std={std_r.tolist()}", f"faults.noise.angle_bias={bias_a.tolist()}",
            f"faults.noise.rate_bias={bias_r.tolist()}")
    n = 3000
    with sitl(*sets) as s:
        states = fly(s.port, n, const([0.0] * 4), armed=False)  # at rest, no torque: truth constant
    ang, rates = _arr(states)
    err_a, err_r = ang - np.array([0.1, -0.2, 0.3]), rates
    for err, std, bias in ((err_a, std_a, bias_a), (err_r, std_r, bias_r)):
        np.testing.assert_allclose(err.mean(axis=0), bias, atol=float(4 * std.max() / math.sqrt(n)) + 1e-6)
        np.testing.assert_allclose(err.std(axis=0), std, rtol=0.08)
    # White: lag-1 autocorrelation near 0.
    e = err_r[:, 0] - err_r[:, 0].mean()
    assert abs(np.dot(e[1:], e[:-1]) / np.dot(e, e)) < 0.1
    # The time stamps are untouched.
    assert [st.t_us for st in states[:5]] == [0, 1000, 2000, 3000, 4000]


def test_output_delay_in_steps() -> None:
    d = 7
    sets = ("plant.model=rigid_body", f"airframe.thrust_coeff={3.13e-7}", "initial.rates=[0.3,0,0]")
    cmd = const([0.625, 0.875, 0.625, 0.125])
    with sitl(*sets) as s:
        ref = fly(s.port, 60, cmd)
    with sitl(*sets, f"faults.delay_steps={d}") as s:
        delayed = fly(s.port, 60, cmd)
    for k, st in enumerate(delayed):
        assert st.t_us == k * DT_US  # stamped with the current sim time
        src = ref[max(0, k - d)]
        assert (st.attitude, st.rates, st.quaternion) == (src.attitude, src.rates, src.quaternion)
    assert delayed[30].attitude != ref[30].attitude


@pytest.mark.parametrize("kind", ["constant", "step", "sine"])
def test_external_torque_disturbance(kind: str) -> None:
    tau, start, f = 0.004, 0.1, 5.0
    sets = (*AT_REST, "initial.attitude=[0,0,0]", f"faults.torque.kind={kind}",
            f"faults.torque.magnitude=[{tau},0,0]", f"faults.torque.start={start}",
            f"faults.torque.frequency={f}")
    n = 300
    with sitl(*sets) as s:
        states = fly(s.port, n, const([0.0] * 4), armed=False)
    _, rates = _arr(states)
    t = np.arange(n + 1) * 1e-3
    jx = AF.inertia[0]
    if kind == "constant":
        expect = tau / jx * t
    elif kind == "step":
        expect = tau / jx * np.clip(t - start, 0.0, None)
    else:  # torque held over each step at its value at the step start (zero-order hold)
        ks = np.arange(n)
        held = np.where(ks * 1e-3 >= start - 1e-12, tau * np.sin(2 * np.pi * f * (ks * 1e-3 - start)), 0.0)
        expect = np.concatenate([[0.0], np.cumsum(held) * 1e-3 / jx])
    np.testing.assert_allclose(rates[:, 0], expect, atol=2e-6 + 1e-5 * np.abs(expect).max())
    assert np.abs(rates[:, 1:]).max() < 1e-9
    assert np.abs(rates[:, 0]).max() > 0.05


def test_inertia_mismatch_scales_the_response() -> None:
    sets = (*AT_REST, "initial.attitude=[0,0,0]", f"airframe.thrust_coeff={3.13e-7}")
    cmd = const([0.625, 0.875, 0.625, 0.125])  # pure roll torque (see test_sitl)
    with sitl(*sets) as s:
        nominal = fly(s.port, 200, cmd)
    with sitl(*sets, "faults.mismatch.inertia_scale=[2.0,1.0,1.0]") as s:
        heavy = fly(s.port, 200, cmd)
    assert heavy[200].rates[0] == pytest.approx(0.5 * nominal[200].rates[0], rel=1e-6)


def test_failed_rotor_from_a_time(tmp_path: Path) -> None:
    truth = tmp_path / "truth.npz"
    c = 3.13e-7
    sets = (*AT_REST, "initial.attitude=[0,0,0]", f"airframe.thrust_coeff={c}", "faults.rotor.index=2",
            "faults.rotor.efficiency=0", "faults.rotor.start=0.05", f"truth.file={truth}")
    n = 150
    with sitl(*sets) as s:
        states = fly(s.port, n, const([0.5] * 4))
        assert s.stop() == 0
    _, rates = _arr(states)
    # Equal rotors: no torque before 0.05 s; then rotor 2 (left) stops: u2 = l·(T2 − T4) = −l·T4.
    assert np.abs(rates[:51]).max() < 1e-12
    t4 = c * (0.5 * AF.rotor_speed_max) ** 2
    slope = -AF.arm_length * t4 / AF.inertia[0]
    assert rates[n, 0] == pytest.approx(slope * (n - 50) * 1e-3, rel=1e-5)
    rec = np.load(truth)
    assert set(rec.files) == set(TRUTH_COLUMNS)
    assert np.all(rec["w2"][:50] == 200.0) and np.all(rec["w2"][50:] == 0.0)
    assert np.all(rec["w4"] == 200.0)
    assert rec["u2"][10] == 0.0 and rec["u2"][60] == pytest.approx(-AF.arm_length * t4)


def test_weakened_rotor_scales_its_thrust(tmp_path: Path) -> None:
    truth = tmp_path / "truth.npz"
    with sitl(*AT_REST, "faults.rotor.index=3", "faults.rotor.efficiency=0.5", f"truth.file={truth}") as s:
        fly(s.port, 20, const([0.5] * 4))
        assert s.stop() == 0
    rec = np.load(truth)
    t = AF.thrust_coeff * 200.0**2
    assert rec["u1"][5] == pytest.approx(3.5 * t)
    assert rec["u3"][5] == pytest.approx(AF.arm_length * (0.5 * t - t))  # l (T3 − T1)
    assert np.all(rec["w3"] == 200.0)  # weakened, still spinning


def test_packet_loss_both_ways_keeps_the_lockstep_trajectory() -> None:
    sets = ("plant.model=rigid_body", "faults.seed=5")
    with sitl(*sets) as s:
        clean = fly(s.port, 80, const([0.55, 0.5, 0.45, 0.5]))
    with sitl(*sets, "faults.loss.state=0.3", "faults.loss.actuator=0.3", "sim.resend_timeout=0.01") as s:
        lossy = fly(s.port, 80, const([0.55, 0.5, 0.45, 0.5]))
        assert s.stop() == 0
    assert lossy == clean
    cnt = s.counters()
    assert cnt["lost_state"] > 0 and cnt["lost_actuator"] > 0 and cnt["resends"] > 0


def test_rotor_lag_first_order(tmp_path: Path) -> None:
    truth = tmp_path / "truth.npz"
    tau = 0.02
    with sitl(f"rotor.time_constant={tau}", f"truth.file={truth}") as s:
        fly(s.port, 100, const([0.5] * 4))
        assert s.stop() == 0
    rec = np.load(truth)
    k = np.arange(100)
    frac = tau / 1e-3 * (1 - math.exp(-1e-3 / tau))
    expect = 200.0 - 200.0 * np.exp(-k * 1e-3 / tau) * frac  # mean speed over step k
    np.testing.assert_allclose(rec["w1"], expect, rtol=1e-9)


def test_realtime_streams_holds_and_times_out(tmp_path: Path) -> None:
    truth = tmp_path / "truth.npz"
    sets = ("sim.mode=realtime", "sim.state_rate_hz=200", "sim.command_timeout=0.2", f"truth.file={truth}")
    with sitl(*sets, speed="1.0") as s:
        c, st = connect(s.port)
        try:
            c.send_controls(0, [0.5] * 4, armed=True, lockstep=False)  # one command only
            got = [st]
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                nxt = c.recv_state(1.0)
                assert nxt is not None
                got.append(nxt)
        finally:
            c.close()
        assert s.stop() == 0
    ts = np.array([g.t_us for g in got])
    assert np.all(np.diff(ts) > 0) and np.all(ts % 5000 == 0)  # streamed every 5 ms of sim time
    assert len(got) > 10
    assert s.counters()["command_timeouts"] == 1
    rec = np.load(truth)
    held = rec["w1"] == 200.0
    assert held.any()  # the command was held over many steps...
    first = int(np.argmax(held))
    last = first + int(np.argmin(held[first:]))
    assert last - first > 50
    assert np.all(rec["w1"][last:] == 0.0) and last < len(held)  # ...then rotors to 0 on timeout
