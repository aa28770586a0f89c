"""`attctl montecarlo` (sitl/montecarlo/): exact vectorisation, reproducibility, paper equivalence, CLI.

Small N and short horizons: the whole file runs in well under 30 s.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from attctl.config.schema import ConfigError, build, load_config
from attctl.core.allocation import Mixer
from attctl.core.metrics import MetricsAccumulator
from attctl.core.model import Airframe
from sitl import montecarlo as mc
from sitl.experiments import simulate_paper
from sitl.montecarlo.config import DRAW_SPECS, MonteCarloConfig

ROOT = Path(__file__).resolve().parents[3]
METRICS = ("settle_time_s", "iae", "u_peak", "du_peak", "final_error", "diverged", "sat_max_s", "sat_frac",
           "success")

#: Every draw at the nominal value: the study reduces to `attctl paper`'s single run.
ZERO = {"inertia_scale": 1.0, "drag_scale": 1.0, "rotor_inertia": 6e-5, "residual_rotor_speed": 10.0,
        "x0_angle_offset": 0.0, "x0_rate_offset": 0.0, "angle_noise_std": 0.0, "rate_noise_std": 0.0,
        "delay_periods": 0.0, "control_period": 0.001, "rotor_lag_tau": 0.0, "rotor_speed_min": 0.0,
        "rotor_speed_max": 400.0}


def small(**over) -> MonteCarloConfig:
    data = {"runs": 6, "batch_size": 6, "duration": 1.0, "spec": {"settle_within": 0.5}}
    data.update(over)
    return build(MonteCarloConfig, data)


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


def test_yaml_spells_out_the_defaults():
    assert load_config(MonteCarloConfig, ROOT / "configs" / "montecarlo.yaml") == MonteCarloConfig()


def test_batch_equals_runs_one_at_a_time():
    # Mixed periods, delays, noise, lag and per-run rotor limits: every optional stage is on.
    cfg = small(duration=0.6, draws={"control_period": {"kind": "choice", "values": [0.001, 0.002], "weights": []},
                       "delay_periods": {"kind": "choice", "values": [0, 1, 2], "weights": []},
                       "rotor_speed_max": {"kind": "uniform", "low": 210.0, "high": 300.0}})
    d = mc.draw_batch(cfg, 0)
    assert len(np.unique(d.control_period)) == 2 and len(np.unique(d.delay_periods)) > 1
    n_saturated = 0
    for law in cfg.laws:
        batch = mc.simulate(law, cfg, d)
        n_saturated += int((batch["sat_frac"] > 0).sum())
        for i in range(d.n):
            one = mc.simulate(law, cfg, d.take([i]))
            assert_same({k: v[i:i + 1] for k, v in batch.items()}, one)
    # some runs saturated, others not: both allocation paths (exact and Mixer.allocate) ran
    assert 0 < n_saturated < d.n * len(cfg.laws)


def test_same_seed_same_results_other_seed_differs():
    cfg = small(runs=4, batch_size=2, duration=0.5, laws=["nftbsc"], spec={"settle_within": 0.25})
    a, b = mc.run_study(cfg, workers=1), mc.run_study(cfg, workers=1)
    assert_same(a.results["nftbsc"], b.results["nftbsc"])
    other = mc.run_study(build(MonteCarloConfig, {**_data(cfg), "seed": cfg.seed + 1}), workers=1)
    assert not np.array_equal(a.draws.inertia_scale, other.draws.inertia_scale)
    assert not np.array_equal(a.results["nftbsc"]["iae"], other.results["nftbsc"]["iae"])


def _data(cfg: MonteCarloConfig) -> dict:
    from attctl.config.schema import to_dict

    return to_dict(cfg)


def test_worker_count_does_not_change_results():
    cfg = small(runs=4, batch_size=2, duration=0.5, laws=["cbsc", "sftbsc"], spec={"settle_within": 0.25})
    one = mc.run_study(cfg, workers=1)
    two = mc.run_study(cfg, workers=2)
    assert two.workers == 2
    for law in cfg.laws:
        assert_same(one.results[law], two.results[law])


def test_batches_are_seeded_by_index_and_common_to_all_laws():
    cfg = small(runs=5, batch_size=2)
    # batch b's draws depend on (seed, b) only: the same in a larger study
    bigger = build(MonteCarloConfig, {**_data(cfg), "runs": 9})
    for f in ("inertia_scale", "control_period", "noise_key"):
        assert np.array_equal(getattr(mc.draw_batch(cfg, 1), f), getattr(mc.draw_batch(bigger, 1), f))
    assert mc.n_batches(cfg) == 3 and mc.draw_batch(cfg, 2).n == 1
    # changing one distribution leaves the other parameters' draws alone (one stream per parameter)
    alt = build(MonteCarloConfig, {**_data(cfg), "draws": {**_data(cfg)["draws"],
                                                          "drag_scale": {"kind": "const", "value": 1.0}}})
    assert np.array_equal(mc.draw_batch(cfg, 0).inertia_scale, mc.draw_batch(alt, 0).inertia_scale)
    assert set(DRAW_SPECS) <= {f.name for f in mc.Draws.__dataclass_fields__.values()}


@pytest.mark.parametrize("allocation", ["ideal", "eq4"])
def test_zero_variance_reproduces_attctl_paper(allocation):
    cfg = build(MonteCarloConfig, {"runs": 2, "duration": 2.5, "allocation": allocation, "spec": {"settle_within": 2.0},
                                   "draws": {k: {"kind": "const", "value": v} for k, v in ZERO.items()}})
    d = mc.draw_batch(cfg, 0)
    for law in cfg.laws:
        res = mc.simulate(law, cfg, d)
        ref = simulate_paper(law, cfg.gains.law_params(), cfg.airframe.model(), 1e-3, 2.5).metrics.result()
        if allocation == "eq4" and law == "sftbsc":
            # SFTBSC's peaks exceed the rotors' authority: the bounded allocation changes the run.
            assert res["sat_max_s"].min() > 0
            continue
        for k, v in ref.items():
            np.testing.assert_allclose(res[k], np.broadcast_to(v, res[k].shape), rtol=1e-12, atol=0, err_msg=k)
        assert not res["diverged"].any()


def test_constant_rotor_limits_come_from_the_draws():
    # Ω_max just above hover (201.8 rad/s): the initial transient must saturate.
    lim = {"rotor_speed_max": {"kind": "const", "value": 215.0}}
    res = mc.simulate("nftbsc", small(runs=2, draws=lim), mc.draw_batch(small(runs=2, draws=lim), 0))
    assert (res["sat_frac"] > 0).all()


def test_divergence_is_detected_and_frozen():
    # Gains far beyond what a 10 ms discrete loop supports: the runs blow up.
    cfg = small(runs=3, duration=2.0, allocation="ideal", gains={"k1": 300.0, "k2": 300.0},
                draws={"control_period": {"kind": "const", "value": 0.01},
                       "rotor_lag_tau": {"kind": "const", "value": 0.0}})
    study = mc.run_study(cfg, workers=1)
    for res in study.results.values():
        assert res["diverged"].all() and not res["success"].any()
    doc = mc.summarise(study)
    json.dumps(doc, allow_nan=False)  # no NaN/Inf leaks into the summary
    assert all(s["diverged"] == 3 for s in doc["laws"].values())


def test_counter_noise_is_standard_normal_and_batch_independent():
    keys = np.random.default_rng(3).integers(0, 2**64, size=(4000, 3), dtype=np.uint64, endpoint=False)
    noise = mc.CounterNoise(keys)
    xs = np.stack([noise.normals(k).copy() for k in range(25)])
    assert abs(xs.mean()) < 0.01 and abs(xs.std() - 1.0) < 0.01
    assert abs(np.mean(np.abs(xs) > 2.0) - 0.0455) < 0.004  # Gaussian tail
    assert abs(np.corrcoef(xs[..., 0].ravel(), xs[..., 3].ravel())[0, 1]) < 0.01
    assert abs(np.corrcoef(xs[:-1, :, 1].ravel(), xs[1:, :, 1].ravel())[0, 1]) < 0.01
    single = mc.CounterNoise(keys[7:8])
    assert np.array_equal(single.normals(11), mc.CounterNoise(keys).normals(11)[7:8])


def test_mixer_accepts_per_run_limits():
    af = Airframe()
    rng = np.random.default_rng(0)
    torque = rng.normal(size=(50, 3)) * np.array([0.5, 0.5, 0.1])
    w_max = rng.uniform(300.0, 500.0, size=50)
    batch = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, 0.0, w_max).allocate(af.hover_thrust, torque)
    for i in range(50):
        one = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, 0.0, float(w_max[i])).allocate(
            af.hover_thrust, torque[i])
        np.testing.assert_allclose(batch.rotor_speed[i], one.rotor_speed, rtol=1e-12)
        np.testing.assert_allclose(batch.torque[i], one.torque, rtol=1e-9, atol=1e-15)
        assert batch.saturated[i] == one.saturated
    assert batch.saturated.any() and not batch.saturated.all()
    assert (batch.rotor_speed <= w_max[:, None]).all()
    with pytest.raises(ValueError):
        Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, np.array([0.0, 10.0]), np.array([400.0, 5.0]))


def test_mixer_subset_equals_a_fresh_mixer():
    af = Airframe()
    rng = np.random.default_rng(1)
    w_min, w_max = rng.uniform(0.0, 50.0, 20), rng.uniform(300.0, 500.0, 20)
    full = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, w_min, w_max)
    rows = np.array([3, 4, 11, 17])
    torque = rng.normal(size=(4, 3)) * 0.5
    a = full.subset(rows).allocate(af.hover_thrust, torque)
    b = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, w_min[rows], w_max[rows]).allocate(af.hover_thrust,
                                                                                                 torque)
    for f in ("rotor_speed", "torque", "thrust", "saturated"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


def test_metrics_saturation_stretches():
    acc = MetricsAccumulator(0.01, 0.1, shape=(2, 3))
    pattern = [(1, 0), (1, 1), (0, 1), (1, 1), (1, 1), (1, 0), (0, 0)]
    for s in pattern:
        acc.update(np.zeros((2, 3)), np.zeros((2, 3)), saturated=np.array(s, dtype=bool))
    sat = acc.saturation()
    np.testing.assert_allclose(sat["sat_max_s"], [0.03, 0.04])
    np.testing.assert_allclose(sat["sat_frac"], [5 / 7, 4 / 7])


def test_summary_and_outputs(tmp_path):
    cfg = small(runs=4, batch_size=4, duration=0.5, spec={"settle_within": 0.25})
    study = mc.run_study(cfg, workers=1)
    files = mc.write_results(study, tmp_path)
    doc = mc.summarise(study)
    md = mc.summary_markdown(doc)
    for law in cfg.laws:
        assert law.upper() in md
        s = doc["laws"][law]
        assert s["runs"] == 4 and 0 <= s["success"] <= 4
        assert np.array_equal(np.load(files[0])[f"{law}_success"], study.results[law]["success"])
    with open(files[1]) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * len(cfg.laws)
    assert {"run", "law", "inertia_scale_x", "control_period", "settle_time_s_roll", "success"} <= rows[0].keys()


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "attctl", "montecarlo", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_cli_writes_the_outputs(tmp_path):
    out = tmp_path / "mc"
    p = _cli("--runs", "3", "--laws", "cbsc,nftbsc", "--duration", "0.5", "--set", "spec.settle_within=0.25",
             "--workers", "1", "--seed", "7", "--out", str(out), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    for name in ("results.npz", "results.csv", "summary.md", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    doc = json.loads((out / "summary.json").read_text())
    assert set(doc["laws"]) == {"cbsc", "nftbsc"} and doc["seed"] == 7 and doc["runs_per_law"] == 3
    assert "success" in (out / "summary.md").read_text()
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert "pip install" in p.stderr
    else:
        for name in ("settle_time.png", "peak_torque.png", "success_vs_parameter.png"):
            assert (out / name).stat().st_size > 0, name


def test_cli_bad_argument_exits_2_naming_it(tmp_path):
    p = _cli("--runs", "0", "--out", str(tmp_path / "x"), cwd=tmp_path)
    assert p.returncode == 2 and "--runs" in p.stderr


@pytest.mark.parametrize(("args", "key"), [
    (["--laws", "cbsc,pid"], "pid"),
    (["--workers", "0"], "--workers"),
    (["--set", "draws.inertia_scale.kind=gamma"], "draws.inertia_scale.kind"),
    (["--set", "draws.inertia_scale.low=2.0"], "draws.inertia_scale"),
    (["--set", "draws.drag_scale.high=500"], "drag_scale"),
    (["--set", "draws.control_period.values=[0.003]", "--set", "draws.control_period.weights=[]"],
     "draws.control_period: duration"),
    (["--set", "draws.control_period.values=[0.001, 0.002]"], "draws.control_period: weights"),
    (["--set", "draws.delay_periods.values=[0.5, 1, 2]"], "delay_periods"),
    (["--set", "batch_size=0"], "batch_size"),
    (["--set", "allocation=ideal"], "rotor_lag_tau"),
    (["--runs", "abc"], "--runs"),
])
def test_bad_arguments_and_config_exit_2(args, key, tmp_path, capsys):
    assert mc.main([*args, "--out", str(tmp_path / "x")]) == 2
    assert key in capsys.readouterr().err


def test_bad_config_file_exit_2_naming_the_key(tmp_path, capsys):
    f = tmp_path / "mc.yaml"
    f.write_text("runs: 5\ndraws:\n  inertia_scale: {kind: uniform, low: 0.9, high: 1.1, bogus: 1}\n")
    assert mc.main(["-c", str(f), "--out", str(tmp_path / "x")]) == 2
    assert "draws.inertia_scale.bogus" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="spec.settle_within"):
        build(MonteCarloConfig, {"duration": 2.0})


def _every_stage(**over) -> MonteCarloConfig:
    """Mixed periods, delays, noise, lag, per-run rotor limits that saturate, and a rate limit some runs
    cross (frozen as diverged): every stage and both allocation paths."""
    return small(runs=12, batch_size=5, duration=0.4, laws=["cbsc", "sftbsc", "nftbsc", "snftbsc"], max_rate=1.2,
                 spec={"settle_within": 0.2},
                 draws={"control_period": {"kind": "choice", "values": [0.001, 0.002], "weights": []},
                        "delay_periods": {"kind": "choice", "values": [0, 1, 2], "weights": []},
                        "rotor_speed_max": {"kind": "uniform", "low": 210.0, "high": 300.0}}, **over)


def test_local_engine_units_equal_the_per_batch_tasks():
    # the local engine regroups runs across batches (plan_units / run_runs); a distributed engine maps
    # run_task over (law, batch) and assembles: the same bits
    cfg = _every_stage()
    draws = mc.draw_all(cfg)
    for workers in (1, 3):
        units = mc.plan_units(cfg, draws, workers)
        assert sorted(int(r) for law, runs in units if law == "nftbsc" for r in runs) == list(range(cfg.runs))
    local = mc.run_study(cfg, workers=1)
    per_batch, _ = mc.assemble(cfg, [mc.run_task(cfg, law, b) for law in cfg.laws for b in range(mc.n_batches(cfg))])
    n_div = 0
    for law in cfg.laws:
        assert_same(local.results[law], per_batch[law])
        n_div += int(local.results[law]["diverged"].sum())
    assert 0 < n_div < cfg.runs * len(cfg.laws)


def test_compiled_kernels_give_the_numpy_bits(tmp_path):
    pytest.importorskip("numba")
    from sitl.montecarlo.compiled import KERNEL_ENV, KERNELS

    if KERNELS is None:
        pytest.skip(f"compiled kernels switched off ({KERNEL_ENV})")
    cfg = _every_stage()
    compiled = mc.run_study(cfg, workers=1)
    out = tmp_path / "numpy.npz"
    script = ("import sys, numpy as np\n"
              "from attctl.config.schema import build\n"
              "from sitl import montecarlo as mc\n"
              "from sitl.montecarlo.compiled import KERNELS\n"
              "assert KERNELS is None\n"
              "cfg = build(mc.MonteCarloConfig, eval(sys.argv[1]))\n"
              "st = mc.run_study(cfg, workers=1)\n"
              "np.savez(sys.argv[2], **{f'{l}|{k}': v for l, r in st.results.items() for k, v in r.items()})\n")
    env = {**os.environ, KERNEL_ENV: "numpy"}
    subprocess.run([sys.executable, "-c", script, repr(_data(cfg)), str(out)], check=True, env=env, cwd=ROOT,
                   timeout=300)
    with np.load(out) as ref:
        for law, res in compiled.results.items():
            assert_same(res, {k.split("|", 1)[1]: ref[k] for k in ref.files if k.startswith(law + "|")})
        assert any(ref[f"{law}|sat_frac"].max() > 0 for law in cfg.laws)  # the saturated path ran


@pytest.mark.parametrize("law", ["cbsc", "sftbsc", "nftbsc"])
def test_compiled_law_equals_the_array_law_on_hostile_inputs(law):
    pytest.importorskip("numba")
    from attctl.core.laws import AttitudeState, LawParams, Reference
    from attctl.core.registry import make_law
    from sitl.montecarlo.compiled import KERNELS
    from sitl.montecarlo.control_stages import CompiledPaperLaw

    if KERNELS is None:
        pytest.skip("compiled kernels switched off")
    rng = np.random.default_rng(5)
    n = 64
    ang = rng.normal(0.0, 0.2, (n, 3))
    ang[:8] = rng.uniform(-20.0, 20.0, (8, 3))  # beyond ±π: the full wrap
    ang[8] = [np.nan, np.inf, -np.inf]
    ang[9] = [np.pi, -np.pi, 3 * np.pi]
    ang[10] = [0.1, 0.2 + 1e-300, 0.3 - 5e-324]  # z1 exactly 0 and subnormal against the reference below
    rates = rng.normal(0.0, 1.0, (n, 3))
    rates[11] = [np.nan, 1e300, -0.0]
    ref = Reference(np.array([0.1, 0.2, 0.3]), np.array([0.01, -0.02, 0.0]), np.array([0.0, 0.1, -0.3]))
    for params in (LawParams(), LawParams(k1=3.5, k2=0.7, exponent=Fraction(3, 5), smoothing_width=1e-200)):
        array_law = make_law(law, params, Airframe())
        with np.errstate(all="ignore"):
            want = array_law.step(0.0, AttitudeState(ang, rates), ref)
            got = CompiledPaperLaw(array_law, n).step(0.0, AttitudeState(ang, rates), ref)
        for w, g in zip(want, got, strict=True):
            assert np.array_equal(w, g, equal_nan=True)
