"""`attctl montecarlo` on airframes other than the paper's '+' (sitl/montecarlo/general_actuation.py).

paper_plus keeps eq. (4) and the compiled kernels (tests/unit/sitl/test_montecarlo.py); every other preset runs
PX4's sequential desaturation (attctl.core.rotor_allocation) on its geometry, in numpy. Small N, short horizons.
"""

from __future__ import annotations

import numpy as np
import pytest

from attctl.config.schema import ConfigError, build
from attctl.core.model import GRAVITY
from attctl.core.rotor_allocation import RotorAllocator, ScalarRotorAllocator
from sitl import montecarlo as mc
from sitl.montecarlo.config import MonteCarloConfig
from sitl.montecarlo.general_actuation import GeneralAllocation, GeneralRotorLagStage, general_note, scaled_geometry
from sitl.montecarlo.simulation import paths

#: Every draw at the nominal value (as tests/unit/sitl/test_montecarlo.py's ZERO, where paper_plus succeeds).
ZERO = {"inertia_scale": 1.0, "drag_scale": 1.0, "rotor_inertia": 6e-5, "residual_rotor_speed": 10.0,
        "x0_angle_offset": 0.0, "x0_rate_offset": 0.0, "angle_noise_std": 0.0, "rate_noise_std": 0.0,
        "delay_periods": 0.0, "control_period": 0.001, "rotor_lag_tau": 0.0, "rotor_speed_min": 0.0,
        "rotor_speed_max": 400.0}
FINITE = ("iae", "u_peak", "du_peak", "final_error", "sat_max_s", "sat_frac")


def small(preset: str, **over) -> MonteCarloConfig:
    data = {"runs": 6, "batch_size": 6, "duration": 1.0, "spec": {"settle_within": 0.5},
            "airframe": {"preset": preset}}
    data.update(over)
    return build(MonteCarloConfig, data)


def every_stage(preset: str, **over) -> MonteCarloConfig:
    """Mixed periods, delays, noise, lag and per-run rotor limits (both bounds: several Ω_min/Ω_max groups)."""
    return small(preset, draws={"control_period": {"kind": "choice", "values": [0.001, 0.002], "weights": []},
                                "delay_periods": {"kind": "choice", "values": [0, 1, 2], "weights": []},
                                "rotor_speed_min": {"kind": "uniform", "low": 0.0, "high": 60.0},
                                "rotor_speed_max": {"kind": "uniform", "low": 210.0, "high": 300.0}}, **over)


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


@pytest.mark.parametrize("preset", ["quad_x", "hexa_x"])
def test_general_study_finishes_with_finite_metrics(preset):
    cfg = every_stage(preset)
    p = paths(cfg)
    assert p.general and not p.eq4 and p.lag
    st = mc.run_study(cfg, workers=1)
    n_sat = 0
    for law, res in st.results.items():
        for k in FINITE:
            assert np.isfinite(res[k]).all(), (law, k)
        assert not res["diverged"].any(), law
        n_sat += int((res["sat_frac"] > 0).sum())
    assert n_sat > 0  # the desaturation (RotorAllocator.allocate) ran
    doc = mc.summarise(st)
    assert doc["airframe"] == preset and "PX4 sequential desaturation" in doc["spec"]["text"]


@pytest.mark.parametrize("preset", ["paper_plus", "quad_x", "hexa_x"])
def test_nominal_draws_succeed(preset):
    # the zero-variance study where today's paper_plus NFTBSC succeeds: the same spec on every airframe
    cfg = build(MonteCarloConfig, {"runs": 2, "duration": 2.5, "laws": ["nftbsc"], "spec": {"settle_within": 2.0},
                                   "airframe": {"preset": preset},
                                   "draws": {k: {"kind": "const", "value": v} for k, v in ZERO.items()}})
    res = mc.simulate("nftbsc", cfg, mc.draw_batch(cfg, 0))
    assert res["success"].all() and not res["diverged"].any()
    for k in FINITE:
        assert np.isfinite(res[k]).all(), k


def test_general_batch_equals_runs_one_at_a_time():
    cfg = every_stage("hexa_x", laws=["sftbsc"])
    d = mc.draw_batch(cfg, 0)
    batch = mc.simulate("sftbsc", cfg, d)
    assert (batch["sat_frac"] > 0).any()
    for i in range(d.n):
        one = mc.simulate("sftbsc", cfg, d.take([i]))
        assert_same({k: v[i:i + 1] for k, v in batch.items()}, one)


def _demands(rng: np.random.Generator, B: int) -> np.ndarray:
    """Torque demands (B, 3), N·m: most inside the authority, some far beyond it, a few hostile."""
    u = rng.normal(0.0, 0.3, (B, 3)) * rng.choice([0.05, 1.0, 5.0], size=(B, 1))
    u[0] = [np.nan, 0.1, -0.1]
    u[1] = [1e9, -1e9, np.inf]
    return u


