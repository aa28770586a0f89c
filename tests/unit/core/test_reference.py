"""References: the section IV trajectories (with three derivatives) and the setpoint filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from attctl.core.angles import wrap_angle
from attctl.core.reference import FilterParams, SetpointFilter, level_reference, paper_reference, paper_trajectory


def test_paper_trajectory_by_hand() -> None:
    for t in (0.0, 0.7, 2.5, 9.99):
        ang, rate, acc, jerk = paper_trajectory(t)
        s, c = math.sin(t), math.cos(t)
        np.testing.assert_allclose(ang, [2 * s + math.cos(2 * t), 0.3 * math.sin(0.8 * t), 0.1 * s + c])
        np.testing.assert_allclose(rate, [2 * c - 2 * math.sin(2 * t), 0.24 * math.cos(0.8 * t), 0.1 * c - s])
        np.testing.assert_allclose(acc, [-2 * s - 4 * math.cos(2 * t), -0.192 * math.sin(0.8 * t), -0.1 * s - c],
                                   atol=1e-15)
        np.testing.assert_allclose(jerk, [-2 * c + 8 * math.sin(2 * t), -0.1536 * math.cos(0.8 * t), -0.1 * c + s],
                                   atol=1e-15)
    ang, rate, _, _ = paper_trajectory(0.0)
    np.testing.assert_allclose(ang, [1.0, 0.0, 1.0])
    np.testing.assert_allclose(rate, [2.0, 0.24, 0.1])


def test_paper_trajectory_derivatives_by_finite_difference() -> None:
    t = np.linspace(0.0, 10.0, 101)
    h = 1e-5
    plus, minus = paper_trajectory(t + h), paper_trajectory(t - h)
    here = paper_trajectory(t)
    for k in range(3):
        fd = (plus[k] - minus[k]) / (2 * h)
        np.testing.assert_allclose(here[k + 1], fd, atol=1e-8)


def test_paper_trajectory_shapes_and_range() -> None:
    t = np.arange(10001) * 1e-3
    out = paper_trajectory(t)
    assert all(a.shape == (10001, 3) for a in out)
    assert all(a.shape == (3,) for a in paper_trajectory(1.0))
    # φ_d reaches about −3 rad, close to ±π (NOTES.md): the reason errors are wrapped.
    assert out[0][:, 0].min() == pytest.approx(-3.0, abs=1e-3)
    ref = paper_reference(1.0)
    np.testing.assert_array_equal(ref.angle, wrap_angle(paper_trajectory(1.0)[0]))
    np.testing.assert_array_equal(ref.accel, paper_trajectory(1.0)[2])
    lv = level_reference(0.5)
    np.testing.assert_array_equal(lv.angle, [0.0, 0.0, 0.5])
    assert not lv.rate.any() and not lv.accel.any()


def test_wrap_angle() -> None:
    x = np.array([0.0, math.pi, -math.pi, 3 * math.pi, 6.0, -6.0, 1e-3, 2 * math.pi])
    w = wrap_angle(x)
    assert ((w > -math.pi) & (w <= math.pi)).all()
    np.testing.assert_allclose(np.cos(w), np.cos(x), atol=1e-12)
    assert w[1] == pytest.approx(math.pi) and w[2] == pytest.approx(math.pi)
    assert w[4] == pytest.approx(6.0 - 2 * math.pi)


def _fly(filt: SetpointFilter, target, seconds: float, dt: float = 1e-3):
    refs = [filt.update(dt, np.asarray(target, float)) for _ in range(int(round(seconds / dt)))]
    return (np.array([r.angle for r in refs]), np.array([r.rate for r in refs]),
            np.array([r.accel for r in refs]))


def test_setpoint_filter_step_is_smooth_and_limited() -> None:
    p = FilterParams(bandwidth=8.0, rate_limit=2.0, accel_limit=20.0)
    f = SetpointFilter(p)
    ang, rate, acc = _fly(f, [0.5, -0.3, 1.5], 4.0)
    assert np.isfinite(ang).all() and np.isfinite(rate).all() and np.isfinite(acc).all()
    np.testing.assert_allclose(ang[-1], [0.5, -0.3, 1.5], atol=1e-3)
    np.testing.assert_allclose(rate[-1], 0.0, atol=1e-2)
    assert (np.abs(rate) <= 2.0 + 1e-12).all() and (np.abs(acc) <= 20.0 + 1e-12).all()
    assert np.abs(rate[:, 2]).max() == pytest.approx(2.0, rel=2e-2)  # the 1.5 rad yaw step meets the rate limit
    # ξ̇_d is the derivative of ξ_d and ξ̈_d that of ξ̇_d (to the integration step).
    np.testing.assert_allclose(np.diff(ang, axis=0) / 1e-3, rate[1:], atol=1e-9)
    np.testing.assert_allclose(np.diff(rate, axis=0) / 1e-3, acc[1:], atol=1e-6)
    # ξ̈_d is continuous (no jump when the rate limit is met): small step-to-step change at 1 kHz
    assert np.abs(np.diff(acc, axis=0)).max() < 1.0


def test_setpoint_filter_takes_the_short_way_across_pi() -> None:
    f = SetpointFilter(FilterParams(), initial=np.array([0.0, 0.0, 3.0]))
    ang, rate, _ = _fly(f, [0.0, 0.0, -3.0], 3.0)
    assert (rate[:, 2] >= -1e-12).all()  # +0.283 rad through +π, not −6 rad the long way
    assert ((ang > -math.pi) & (ang <= math.pi)).all()
    assert abs(wrap_angle(ang[-1, 2] + 3.0)) < 1e-3


def test_setpoint_filter_stable_at_coarse_steps_and_reset() -> None:
    f = SetpointFilter(FilterParams(bandwidth=100.0, rate_limit=50.0, accel_limit=1000.0))
    ang, rate, acc = _fly(f, [0.2, 0.2, 0.2], 2.0, dt=0.05)
    assert np.isfinite(acc).all()
    np.testing.assert_allclose(ang[-1], 0.2, atol=1e-6)
    f.reset(np.array([0.1, 0.2, 0.3]))
    np.testing.assert_array_equal(f.angle, [0.1, 0.2, 0.3])
    assert not f.rate.any() and not f.accel.any()
    # feed-forward rate is clamped to the limit
    f = SetpointFilter(FilterParams(rate_limit=1.0))
    r = f.update(0.01, np.zeros(3), target_rate=np.array([100.0, -100.0, 0.0]))
    assert (np.abs(r.rate) <= 1.0).all()
