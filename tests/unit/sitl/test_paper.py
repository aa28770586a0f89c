"""`attctl paper` end to end (real subprocess) and the metrics definitions of the issue."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from attctl.core.laws import LawParams
from attctl.core.metrics import MetricsAccumulator, metrics_from_arrays
from attctl.core.model import Airframe
from sitl.experiments import simulate_paper

ROOT = Path(__file__).resolve().parents[3]
ATTCTL = ROOT / ".venv" / "bin" / "attctl"
LAWS = {"cbsc", "sftbsc", "nftbsc"}
AXES = {"roll", "pitch", "yaw"}
METRICS = {"settle_time_s", "iae", "u_peak", "du_peak", "final_error"}
FIGURES = ["fig2_attitude.png", "fig3_errors.png", "fig4_inputs.png", "fig5_sftbsc_errors.png",
           "fig6_sftbsc_inputs.png"]


def attctl(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    cmd = [str(ATTCTL)] if ATTCTL.exists() else [sys.executable, "-m", "attctl"]
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)


def _is_float(v) -> bool:
    return type(v) is float and math.isfinite(v)


def check_shape(doc: dict, dt: float, duration: float) -> None:
    """metrics.json has exactly the issue's shape: these keys, floats (or null settle time), bools."""
    assert set(doc) == {"dt", "duration", "laws", "lyapunov", "claims"}
    assert doc["dt"] == dt and doc["duration"] == duration
    assert _is_float(doc["dt"]) and _is_float(doc["duration"])
    assert set(doc["laws"]) == LAWS
    for per in doc["laws"].values():
        assert set(per) == AXES
        for m in per.values():
            assert set(m) == METRICS
            for name, v in m.items():
                if name == "settle_time_s" and v is None:
                    continue
                assert _is_float(v), (name, v)
                assert v >= 0.0
    ly = doc["lyapunov"]
    assert set(ly) == {"M", "k_bar", "theta", "region_V", "settle_bound_s"}
    for k in ("M", "k_bar", "theta", "region_V"):
        assert _is_float(ly[k])
    assert set(ly["settle_bound_s"]) == AXES and all(_is_float(v) for v in ly["settle_bound_s"].values())
    assert set(doc["claims"]) == {"nftbsc_settles_faster_than_cbsc", "sftbsc_peaks_exceed_nftbsc",
                                  "nftbsc_within_lyapunov_bound"}
    assert all(type(v) is bool for v in doc["claims"].values())


def test_paper_no_plots(tmp_path: Path) -> None:
    out = tmp_path / "p"
    r = attctl("paper", "--no-plots", "--duration", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "metrics.json").read_text())
    check_shape(doc, 0.001, 3.0)
    assert not any(out.glob("*.png"))
    summary = (out / "summary.md").read_text()
    assert summary.strip() in r.stdout  # printed to the terminal as well
    for law in LAWS:
        for ax in AXES:
            assert f"| {law.upper()} | {ax} |" in summary
    # A well-formed Markdown table: header, delimiter and the 9 rows all have the same cell count.
    rows = [ln for ln in summary.splitlines() if ln.startswith("|")]
    assert len(rows) == 2 + 9
    assert len({ln.count("|") for ln in rows}) == 1, rows[:2]
    # Lyapunov numbers of section IV (k1 = k2 = 2, s = 4/7, l = 0.1, θ = 0.5)
    s = 4 / 7
    assert doc["lyapunov"]["M"] == pytest.approx(2 * (s * 0.01) ** s * math.exp(-s))
    assert doc["lyapunov"]["k_bar"] == pytest.approx(2 * 2**s)
    assert doc["lyapunov"]["theta"] == 0.5


def test_paper_with_plots_and_never_settled(tmp_path: Path) -> None:
    out = tmp_path / "fig"
    r = attctl("paper", "--duration", "2", "--dt", "0.002", "--out", str(out))
    assert r.returncode == 0, r.stderr
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    doc = json.loads((out / "metrics.json").read_text())
    check_shape(doc, 0.002, 2.0)
    # CBSC needs about 2 s on roll (section IV): at a 2 s horizon it has not settled → null.
    nulls = [(law, ax) for law in LAWS for ax in AXES if doc["laws"][law][ax]["settle_time_s"] is None]
    assert ("cbsc", "roll") in nulls
    for law, ax in nulls:
        assert doc["laws"][law][ax]["final_error"] > 0.02
    assert "never" in (out / "summary.md").read_text()


# ---------------------------------------------------------------------------
# Metric definitions, recomputed independently from a recorded run
# ---------------------------------------------------------------------------


def test_metrics_match_definitions() -> None:
    dt, duration = 2e-3, 4.0
    run = simulate_paper("nftbsc", LawParams(), Airframe(), dt=dt, duration=duration)
    res = run.metrics.result()
    az = np.abs(run.z1)
    for i in range(3):
        out = np.nonzero(az[:, i] > 0.02)[0]
        want = run.t[out[-1] + 1] if out[-1] + 1 < len(run.t) else math.nan
        assert res["settle_time_s"][i] == pytest.approx(want)
        assert (az[run.t >= res["settle_time_s"][i], i] <= 0.02).all()
    np.testing.assert_allclose(res["iae"], az.sum(axis=0) * dt)
    np.testing.assert_allclose(res["u_peak"], np.abs(run.u).max(axis=0))
    np.testing.assert_allclose(res["du_peak"], (np.abs(np.diff(run.u, axis=0)) / dt).max(axis=0))
    np.testing.assert_allclose(res["final_error"], az[run.t >= duration - 2.0].max(axis=0))
    again = metrics_from_arrays(run.t, run.z1, run.u, dt, duration).result()
    for k, v in res.items():
        np.testing.assert_allclose(again[k], v)


def test_metrics_synthetic_signals() -> None:
    dt, n = 0.1, 50  # 5 s
    t = np.arange(n) * dt
    z = np.zeros((n, 3))
    z[:, 0] = np.where(t < 1.0, 0.5, 0.001)  # settles at t = 1.0
    z[:, 1] = 0.001  # always inside: settles at 0
    z[:, 2] = np.where(t < 4.9 - 1e-9, 0.0, -0.3)  # leaves the band at the last sample: never
    u = np.zeros((n, 3))
    u[10, 0] = 2.0  # a spike: |Δu|/dt = 20
    acc = metrics_from_arrays(t, z, u, dt, 5.0)
    js = acc.as_json()
    assert js["roll"]["settle_time_s"] == pytest.approx(1.0)
    assert js["pitch"]["settle_time_s"] == 0.0
    assert js["yaw"]["settle_time_s"] is None
    assert js["roll"]["iae"] == pytest.approx(10 * 0.5 * dt + 40 * 0.001 * dt)
    assert js["roll"]["u_peak"] == 2.0 and js["roll"]["du_peak"] == pytest.approx(20.0)
    assert js["yaw"]["final_error"] == pytest.approx(0.3)
    assert js["roll"]["final_error"] == pytest.approx(0.001)
    assert all(type(v) is float for ch in ("roll", "pitch") for v in js[ch].values())


def test_metrics_batch_and_divergence() -> None:
    acc = MetricsAccumulator(0.01, 1.0, shape=(4, 3))
    for k in range(100):
        z = np.full((4, 3), 0.01)
        u = np.zeros((4, 3))
        if k == 50:
            z[2, 1] = np.nan
        acc.update(z, u)
    res = acc.result()
    assert res["iae"].shape == (4, 3)
    assert acc.diverged.tolist() == [False, False, True, False]
    assert np.isinf(res["iae"][2, 1]) and np.isfinite(res["iae"][[0, 1, 3]]).all()
