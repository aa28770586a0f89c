"""sitl/plant.py (paper and rigid-body models, RK4, scalar steppers) and attctl.core's rotors and attitude
conversions it is built on (pure, no I/O)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from attctl.core.allocation import Mixer
from attctl.core.angles import euler_to_quat as quat_from_euler
from attctl.core.angles import euler_to_quat_scalar as quat_from_euler_scalar
from attctl.core.angles import quat_to_dcm, wrap_angle, wrap_angle_scalar
from attctl.core.angles import quat_to_euler as euler_from_quat
from attctl.core.angles import quat_to_euler_scalar as euler_from_quat_scalar
from attctl.core.rotors import RotorLag, ScalarRotorLag, rotor_target_speed, rotor_target_speed_scalar
from sitl.plant import (
    PAPER_X0,
    PaperPlantParams,
    RigidBodyParams,
    ScalarPaperStepper,
    ScalarRigidBodyStepper,
    angular_momentum_ned,
    paper_step,
    rigid_body_state,
    rigid_body_step,
    rotational_energy,
)


def rotor_lag_step(speed, target, tau, dt):
    """One lag step with the array form; the scalar form must give the same numbers."""
    want = RotorLag(tau, dt).step(speed, target)
    got = ScalarRotorLag(tau, dt).step(list(speed), list(target))
    np.testing.assert_allclose(got[0], want[0], rtol=1e-15)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-15)
    return want

J = np.array([3.83e-3, 3.67e-3, 7.32e-3])
K = np.array([5.567e-4, 5.567e-4, 6.354e-4])
DT = 1e-3


def test_paper_constant_torque_from_rest_is_exact() -> None:
    # One axis at a time, no drag, no gyroscopic term: the Euler coupling vanishes, ṗ = u/J,
    # so p = (u/J) t and φ = ½ (u/J) t² (RK4 is exact for these polynomials).
    params = PaperPlantParams(J, np.zeros(3), 0.0, 0.0)
    for axis, torque in ((0, 0.002), (1, -0.001), (2, 0.0005)):
        u = np.zeros(3)
        u[axis] = torque
        x = np.zeros(6)
        n = 500
        for _ in range(n):
            x = paper_step(x, u, params, DT)
        t = n * DT
        np.testing.assert_allclose(x[3:], u / J * t, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(x[:3], 0.5 * u / J * t * t, rtol=1e-10, atol=1e-300)


def test_rigid_body_constant_torque_about_principal_axis() -> None:
    params = RigidBodyParams(J, np.zeros(3), 0.0, 0.0)
    for axis in range(3):
        u = np.zeros(3)
        u[axis] = 0.003
        x = rigid_body_state(np.zeros(3), np.zeros(3))
        n = 400
        for _ in range(n):
            x = rigid_body_step(x, u, params, DT)
        t = n * DT
        a = u[axis] / J[axis]
        assert x[4 + axis] == pytest.approx(a * t, rel=1e-12)
        assert np.all(np.abs(np.delete(x[4:], axis)) < 1e-15)
        angle = euler_from_quat(x[:4])
        assert angle[axis] == pytest.approx(0.5 * a * t * t, rel=1e-8)


@pytest.mark.parametrize("rotor_inertia,omega_r", [(0.0, 0.0), (6e-5, 150.0)])
def test_rigid_body_zero_torque_conserves_energy_and_momentum(rotor_inertia: float, omega_r: float) -> None:
    # Tumbling about all three axes (intermediate-axis motion included), no drag, no torque.
    # The gyroscopic torque −ω × (0,0,Jr Ω_r) does no work: energy is conserved in both cases;
    # the body's momentum is conserved when Jr Ω_r = 0 (otherwise body + rotor momentum is).
    params = RigidBodyParams(J, np.zeros(3), rotor_inertia, omega_r)
    x = rigid_body_state(np.array([0.3, -0.2, 1.0]), np.array([2.0, 5.0, -1.5]))
    e0 = rotational_energy(x[4:], J)
    h_rotor = np.array([0.0, 0.0, rotor_inertia * omega_r])
    h0 = angular_momentum_ned(x, J) + quat_to_dcm(x[:4]) @ h_rotor
    for _ in range(2000):
        x = rigid_body_step(x, np.zeros(3), params, DT)
    assert rotational_energy(x[4:], J) == pytest.approx(e0, rel=1e-9)
    h = angular_momentum_ned(x, J) + quat_to_dcm(x[:4]) @ h_rotor
    np.testing.assert_allclose(h, h0, rtol=0, atol=1e-9 * np.linalg.norm(h0))
    assert np.linalg.norm(x[:4]) == pytest.approx(1.0, abs=1e-14)


def test_rigid_body_rates_are_not_euler_rates() -> None:
    # Pitched 0.5 rad, spinning about body z: ψ̇ = r / cos θ, not r.
    params = RigidBodyParams(J, np.zeros(3), 0.0, 0.0)
    x = rigid_body_state(np.array([0.0, 0.5, 0.0]), np.array([0.0, 0.0, 1.0]))
    e0 = euler_from_quat(x[:4])
    x = rigid_body_step(x, np.zeros(3), params, DT, substeps=4)
    psi_rate = (euler_from_quat(x[:4])[2] - e0[2]) / DT
    assert psi_rate == pytest.approx(1.0 / math.cos(0.5), rel=1e-3)


def test_rigid_body_batch_matches_rows() -> None:
    params = RigidBodyParams(J, K, 6e-5, 10.0)
    rng = np.random.default_rng(3)
    xs = rigid_body_state(rng.uniform(-1, 1, (5, 3)), rng.uniform(-3, 3, (5, 3)))
    u = rng.uniform(-0.01, 0.01, (5, 3))
    batch = rigid_body_step(xs, u, params, DT, substeps=2)
    for i in range(5):
        np.testing.assert_allclose(batch[i], rigid_body_step(xs[i], u[i], params, DT, substeps=2), rtol=1e-14)


@pytest.mark.parametrize("signed", [False, True])
def test_scalar_paper_stepper_equals_paper_step(signed: bool) -> None:
    params = PaperPlantParams(J, K, 6e-5, 10.0, signed)
    s = ScalarPaperStepper(params)
    x = PAPER_X0.copy()
    xs = [float(v) for v in x]
    rng = np.random.default_rng(1)
    for _ in range(300):
        u = rng.uniform(-0.02, 0.02, 3)
        d = rng.uniform(-0.005, 0.005, 3)
        om = float(rng.uniform(-50, 50))
        x = paper_step(x, u, params, DT, 2, om, d)
        xs = s.step(xs, tuple(u), DT, 2, om, tuple(d))
    np.testing.assert_allclose(xs, x, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("signed", [False, True])
def test_scalar_rigid_body_stepper_equals_rigid_body_step(signed: bool) -> None:
    params = RigidBodyParams(J, K, 6e-5, 10.0, signed)
    s = ScalarRigidBodyStepper(params)
    x = rigid_body_state(PAPER_X0[:3], PAPER_X0[3:])
    xs = [float(v) for v in x]
    rng = np.random.default_rng(2)
    for _ in range(300):
        u = rng.uniform(-0.02, 0.02, 3)
        x = rigid_body_step(x, u, params, DT, 1, 25.0, 0.001)
        xs = s.step(xs, tuple(u), DT, 1, 25.0, (0.001, 0.001, 0.001))
    np.testing.assert_allclose(xs, x, rtol=1e-13, atol=1e-15)


def test_quaternion_euler_round_trip_and_scalar_versions() -> None:
    rng = np.random.default_rng(4)
    ang = np.column_stack([rng.uniform(-3.1, 3.1, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(-3.1, 3.1, 50)])
    q = quat_from_euler(ang)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, rtol=1e-14)
    np.testing.assert_allclose(euler_from_quat(q), ang, atol=1e-12)
    for a, qq in zip(ang, q, strict=True):
        np.testing.assert_allclose(quat_from_euler_scalar(*a), qq, atol=1e-15)
        np.testing.assert_allclose(euler_from_quat_scalar(*qq), euler_from_quat(qq), atol=1e-15)


def test_wrap_angle_scalar_matches_wrap_angle() -> None:
    for a in [0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 7.0, -7.0, 1e5, -1e-300, 2.5]:
        w = wrap_angle_scalar(a)
        assert -math.pi < w <= math.pi
        assert w == pytest.approx(float(wrap_angle(a)), abs=1e-12)


def test_rotor_target_speed_bounds_and_disarm() -> None:
    c = np.array([np.nan, -0.5, 0.5, 2.0])
    np.testing.assert_array_equal(rotor_target_speed(c, 50.0, 400.0), [50.0, 50.0, 200.0, 400.0])
    np.testing.assert_array_equal(rotor_target_speed(c, 50.0, 400.0, armed=False), [0.0] * 4)
    assert rotor_target_speed_scalar(tuple(c), 50.0, 400.0) == [50.0, 50.0, 200.0, 400.0]
    assert rotor_target_speed_scalar(tuple(c), 50.0, 400.0, armed=False) == [0.0] * 4
    batch = rotor_target_speed(np.full((2, 4), 0.25), 0.0, 400.0, armed=np.array([True, False]))
    np.testing.assert_array_equal(batch, [[100.0] * 4, [0.0] * 4])


def test_rotor_lag_is_exact_first_order() -> None:
    tau, tgt = 0.02, np.full(4, 300.0)
    w = np.zeros(4)
    n = 37
    means = []
    for _ in range(n):
        w, mean = rotor_lag_step(w, tgt, tau, DT)
        means.append(mean[0])
    np.testing.assert_allclose(w, 300.0 * (1.0 - math.exp(-n * DT / tau)), rtol=1e-12)
    # Mean over the last step equals the integral of the exponential over it.
    t0, t1 = (n - 1) * DT, n * DT
    integral = 300.0 * (DT - tau * (math.exp(-t0 / tau) - math.exp(-t1 / tau)))
    assert means[-1] == pytest.approx(integral / DT, rel=1e-12)
    ideal, ideal_mean = rotor_lag_step(np.zeros(4), tgt, 0.0, DT)
    np.testing.assert_array_equal(ideal, tgt)
    np.testing.assert_array_equal(ideal_mean, tgt)


def test_rotor_torques_by_eq4_forward_are_pure_axes() -> None:
    # The commands the SITL tests use: pure roll and pure yaw torque with exact float32 values.
    m = Mixer(0.232, 3.13e-5, 7.5e-7 / 3.13e-5, 0.0, 400.0)
    _, tq = m.forward(np.array([0.625, 0.875, 0.625, 0.125]) * 400.0)
    assert tq[0] > 0 and abs(tq[1]) < 1e-15 and abs(tq[2]) < 1e-15
    _, tq = m.forward(np.array([0.5, 0.625, 0.5, 0.625]) * 400.0)
    assert tq[2] > 0 and abs(tq[0]) < 1e-15 and abs(tq[1]) < 1e-15


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("substeps", [1, 3])
def test_batch_stepper_equals_paper_step_bit_for_bit(signed: bool, substeps: int) -> None:
    """PaperBatchStepper (in place, hoisted constants, the Monte Carlo plant) = paper_step, same bits."""
    from sitl.plant import PaperBatchStepper

    rng = np.random.default_rng(11)
    for n in (1, 2, 9):
        params = PaperPlantParams(rng.uniform(0.005, 0.02, (n, 3)), rng.uniform(0.0, 1e-4, (n, 3)),
                                  rng.uniform(4e-5, 8e-5, n), rng.uniform(0.0, 20.0, n), signed_drag=signed)
        x = np.concatenate([rng.normal(0, 0.5, (n, 3)), rng.normal(0, 3.0, (n, 3))], axis=1)
        stepper = PaperBatchStepper(params, n)
        ang, rates = np.ascontiguousarray(x[:, :3]), np.ascontiguousarray(x[:, 3:])
        ang_out, rates_out = np.empty_like(ang), np.empty_like(rates)
        for k in range(40):
            u = rng.normal(0.0, 0.05, (n, 3))
            if k == 2:
                u[0] = -0.0  # (u + 0)/J: −0 becomes +0, as in paper_rhs
            x = paper_step(x, u, params, 0.002, substeps)
            if k % 2:
                stepper.step(ang, rates, u, 0.002, substeps)  # in place
            else:
                stepper.step(ang, rates, u, 0.002, substeps, ang_out, rates_out)
                ang, ang_out, rates, rates_out = ang_out, ang, rates_out, rates
            assert np.array_equal(x[:, :3], ang) and np.array_equal(x[:, 3:], rates), (n, k)
