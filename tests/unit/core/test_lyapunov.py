"""Lyapunov quantities (eqs. 17–19, Lemmas 1–2) and the closed loop from the paper's x(0).

V̇ is evaluated from the true closed-loop derivatives at each control sample
(ż1 = ω − ξ̇_d, ż2 = ω̇ − α̇ with ω̇ from the plant's right-hand side under the
applied torque), not by re-evaluating eq. (18).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from attctl.core.laws import PAPER_LAWS, LawParams
from attctl.core.lyapunov import (
    V_dot_bound,
    bound_M,
    k_bar,
    lyapunov_V,
    lyapunov_V_dot,
    region_V,
    settle_bound,
)
from attctl.core.model import Airframe
from attctl.core.reference import paper_trajectory
from attctl.core.shaping import shaping
from sitl.experiments import OfflineRun, plant_params, simulate_paper
from sitl.plant import PAPER_X0, paper_rhs

PARAMS = LawParams()  # k1 = k2 = 2, a = 1/7, l = 0.1 (section IV)
AIRFRAME = Airframe()


@pytest.fixture(scope="module")
def runs() -> dict[str, OfflineRun]:
    return {law: simulate_paper(law, PARAMS, AIRFRAME, dt=1e-3, duration=10.0) for law in PAPER_LAWS}


# ---------------------------------------------------------------------------
# Closed-form quantities
# ---------------------------------------------------------------------------


def test_M_is_the_maximum() -> None:
    for k1, s, width in [(2.0, 4 / 7, 0.1), (3.0, 0.8, 0.5), (0.5, 0.55, 2.0)]:
        z = np.linspace(0.0, 10 * width, 400001)
        brute = np.max(k1 * z ** (2 * s) * np.exp(-((z / width) ** 2)))
        assert bound_M(k1, s, width) == pytest.approx(brute, rel=1e-8)
        assert bound_M(k1, s, width) == pytest.approx(k1 * (s * width**2) ** s * math.exp(-s), rel=1e-14)


def test_paper_values() -> None:
    s = 4 / 7  # 2s − 1 = 1/7
    assert PARAMS.s == pytest.approx(s)
    M = 2.0 * (s * 0.01) ** s * math.exp(-s)
    kb = 2.0**s * 2.0
    assert bound_M(2.0, s, 0.1) == pytest.approx(M, rel=1e-14)
    assert k_bar(2.0, 2.0, s) == pytest.approx(kb, rel=1e-14)
    assert k_bar(2.0, 0.7, s) == pytest.approx(2.0**s * 0.7, rel=1e-14)
    # Lemma 2: region V^s ≤ M / ((1 − θ) k̄); settle T_s ≤ V0^(1−s) / (k̄ θ (1 − s))
    for theta in (0.2, 0.5, 0.9):
        rv = region_V(2.0, 2.0, s, 0.1, theta)
        assert rv**s == pytest.approx(M / ((1 - theta) * kb), rel=1e-12)
        assert settle_bound(3.0, 2.0, 2.0, s, theta) == pytest.approx(3.0 ** (1 - s) / (kb * theta * (1 - s)))
    for bad in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="theta"):
            region_V(2.0, 2.0, s, 0.1, bad)
        with pytest.raises(ValueError, match="theta"):
            settle_bound(1.0, 2.0, 2.0, s, bad)


def test_lemma1_inequality_on_a_grid() -> None:
    """−k1|z1|^{2s}(1 − e) − k2|z2|^{2s} ≤ −k̄ V^s + M for every (z1, z2): eq. (18) ⇒ (19)."""
    z1, z2 = np.meshgrid(np.linspace(-3, 3, 601), np.linspace(-3, 3, 601))
    for k1, k2, s, width in [(2.0, 2.0, 4 / 7, 0.1), (1.0, 5.0, 0.8, 0.4), (7.0, 0.3, 0.6, 1.0)]:
        vd = lyapunov_V_dot(z1, z2, k1, k2, s, width)
        bound = V_dot_bound(lyapunov_V(z1, z2), k1, k2, s, width)
        assert (vd <= bound + 1e-12).all()


# ---------------------------------------------------------------------------
# Closed loop from x(0)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("law", PAPER_LAWS)
def test_every_law_converges(runs, law: str) -> None:
    run = runs[law]
    np.testing.assert_allclose(run.x[0], PAPER_X0)
    assert np.isfinite(run.x).all() and np.isfinite(run.u).all()
    z0 = np.abs(run.z1[0])
    assert (z0 > 0.2).all()  # it starts well away from the reference ...
    res = run.metrics.result()
    assert (res["final_error"] < 5e-3).all(), res["final_error"]  # ... and ends on it
    last = run.t >= 8.0
    np.testing.assert_allclose(res["final_error"], np.abs(run.z1[last]).max(axis=0))
    assert np.isfinite(res["settle_time_s"]).all() and (res["settle_time_s"] < 5.0).all()


def _closed_loop_V_dot(run: OfflineRun) -> tuple[np.ndarray, np.ndarray]:
    """(V, V̇) per sample and channel from the true derivatives of z1, z2."""
    _, ref_rate, ref_acc, _ = paper_trajectory(run.t)
    omega = run.x[:, 3:]
    z1 = run.z1
    _, dphi = shaping("nftbsc", z1, PARAMS.a, PARAMS.smoothing_width)
    alpha = ref_rate - PARAMS.k1 * shaping("nftbsc", z1, PARAMS.a, PARAMS.smoothing_width)[0]
    z2 = omega - alpha
    np.testing.assert_allclose(z2, run.z2, atol=1e-12)
    z1_dot = omega - ref_rate
    alpha_dot = ref_acc - PARAMS.k1 * dphi * z1_dot
    omega_dot = paper_rhs(run.x, run.u, plant_params(AIRFRAME))[:, 3:]  # eq. (8) with the applied torque
    z2_dot = omega_dot - alpha_dot
    return lyapunov_V(z1, z2), z1 * z1_dot + z2 * z2_dot


def test_V_dot_bound_holds_along_nftbsc(runs) -> None:
    run = runs["nftbsc"]
    V, V_dot = _closed_loop_V_dot(run)
    s, width = PARAMS.s, PARAMS.smoothing_width
    bound = V_dot_bound(V, PARAMS.k1, PARAMS.k2, s, width)
    slack = 1e-9 * (1.0 + np.abs(bound))
    bad = V_dot > bound + slack
    assert not bad.any(), f"V̇ > −k̄V^s + M at {bad.sum()} samples, first t = {run.t[bad.any(axis=1)][0]}"
    # The true V̇ is eq. (18) at the sampling instants (the torque is computed from that state).
    np.testing.assert_allclose(V_dot, lyapunov_V_dot(run.z1, run.z2, PARAMS.k1, PARAMS.k2, s, width),
                               atol=1e-9)
    assert (V_dot < 0).mean() > 0.5


def test_nftbsc_reaches_lemma2_region_within_bound(runs) -> None:
    run = runs["nftbsc"]
    V, _ = _closed_loop_V_dot(run)
    s = PARAMS.s
    rv = region_V(PARAMS.k1, PARAMS.k2, s, PARAMS.smoothing_width, 0.5)
    for i in range(3):
        outside = np.nonzero(V[:, i] > rv)[0]
        assert len(outside) and outside[-1] < len(V) - 1, "must start outside and end inside the region"
        t_enter = run.t[outside[-1] + 1]
        assert t_enter <= settle_bound(float(V[0, i]), PARAMS.k1, PARAMS.k2, s, 0.5)


def test_sftbsc_peaks_and_nftbsc_smooth(runs) -> None:
    """Section IV's claims on the inputs: SFTBSC has sharp peaks, NFTBSC's inputs stay small."""
    pk = {law: runs[law].metrics.result()["u_peak"] for law in PAPER_LAWS}
    assert (pk["sftbsc"] > 5 * pk["nftbsc"]).all()
    du = {law: runs[law].metrics.result()["du_peak"] for law in PAPER_LAWS}
    assert (du["sftbsc"] > 10 * du["nftbsc"]).all()
