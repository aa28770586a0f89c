"""Eq. (4) mixer: effectiveness, round trip, desaturation order, robustness to bad demands."""

from __future__ import annotations

import numpy as np
import pytest

from attctl.core.allocation import Mixer, ScalarMixer, clean_inverse, effectiveness

ARM, C, B = 0.232, 3.13e-5, 7.5e-7 / 3.13e-5  # m, N·s², m
W_MAX = 400.0  # rad/s
T_MAX = C * W_MAX**2  # N per rotor ≈ 5.008


@pytest.fixture(params=[0.0, 100.0], ids=["wmin0", "wmin100"])
def mixer(request) -> Mixer:
    return Mixer(ARM, C, B, request.param, W_MAX)


def _thrusts(m: Mixer, rotor_speed: np.ndarray) -> np.ndarray:
    return m.c * rotor_speed**2


def test_effectiveness_is_eq4() -> None:
    want = np.array([[1, 1, 1, 1], [0, ARM, 0, -ARM], [-ARM, 0, ARM, 0], [-B, B, -B, B]])
    np.testing.assert_array_equal(effectiveness(ARM, B), want)


def test_forward_by_hand() -> None:
    m = Mixer(ARM, C, B, 0.0, W_MAX)
    w = np.array([100.0, 200.0, 300.0, 150.0])
    t = C * w**2
    u1, tq = m.forward(w)
    assert u1 == pytest.approx(t.sum())
    np.testing.assert_allclose(tq, [ARM * (t[1] - t[3]), ARM * (t[2] - t[0]), B * (-t[0] + t[1] - t[2] + t[3])])


def test_pure_roll_moves_rotors_2_and_4(mixer: Mixer) -> None:
    al = mixer.allocate(5.0, np.array([0.1, 0.0, 0.0]))
    t = _thrusts(mixer, al.rotor_speed)
    assert not al.saturated
    assert t[0] == pytest.approx(t[2]) and t[1] > t[0] > t[3]
    assert t[1] - t[3] == pytest.approx(0.1 / ARM)


