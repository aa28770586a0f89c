"""attctl's own law SNFTBSC (attctl.core.snftbsc): its shaping, observer, closed loop and certificate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from attctl.core.laws import AttitudeState, LawParams, Reference
from attctl.core.lyapunov import (
    LyapunovMonitor,
    bound_M_smooth,
    k_bar,
    lyapunov_V,
    region_V_from_M,
    smooth_gap_max,
)
from attctl.core.model import Airframe
from attctl.core.reference import paper_trajectory
from attctl.core.registry import LAW_IDS, LAW_NAMES, make_law
from attctl.core.snftbsc import ScalarSNFTBSCLaw, SNFTBSCLaw, smooth_power, smooth_power_scalar
from sitl.experiments import run_paper, simulate_paper
from sitl.plant import PAPER_X0, paper_rhs

AF = Airframe()
A = 1 / 7
EPS = 0.1


def test_registered_as_law_3() -> None:
    assert "snftbsc" in LAW_NAMES and LAW_IDS["snftbsc"] == 3
    assert isinstance(make_law("snftbsc", LawParams(), AF), SNFTBSCLaw)
    assert isinstance(make_law("snftbsc", LawParams(), AF, scalar=True), ScalarSNFTBSCLaw)


def test_regularised_power_is_smooth_odd_and_close_to_sig_far_out() -> None:
    z = np.concatenate([-np.logspace(-9, 1, 400)[::-1], [0.0], np.logspace(-9, 1, 400)])
    phi, dphi = smooth_power(z, A, EPS)
    np.testing.assert_allclose(phi, -smooth_power(-z, A, EPS)[0], rtol=1e-15)  # odd
    assert dphi.max() == pytest.approx(EPS ** (A - 1.0), rel=1e-12)  # the slope is bounded, largest at 0
    assert (dphi > 0).all()  # strictly increasing
    h = 1e-7
    fd = (smooth_power(z + h, A, EPS)[0] - smooth_power(z - h, A, EPS)[0]) / (2 * h)
    np.testing.assert_allclose(dphi, fd, rtol=1e-6, atol=1e-6)  # φ′ is φ's derivative
    far = np.abs(z) > 100 * EPS
    np.testing.assert_allclose(phi[far], np.sign(z[far]) * np.abs(z[far]) ** A, rtol=1e-3)
    for v in (0.0, 1e-300, -0.3, 2.0):
        assert smooth_power_scalar(v, A, EPS) == pytest.approx(tuple(float(x) for x in smooth_power(np.array(v),
                                                                                                    A, EPS)))


def test_smooth_gap_bound_holds() -> None:
    """z φε(z) ≥ |z|^{2s} − ε^{2s} g*(a) for all z: the inequality the certificate rests on."""
    z = np.linspace(0.0, 5.0, 200001)
    s = (1 + A) / 2
    lhs = z * smooth_power(z, A, EPS)[0]
    g = smooth_gap_max(A)
    assert (lhs >= z ** (2 * s) - EPS ** (2 * s) * g - 1e-15).all()
    assert np.min(lhs - (z ** (2 * s) - EPS ** (2 * s) * g)) < 1e-6  # and it is tight (g* is the max)


def test_paper_targets_and_the_paper_laws_unchanged() -> None:
    doc, runs = run_paper(LawParams(), AF, 1e-3, 10.0, extended=True)
    assert doc["extended"] == ["snftbsc"] and all(doc["claims_extended"].values()), doc["claims_extended"]
    plain, _ = run_paper(LawParams(), AF, 1e-3, 10.0)
    for law in ("cbsc", "sftbsc", "nftbsc"):
        assert doc["laws"][law] == plain["laws"][law]
    assert doc["claims"] == plain["claims"] and doc["lyapunov"] == plain["lyapunov"]
    m, c, n = doc["laws"]["snftbsc"], doc["laws"]["cbsc"], doc["laws"]["nftbsc"]
    for ch in ("roll", "pitch", "yaw"):
        assert m[ch]["du_peak"] <= 10 * c[ch]["du_peak"]
        assert m[ch]["settle_time_s"] <= 1.1 * n[ch]["settle_time_s"]
        assert m[ch]["final_error"] <= 0.5 * n[ch]["final_error"]


def test_lyapunov_inequality_along_the_exact_model_loop() -> None:
    """V̇ ≤ −k̄ V^s + M_ε at every step (V̇ from the plant's true derivative; the observer starts at d̂ = 0
    and the model is exact, so d̂ stays ~0 and the bound of the module docstring applies)."""
    p = LawParams()
    run = simulate_paper("snftbsc", p, AF, 1e-3, 10.0)
    s = p.s
    M = bound_M_smooth(p.k1, p.k2, s, p.smooth_eps)
    kb = k_bar(p.k1, p.k2, s)
    from sitl.experiments import plant_params

    plant = plant_params(AF)
    worst = -np.inf
    for k in range(0, len(run.t), 7):
        x, u = run.x[k], run.u[k]
        xd = paper_rhs(x, u, plant)
        z1, z2 = run.z1[k], run.z2[k]
        # V̇ = z1 ż1 + z2 ż2, ż1 = ω − ξ̇_d, ż2 = ω̇ − α̇ (α̇ by differencing z2 + ω in time is noisy: use the law)
        zd1 = x[3:] - run.ref_rate[k]
        phi, dphi = smooth_power(z1, p.a, p.smooth_eps)
        adot = paper_trajectory(run.t[k])[2] - p.k1 * dphi * zd1
        zd2 = xd[3:] - adot
        vdot = z1 * zd1 + z2 * zd2
        V = lyapunov_V(z1, z2)
        worst = max(worst, float(np.max(vdot - (-kb * V ** s + M))))
    assert worst <= 1e-6, worst


def _closed_loop(law: str, disturbance: np.ndarray, seconds: float = 8.0, dt: float = 1e-3) -> np.ndarray:
    """Level hold on the paper plant with a constant external torque (N·m); returns |z1| over the last second."""
    from sitl.experiments import plant_params
    from sitl.plant import paper_step

    ctl = make_law(law, LawParams(), AF)
    plant = plant_params(AF)
    x = np.array([0.1, -0.1, 0.2, 0.0, 0.0, 0.0])
    zero = np.zeros(3)
    tail = []
    n = int(seconds / dt)
    for k in range(n):
        u, z1, _ = ctl.step(k * dt, AttitudeState(x[:3], x[3:]), Reference(zero, zero, zero))
        x = paper_step(x, u, plant, dt, disturbance=disturbance)
        if k * dt > seconds - 1.0:
            tail.append(np.abs(z1))
    return np.max(tail, axis=0)


def test_observer_rejects_a_constant_disturbance_the_paper_law_cannot() -> None:
    d = np.array([0.004, -0.003, 0.002])  # N·m: ~1 rad/s² on each axis
    own = _closed_loop("snftbsc", d)
    paper = _closed_loop("nftbsc", d)
    assert own.max() < 1e-4, own
    assert (paper > 10 * own).all(), (paper, own)


def test_observer_bookkeeping() -> None:
    law = ScalarSNFTBSCLaw(LawParams(), AF)
    st, ref = AttitudeState((0.1, 0.0, 0.0), (0.0, 0.0, 0.0)), Reference((0.0,) * 3, (0.0,) * 3, (0.0,) * 3)
    u0 = law.step(0.0, st, ref).torque
    assert law.d_hat == [0.0, 0.0, 0.0] and law.w_hat == [0.0, 0.0, 0.0]
    moved = AttitudeState((0.1, 0.0, 0.0), (0.05, 0.0, 0.0))
    law.step(0.001, moved, ref)
    d1 = list(law.d_hat)
    law.step(0.001, moved, ref)  # a repeated state (same control time): the observer does not advance
    assert law.d_hat == d1 and d1[0] != 0.0
    law.step(0.002, AttitudeState((0.1, 0.0, 0.0), (math.nan, 0.0, 0.0)), ref)  # non-finite: restarts
    assert law.d_hat[0] == 0.0
    law.reset()
    assert law.step(0.0, st, ref).torque == u0  # reset: as new
    off = ScalarSNFTBSCLaw(LawParams(observer_bw=0.0), AF)
    off.step(0.0, st, ref)
    off.step(0.001, moved, ref)
    assert off.d_hat == [0.0, 0.0, 0.0]


def test_live_monitor_enters_reports_once_and_resets() -> None:
    p = LawParams()
    M = bound_M_smooth(p.k1, p.k2, p.s, p.smooth_eps)
    mon = LyapunovMonitor(M, p.k1, p.k2, p.s)
    assert mon.V_region == pytest.approx(region_V_from_M(M, p.k1, p.k2, p.s))
    big, small = (0.5, 0.5, 0.5), (0.01, 0.01, 0.01)
    first = mon.update(1.0, big, big)
    assert first.in_region == (False, False, False) and first.t_entry_s == (None, None, None)
    assert all(b > 0 for b in first.T_s_bound)
    inside = mon.update(2.5, small, small)
    assert inside.in_region == (True, True, True) and inside.t_entry_s == (1.5, 1.5, 1.5)
    out = mon.update(3.0, (0.5, 0.01, 0.01), small)
    assert out.left == (0,) and out.in_region == (False, True, True)
    mon.update(3.1, small, small)
    assert mon.update(3.2, (0.5, 0.01, 0.01), small).left == ()  # once per axis until reset
    mon.reset()
    assert mon.update(4.0, small, small).t_entry_s == (0.0, 0.0, 0.0)


def test_paper_x0_gives_a_finite_certificate() -> None:
    run = simulate_paper("snftbsc", LawParams(), AF, 1e-3, 2.0, x0=PAPER_X0)
    assert np.isfinite(run.u).all() and np.isfinite(run.z1).all()