@pytest.mark.parametrize("airmode", [0, 1, 2])
def test_general_allocation_equals_the_scalar_allocator_per_run(airmode):
    # Each run: ScalarRotorAllocator on the airframe's rotors with full command at the run's Ω_max
    # (ct × (Ω_max,r/Ω_af)²) and the run's limits. The study's grouped reference allocators agree to rounding.
    cfg = every_stage("hexa_x", airmode=airmode, runs=40, batch_size=40)
    af = cfg.airframe.model()
    d = mc.draw_batch(cfg, 0)
    assert len(np.unique(d.rotor_speed_min / d.rotor_speed_max)) > 1
    gen = GeneralAllocation(cfg, af, d)
    rotors = GeneralRotorLagStage(np.zeros(d.n), 1e-3, gen.hover_speed(), gen.forward)  # τ = 0: Ω = Ω_cmd
    fwd = RotorAllocator(af.rotors, af.rotor_speed_min, af.rotor_speed_max)
    rng = np.random.default_rng(3)
    n_sat = 0
    for _ in range(5):
        u = _demands(rng, d.n)
        tq, sat = gen.apply(u, rotors)
        w = rotors.w_cmd.T.copy()
        # the torque handed on is the forward map of the rotor speeds, exactly
        assert np.array_equal(tq, fwd.forward(w)[1])
        tq_ideal, sat_ideal = gen.apply(u, None)
        assert np.array_equal(tq_ideal, tq) and np.array_equal(sat_ideal, sat)
        for r in range(d.n):
            lo, hi = float(d.rotor_speed_min[r]), float(d.rotor_speed_max[r])
            ref = ScalarRotorAllocator(scaled_geometry(af.rotors, (hi / af.rotor_speed_max) ** 2), lo, hi, airmode)
            w_ref, _, tau_ref, sat_ref = ref.allocate(af.hover_thrust, tuple(u[r]))
            # rounding: a hostile demand (clipped to DEMAND_LIMIT, desaturated down to [a_min, 1]) leaves
            # ~1e-10 of absolute error in a, ~1e-7 rad/s in Ω
            np.testing.assert_allclose(w[r], w_ref, rtol=1e-9, atol=1e-6, err_msg=f"run {r}")
            np.testing.assert_allclose(tq[r], tau_ref, rtol=1e-9, atol=1e-9, err_msg=f"run {r}")
            assert bool(sat[r]) == sat_ref, r
        n_sat += int(sat.sum())
    assert 0 < n_sat < 5 * d.n


def test_hover_and_lag_start():
    cfg = small("hexa_x")
    af = cfg.airframe.model()
    hover = np.sqrt(af.hover_thrust / (6 * af.thrust_coeff))
    assert cfg.hover_rotor_speed == pytest.approx(hover, rel=1e-12)
    gen = GeneralAllocation(cfg, af, mc.draw_batch(cfg, 0))
    np.testing.assert_allclose(gen.hover_speed(), hover, rtol=1e-12)
    thrust, torque = gen.forward.forward(gen.hover_speed())
    assert thrust == pytest.approx(af.mass * GRAVITY, rel=1e-12) and np.abs(torque).max() < 1e-12


def test_airmode_key_and_the_log_line():
    assert MonteCarloConfig().airmode == 0
    assert general_note(MonteCarloConfig()) is None
    note = general_note(small("quad_x"))
    assert note is not None and note.startswith("airframe quad_x: general allocation in numpy")
    assert "the compiled kernels cover paper_plus" in note
    assert general_note(small("quad_x", allocation="ideal", draws={"rotor_lag_tau": {"kind": "const"}})) is None
    with pytest.raises(ConfigError, match="airmode"):
        small("paper_plus", airmode=1)
    with pytest.raises(ConfigError, match="airmode"):
        small("quad_x", airmode=3)
    # airmode changes what a saturating study does
    a = mc.simulate("sftbsc", every_stage("quad_x", airmode=0), mc.draw_batch(every_stage("quad_x"), 0))
    b = mc.simulate("sftbsc", every_stage("quad_x", airmode=2), mc.draw_batch(every_stage("quad_x"), 0))
    assert not np.array_equal(a["iae"], b["iae"])


def test_cli_says_which_allocation_runs(tmp_path, capsys):
    rc = mc.main(["--runs", "2", "--laws", "nftbsc", "--duration", "0.5", "--set", "spec.settle_within=0.25",
                  "--set", "airframe.preset=hexa_x", "--workers", "1", "--no-plots", "--progress", "off",
                  "--out", str(tmp_path / "mc")])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "airframe hexa_x: general allocation in numpy" in err
    rc = mc.main(["--runs", "2", "--laws", "nftbsc", "--duration", "0.5", "--set", "spec.settle_within=0.25",
                  "--workers", "1", "--no-plots", "--progress", "off", "--out", str(tmp_path / "mc2")])
    assert rc == 0 and "general allocation" not in capsys.readouterr().err
