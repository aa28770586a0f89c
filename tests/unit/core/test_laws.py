"""Control laws (eqs. 9–16, 24–25): hand-derived torques, analytic α̇, the NFTBSC / SFTBSC singularity.

The expected values are written out here with scalar `math`, from NOTES.md, not by
calling the attctl code under test.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from attctl.core.laws import PAPER_LAWS, AttitudeState, LawParams, Reference, law_torque, parse_exponent
from attctl.core.model import Airframe, lumped_dynamics
from attctl.core.reference import paper_trajectory
from attctl.core.registry import make_law
from attctl.core.shaping import shaping

# Section IV values, spelled out (not read from attctl).
JXX, JYY, JZZ = 3.83e-3, 3.67e-3, 7.32e-3  # kg·m²
K4, K5, K6 = 5.567e-4, 5.567e-4, 6.354e-4  # N·m·s²
JR, OMEGA_R = 6e-5, 10.0  # kg·m², rad/s
INERTIA = np.array([JXX, JYY, JZZ])
DRAG = np.array([K4, K5, K6])


def _sig(z: float, a: float) -> float:
    """sign(z)|z|^a, the real odd root."""
    return math.copysign(abs(z) ** a, z) if z != 0.0 else 0.0


def _wrap(z: float) -> float:
    """z wrapped to (−π, π] (math.remainder gives [−π, π]; −π maps to π)."""
    w = math.remainder(z, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def hand_torque(law: str, ang, rate, ref, ref_rate, ref_acc, k1=2.0, k2=2.0, a=1 / 7, width=0.1,
                jr=JR, omega_r=OMEGA_R) -> list[float]:
    """u = J(−f + α̇ + v) per channel, written out from eqs. (1)–(3), (9)–(16) and NOTES.md."""
    p, q, r = rate
    f = [
        (q * r * (JYY - JZZ) - K4 * p * p - jr * q * omega_r) / JXX,  # f_φ
        (p * r * (JZZ - JXX) - K5 * q * q + jr * p * omega_r) / JYY,  # f_θ: note + Jr p Ω_r
        (p * q * (JXX - JYY) - K6 * r * r) / JZZ,  # f_ψ
    ]
    out = []
    for i, j in enumerate((JXX, JYY, JZZ)):
        z1 = _wrap(ang[i] - ref[i])
        if law == "cbsc":
            phi, dphi = z1, 1.0
        elif law == "sftbsc":
            phi, dphi = _sig(z1, a), a * abs(z1) ** (a - 1.0)
        else:
            e = math.exp(-((z1 / width) ** 2))
            phi = _sig(z1, a) * (1.0 - e)
            dphi = a * abs(z1) ** (a - 1.0) * (1.0 - e) + _sig(z1, a) * (2.0 * z1 / width**2) * e
        alpha = ref_rate[i] - k1 * phi
        z2 = rate[i] - alpha
        alpha_dot = ref_acc[i] - k1 * dphi * (rate[i] - ref_rate[i])
        v = -z1 - k2 * (z2 if law == "cbsc" else _sig(z2, a))
        out.append(j * (-f[i] + alpha_dot + v))
    return out


def torque(law: str, ang, rate, ref, ref_rate, ref_acc, params: LawParams | None = None, jr=JR,
           omega_r=OMEGA_R) -> np.ndarray:
    params = LawParams() if params is None else params
    u, _, _ = law_torque(law, np.array(ang, float), np.array(rate, float), np.array(ref, float),
                         np.array(ref_rate, float), np.array(ref_acc, float), params, INERTIA, DRAG, jr, omega_r)
    return u


STATES = [
    # angles (rad), rates (rad/s), ref, ref rate, ref acc
    ((0.3, -0.2, 0.5), (0.4, -1.1, 0.7), (0.1, 0.05, -0.2), (0.2, 0.3, -0.1), (-0.5, 0.4, 0.2)),
    ((-0.39, 0.25, 0.3), (0.48, 1.0, 0.1), (1.0, 0.0, 1.0), (2.0, 0.24, 0.1), (-4.0, 0.0, -1.0)),
    ((0.0123, -0.0071, 0.02), (-3.0, 2.5, -4.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    # across ±π: z1 = 3.0 − (−3.0) wraps to 6 − 2π ≈ −0.283 rad
    ((3.0, -3.1, 2.9), (0.1, -0.2, 0.3), (-3.0, 3.1, -2.9), (0.0, 0.1, -0.1), (1.0, -1.0, 0.5)),
]


@pytest.mark.parametrize("law", PAPER_LAWS)
@pytest.mark.parametrize("state", STATES)
def test_torque_matches_hand_derivation(law: str, state) -> None:
    got = torque(law, *state)
    want = hand_torque(law, *state)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("law", PAPER_LAWS)
def test_torque_hand_derivation_other_gains(law: str) -> None:
    params = LawParams(k1=3.5, k2=0.7, exponent=Fraction(3, 5), smoothing_width=0.25)
    state = STATES[1]
    got = torque(law, *state, params=params, jr=2e-4, omega_r=-35.0)
    want = hand_torque(law, *state, k1=3.5, k2=0.7, a=0.6, width=0.25, jr=2e-4, omega_r=-35.0)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


def test_cbsc_literal_value() -> None:
    """At rest, z1 = 0.1 rad on roll only: α = −0.2, z2 = 0.2, v = −0.1 − 0.4 → u2 = −0.5·Jxx."""
    u = torque("cbsc", (0.1, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    np.testing.assert_allclose(u, [-0.5 * 3.83e-3, 0.0, 0.0], atol=1e-18)


@pytest.mark.parametrize("law", PAPER_LAWS)
def test_lumped_dynamics_signs_in_torque(law: str) -> None:
    """On the reference (z1 = z2 = 0) u = J(−f + ξ̈_d): the torque cancels f_ξ term by term.

    p = 1 only: f_φ = −k4/Jxx, f_θ = +Jr Ω_r / Jyy  → u2 = k4, u3 = −Jr Ω_r = −6e-4, u4 = 0.
    q = 1 only: f_φ = −Jr Ω_r / Jxx, f_θ = −k5/Jyy  → u2 = +6e-4, u3 = k5, u4 = 0.
    r = 1 only: f_ψ = −k6/Jzz                        → u4 = k6.
    """
    zero = (0.0, 0.0, 0.0)
    cases = {
        (1.0, 0.0, 0.0): (5.567e-4, -6e-4, 0.0),
        (0.0, 1.0, 0.0): (6e-4, 5.567e-4, 0.0),
        (0.0, 0.0, 1.0): (0.0, 0.0, 6.354e-4),
    }
    for rate, want in cases.items():
        u = torque(law, zero, rate, zero, rate, zero)
        np.testing.assert_allclose(u, want, rtol=1e-12, atol=1e-18)
    # Gyroscopic coupling q·r (Jyy − Jzz) on roll, p·r (Jzz − Jxx) on pitch, p·q (Jxx − Jyy) on yaw.
    rate = (0.5, -2.0, 3.0)
    u = torque(law, zero, rate, zero, rate, zero, jr=0.0)
    want = (-(-2.0 * 3.0 * (JYY - JZZ)) + K4 * 0.25, -(0.5 * 3.0 * (JZZ - JXX)) + K5 * 4.0,
            -(0.5 * -2.0 * (JXX - JYY)) + K6 * 9.0)
    np.testing.assert_allclose(u, want, rtol=1e-12)


def test_sig_is_odd_real_root() -> None:
    """SFTBSC on roll at rest: v uses sig(z2)^a with the sign kept (−0.5^(1/7), not NaN)."""
    params = LawParams()
    for z in (0.05, -0.05):
        u = torque("sftbsc", (z, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), params)
        z2 = 2.0 * _sig(z, 1 / 7)  # ω − α = 0 + k1 sig(z1)^a
        want = JXX * (-z - 2.0 * _sig(z2, 1 / 7))
        assert math.isfinite(u[0])
        assert u[0] == pytest.approx(want, rel=1e-12)
        assert math.copysign(1.0, u[0]) == -math.copysign(1.0, z)


def test_batch_equals_rows() -> None:
    rng = np.random.default_rng(1)
    n = 64
    ang, rate = rng.uniform(-3, 3, (n, 3)), rng.uniform(-5, 5, (n, 3))
    ref, rr, ra = rng.uniform(-3, 3, (n, 3)), rng.uniform(-2, 2, (n, 3)), rng.uniform(-5, 5, (n, 3))
    for law in PAPER_LAWS:
        ub, z1b, z2b = law_torque(law, ang, rate, ref, rr, ra, LawParams(), INERTIA, DRAG, JR, OMEGA_R)
        assert ub.shape == (n, 3)
        for k in range(0, n, 7):
            np.testing.assert_allclose(ub[k], hand_torque(law, ang[k], rate[k], ref[k], rr[k], ra[k]),
                                       rtol=1e-10, atol=1e-14)


def test_registry_and_step() -> None:
    af = Airframe(inertia=(JXX, JYY, JZZ), drag=(K4, K5, K6), rotor_inertia=JR, residual_rotor_speed=OMEGA_R)
    s = STATES[0]
    for name in PAPER_LAWS:
        law = make_law(name, LawParams(), af)
        law.reset()
        out = law.step(1.25, AttitudeState(np.array(s[0]), np.array(s[1])), Reference(*(np.array(v) for v in s[2:])))
        np.testing.assert_allclose(out.torque, hand_torque(name, *s), rtol=1e-12)
        np.testing.assert_allclose(out.z1, np.array(s[0]) - np.array(s[2]), rtol=1e-12)
    with pytest.raises(KeyError, match="pid"):
        make_law("pid", LawParams(), af)


# ---------------------------------------------------------------------------
# α̇: analytic vs central finite difference along a smooth trajectory
# ---------------------------------------------------------------------------


def _alpha_dot_from_torque(law: str, ang, rate, ref, rr, ra, params: LawParams) -> np.ndarray:
    """Invert eq. (14): α̇ = u/J + f + z1 + k2 ψ(z2) — the α̇ the law actually used."""
    u, z1, z2 = law_torque(law, ang, rate, ref, rr, ra, params, INERTIA, DRAG, JR, OMEGA_R)
    f = lumped_dynamics(rate, INERTIA, DRAG, JR, OMEGA_R)
    psi = z2 if law == "cbsc" else np.sign(z2) * np.abs(z2) ** params.a
    return u / INERTIA + f + z1 + params.k2 * psi


@pytest.mark.parametrize("law", PAPER_LAWS)
def test_alpha_dot_matches_finite_difference(law: str) -> None:
    params = LawParams()
    offset = np.array([0.4, -0.35, 0.3])  # keeps z1 in [0.2, 0.6], [−0.55, −0.15], [0.1, 0.5]

    def state(t: np.ndarray):
        ref, rr, ra, _ = paper_trajectory(t)
        wig = 0.2 * np.sin(1.3 * t)[..., None]
        wig_dot = 0.26 * np.cos(1.3 * t)[..., None]
        return ref + offset + wig, rr + wig_dot, ref, rr, ra

    def alpha(t: np.ndarray) -> np.ndarray:
        ang, _, ref, rr, _ = state(t)
        phi, _ = shaping(law, ang - ref, params.a, params.smoothing_width)
        return rr - params.k1 * phi  # eq. (11)

    ts = np.linspace(0.5, 6.0, 23)
    h = 1e-5
    fd = (alpha(ts + h) - alpha(ts - h)) / (2 * h)
    analytic = _alpha_dot_from_torque(law, *state(ts), params)
    np.testing.assert_allclose(analytic, fd, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("law", PAPER_LAWS)
def test_shaping_derivative_matches_finite_difference(law: str) -> None:
    a, width = 3 / 7, 0.2
    z = np.concatenate([np.linspace(-2.5, -0.02, 40), np.linspace(0.02, 2.5, 40)])
    h = 1e-7
    fd = (shaping(law, z + h, a, width)[0] - shaping(law, z - h, a, width)[0]) / (2 * h)
    np.testing.assert_allclose(shaping(law, z, a, width)[1], fd, rtol=1e-5, atol=1e-7)


ZS = [10.0 ** -e for e in range(3, 13)]


def test_nftbsc_phi_prime_finite_and_vanishing() -> None:
    a, width = 1 / 7, 0.1
    for sign in (1.0, -1.0):
        z = sign * np.array(ZS)
        _, dphi = shaping("nftbsc", z, a, width)
        assert np.isfinite(dphi).all()
        assert (dphi >= 0).all()
        assert (np.diff(dphi) < 0).all(), "φ′ must shrink as |z1| → 0"
        # Near 0, φ′ ≈ (a + 2)|z|^(a+1)/l² → 0; check against that closed form.
        np.testing.assert_allclose(dphi[-4:], (a + 2) * np.abs(z[-4:]) ** (a + 1) / width**2, rtol=1e-6)
        assert dphi[-1] < 1e-10
    _, d0 = shaping("nftbsc", np.array([0.0, -0.0]), a, width)
    assert (d0 == 0.0).all()


def test_sftbsc_phi_prime_unbounded() -> None:
    a = 1 / 7
    for sign in (1.0, -1.0):
        _, dphi = shaping("sftbsc", sign * np.array(ZS), a, 0.1)
        assert np.isfinite(dphi).all()
        assert (np.diff(dphi) > 0).all(), "φ′ must grow as |z1| → 0"
        np.testing.assert_allclose(dphi, a * np.array(ZS) ** (a - 1), rtol=1e-12)
        assert dphi[-1] > 1e9
    _, d0 = shaping("sftbsc", np.array([0.0]), a, 0.1)
    assert np.isfinite(d0).all() and d0[0] > 1e11  # floored, still showing the singularity


def test_alpha_dot_near_zero_through_the_law() -> None:
    """With ż1 = 0.5 rad/s, NFTBSC's α̇ → ξ̈_d as z1 → 0 while SFTBSC's blows up."""
    params = LawParams()
    ref, rr, ra = np.zeros(3), np.zeros(3), np.full(3, 0.3)
    prev_n = prev_s = None
    for z in ZS:
        for sign in (1.0, -1.0):
            ang = np.full(3, sign * z)
            rate = rr + 0.5
            ad_n = _alpha_dot_from_torque("nftbsc", ang, rate, ref, rr, ra, params)
            ad_s = _alpha_dot_from_torque("sftbsc", ang, rate, ref, rr, ra, params)
            assert np.isfinite(ad_n).all() and np.isfinite(ad_s).all()
        dev_n, dev_s = abs(ad_n[0] - 0.3), abs(ad_s[0] - 0.3)
        if prev_n is not None:
            assert dev_n < prev_n and dev_s > prev_s
        prev_n, prev_s = dev_n, dev_s
    assert prev_n < 1e-9 and prev_s > 1e9


# ---------------------------------------------------------------------------
# The exponent a = 2s − 1
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("value, want", [("1/7", Fraction(1, 7)), (" 3/5 ", Fraction(3, 5)),
                                         (Fraction(5, 7), Fraction(5, 7)), (0.2, Fraction(1, 5)),
                                         (1 / 7, Fraction(1, 7)), ("97/99", Fraction(97, 99))])
def test_parse_exponent_accepts_odd_ratios(value, want) -> None:
    assert parse_exponent(value) == want


@pytest.mark.parametrize("value", ["2/7", "1/2", "7/5", "1", "0", "-1/7", "1/0", "abc", "", True, 0.5,
                                   float("nan"), float("inf"), 1, None, [1, 7]])
def test_parse_exponent_rejects(value) -> None:
    with pytest.raises(ValueError):
        parse_exponent(value)