def test_round_trip_unsaturated(mixer: Mixer) -> None:
    rng = np.random.default_rng(7)
    n = 2000
    thrust = rng.uniform(4.0, 12.0, n)  # N
    torque = rng.uniform(-1, 1, (n, 3)) * [0.1, 0.1, 0.01]  # N·m
    al = mixer.allocate(thrust, torque)
    assert al.rotor_speed.shape == (n, 4)
    assert not al.saturated.any()
    u1, tq = mixer.forward(al.rotor_speed)
    np.testing.assert_allclose(u1, thrust, rtol=1e-9)
    np.testing.assert_allclose(tq, torque, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(al.thrust, thrust, rtol=1e-9)
    np.testing.assert_allclose(al.torque, torque, rtol=1e-7, atol=1e-12)


def _span(m: Mixer) -> float:
    return m.t_max - m.t_min


def test_thrust_given_up_before_torques(mixer: Mixer) -> None:
    torque = np.array([0.2, -0.15, 0.02])
    for thrust in (30.0, 0.0):  # above 4·T_max, and below what the torques need at Ω_min
        al = mixer.allocate(thrust, torque)
        assert al.saturated
        np.testing.assert_allclose(al.torque, torque, rtol=1e-9)  # all three torques kept
        t = _thrusts(mixer, al.rotor_speed)
        if thrust > 4 * T_MAX:
            assert al.thrust < thrust
            assert t.max() == pytest.approx(mixer.t_max)  # as much thrust as the torques leave room for
        else:
            assert al.thrust > thrust
            assert t.min() == pytest.approx(mixer.t_min, abs=1e-12)


def test_yaw_given_up_before_roll_pitch(mixer: Mixer) -> None:
    torque = np.array([0.3, -0.2, 1.0])  # roll/pitch fit; the yaw cannot on top of them
    al = mixer.allocate(5.0, torque)
    assert al.saturated
    np.testing.assert_allclose(al.torque[:2], torque[:2], rtol=1e-9)
    assert 0.0 < al.torque[2] < torque[2]
    t = _thrusts(mixer, al.rotor_speed)
    # Yaw is reduced only as far as needed: the rotor thrusts use the whole range.
    assert t.max() - t.min() == pytest.approx(_span(mixer), rel=1e-9)
    # Negative yaw: same, mirrored.
    al = mixer.allocate(5.0, -torque)
    np.testing.assert_allclose(al.torque[:2], -torque[:2], rtol=1e-9)
    assert -torque[2] < al.torque[2] < 0.0


def test_roll_pitch_scaled_keeping_ratio(mixer: Mixer) -> None:
    for torque in (np.array([5.0, 3.0, 0.0]), np.array([-2.0, 4.0, 0.5]), np.array([0.0, -9.0, -0.5])):
        al = mixer.allocate(5.0, torque)
        assert al.saturated
        rp = al.torque[:2]
        assert np.linalg.norm(rp) < np.linalg.norm(torque[:2])
        # direction of (u2, u3) kept
        assert rp[0] * torque[1] == pytest.approx(rp[1] * torque[0], abs=1e-9)
        assert np.dot(rp, torque[:2]) > 0
        t = _thrusts(mixer, al.rotor_speed)
        assert t.max() - t.min() == pytest.approx(_span(mixer), rel=1e-9)  # full authority used
        # yaw gets at most what is commanded, never the opposite sign beyond the rounding of the
        # forward map: u4 = b·(T2 − T1 − T3 + T4) of four thrusts ≤ T_max cancels to at most
        # 4·b·T_max·2⁻⁵² (≈ 5e-17 N·m here) when no yaw is realised.
        sign_tol = 4 * B * T_MAX * np.finfo(float).eps
        assert abs(al.torque[2]) <= abs(torque[2]) + sign_tol
        assert al.torque[2] * np.sign(torque[2]) >= -sign_tol


def test_max_roll_authority() -> None:
    """Huge roll alone: rotor 2 at Ω_max, rotor 4 at Ω_min → u2 = l (T_max − T_min)."""
    m = Mixer(ARM, C, B, 50.0, W_MAX)
    al = m.allocate(5.0, np.array([100.0, 0.0, 0.0]))
    assert al.rotor_speed[1] == pytest.approx(W_MAX) and al.rotor_speed[3] == pytest.approx(50.0)
    assert al.torque[0] == pytest.approx(ARM * (m.t_max - m.t_min))


def test_bad_demands_stay_finite_and_bounded(mixer: Mixer) -> None:
    rng = np.random.default_rng(3)
    n = 5000
    specials = np.array([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e30, -1e30, 0.0, 5e-324, -5e-324])
    thrust = np.where(rng.random(n) < 0.5, rng.choice(specials, n), rng.normal(0, 1e3, n))
    torque = np.where(rng.random((n, 3)) < 0.5, rng.choice(specials, (n, 3)),
                      rng.normal(0, 1, (n, 3)) * 10.0 ** rng.uniform(-4, 8, (n, 3)))
    al = mixer.allocate(thrust, torque)
    w = al.rotor_speed
    assert np.isfinite(w).all()
    assert (w >= mixer.rotor_speed_min).all() and (w <= mixer.rotor_speed_max).all()
    for arr in (al.thrust, al.torque, al.thrust_cmd, al.torque_cmd):
        assert np.isfinite(arr).all()
    u1, tq = mixer.forward(w)
    np.testing.assert_allclose(u1, al.thrust, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(tq, al.torque, rtol=1e-7, atol=1e-9)
    assert al.saturated.dtype == bool and al.saturated.shape == (n,)
    huge = (np.abs(np.nan_to_num(torque[:, :2], posinf=0, neginf=0)) > 1e3).any(axis=1)
    assert al.saturated[huge].all()


def test_scalar_nan_demand() -> None:
    m = Mixer(ARM, C, B, 0.0, W_MAX)
    al = m.allocate(float("nan"), np.array([np.nan, np.inf, -np.inf]))
    assert np.isfinite(al.rotor_speed).all() and (al.rotor_speed >= 0).all()
    np.testing.assert_array_equal(al.torque_cmd, [0.0, 0.0, 0.0])


@pytest.mark.parametrize("lo, hi", [(-1.0, 100.0), (100.0, 100.0), (200.0, 100.0)])
def test_bad_bounds_rejected(lo: float, hi: float) -> None:
    with pytest.raises(ValueError, match="rotor_speed"):
        Mixer(ARM, C, B, lo, hi)


def test_inverse_has_exact_zeros_where_eq4_has_them() -> None:
    """The roll column has no part on rotors 1 and 3, the pitch column none on rotors 2 and 4: exactly 0,
    not the ~1e-16 a numerical inverse leaves (that noise decided desaturation ties CPU by CPU)."""
    m_inv = clean_inverse(np.linalg.inv(effectiveness(ARM, B)))
    assert m_inv[0, 1] == 0.0 and m_inv[2, 1] == 0.0
    assert m_inv[1, 2] == 0.0 and m_inv[3, 2] == 0.0
    np.testing.assert_allclose(effectiveness(ARM, B) @ m_inv, np.eye(4), atol=1e-12)
    # same spin, same yaw share up to the inverse's rounding: the yaw step takes such pairs as a tie
    assert m_inv[0, 3] == pytest.approx(m_inv[2, 3], rel=1e-12)
    assert m_inv[1, 3] == pytest.approx(m_inv[3, 3], rel=1e-12)


@pytest.mark.parametrize("w_min", [0.0, 100.0])
def test_desaturation_is_continuous_at_the_roll_pitch_boundary(w_min: float) -> None:
    """Demands whose roll/pitch spread fills the thrust range exactly (the tie where the yaw step's room is
    rounding noise): moving the demand by a few ulps, or evaluating it in the scalar instead of the array
    form, moves no rotor thrust by more than 1e-9 × T_max. Before the inverse was cleaned, 6 of 16,000 random
    demands moved a rotor by up to 0.47 % on an AMD EPYC host."""
    mixer, scalar = Mixer(ARM, C, B, w_min, W_MAX), ScalarMixer(ARM, C, B, w_min, W_MAX)
    span = mixer.t_max - mixer.t_min
    rng = np.random.default_rng(5)
    n = 2000
    ang = rng.uniform(-np.pi, np.pi, n)
    # |T1 − T3| and |T2 − T4| are u3/l and u2/l; the spread fills the span when the larger of them equals it
    u_rp = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    u_rp *= (span * ARM / np.abs(u_rp).max(axis=1))[:, None]
    yaw = rng.uniform(-0.02, 0.02, n)
    thrust = rng.uniform(0.0, 4 * mixer.t_max, n)
    base = np.column_stack([u_rp, yaw])
    tol = 1e-9 * mixer.t_max
    ref = _thrusts(mixer, mixer.allocate(thrust, base).rotor_speed)
    for k in (-3, -1, 1, 3):
        moved = base + k * np.spacing(np.abs(base))
        got = _thrusts(mixer, mixer.allocate(thrust, moved).rotor_speed)
        assert np.abs(got - ref).max() <= tol, k
    for i in range(0, n, 7):
        w, *_ = scalar.allocate(float(thrust[i]), tuple(base[i]))
        assert np.abs(C * np.asarray(w) ** 2 - ref[i]).max() <= tol, i
