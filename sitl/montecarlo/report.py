"""The Monte Carlo study's outputs (in --out).

results.npz (every draw and per-run metric array, keys `draw_<name>` and
`<law>_<metric>`), results.csv (one row per run and law: run index, law, the draws,
the per-axis metrics of attctl.core.metrics, longest saturation, divergence,
success), summary.json / summary.md (per law: success rate with a 95 % Wilson
interval against the stated spec, divergence count, settle-time, peak-torque and
saturation percentiles, success by control period, delay and binned parameter, the
paired law-vs-law table) and, with matplotlib (`pip install 'attctl[plot]'`),
settle_time.png, peak_torque.png and success_vs_parameter.png.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from attctl.config.schema import to_dict
from attctl.core.metrics import CHANNELS, METRIC_NAMES
from attctl.core.registry import LAW_LABELS
from sitl.montecarlo.config import DRAW_SPECS, MonteCarloConfig
from sitl.montecarlo.draws import Draws
from sitl.montecarlo.simulation import RUN_METRICS
from sitl.montecarlo.study import Study

_AX = ("x", "y", "z")
_X0_NAMES = {"x0_angle_offset": ("roll", "pitch", "yaw"), "x0_rate_offset": ("p", "q", "r")}


def draw_columns(d: Draws) -> dict[str, np.ndarray]:
    """Flat (runs,) columns of the draws, e.g. inertia_scale_x, x0_angle_offset_roll."""
    cols: dict[str, np.ndarray] = {}
    for name in DRAW_SPECS:
        v = getattr(d, name)
        if v.ndim == 2:
            sfx = _X0_NAMES.get(name, _AX)
            for i in range(3):
                cols[f"{name}_{sfx[i]}"] = v[:, i]
        else:
            cols[name] = v
    return cols


def metric_columns(res: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Flat (runs,) columns of one law's results, e.g. iae_roll, then RUN_METRICS."""
    cols: dict[str, np.ndarray] = {}
    for name in METRIC_NAMES:
        for i, ch in enumerate(CHANNELS):
            cols[f"{name}_{ch}"] = res[name][:, i]
    for name in RUN_METRICS:
        cols[name] = res[name]
    return cols


def write_results(study: Study, out: Path) -> list[Path]:
    """results.npz (arrays) and results.csv (one row per run and law: draws and metrics)."""
    d = study.draws
    arrays: dict[str, np.ndarray] = {"run": d.run, "laws": np.array(study.cfg.laws)}
    for f in fields(Draws):
        if f.name != "run":
            arrays[f"draw_{f.name}"] = getattr(d, f.name)
    for law, res in study.results.items():
        for name, v in res.items():
            arrays[f"{law}_{name}"] = v
    np.savez_compressed(out / "results.npz", **arrays)

    dcols = draw_columns(d)
    header = ["run", "law", *dcols]
    first = next(iter(study.results.values()))
    mnames = list(metric_columns(first))
    header += mnames
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        dvals = [[_fmt(v) for v in col] for col in dcols.values()]
        for law, res in study.results.items():
            mcols = metric_columns(res)
            mvals = [[_fmt(v) for v in mcols[m]] for m in mnames]
            for i in range(d.n):
                w.writerow([int(d.run[i]), law, *(c[i] for c in dvals), *(c[i] for c in mvals)])
    return [out / "results.npz", out / "results.csv"]


def _fmt(v: Any) -> str:
    if isinstance(v, np.bool_ | bool):
        return "1" if v else "0"
    if isinstance(v, np.integer | int):
        return str(int(v))
    v = float(v)
    return "nan" if math.isnan(v) else ("inf" if math.isinf(v) else f"{v:.9g}")


def _q(x: np.ndarray, qs: Sequence[float]) -> list[float | None]:
    """Order-statistic quantiles (no interpolation, so ±inf entries are fine); None for no data."""
    if x.size == 0:
        return [None for _ in qs]
    v = np.quantile(x, qs, method="inverted_cdf")
    return [float(a) if np.isfinite(a) else None for a in v]


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion k/n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


QS = (0.5, 0.9, 0.99)


def _binned(x: np.ndarray, ok: np.ndarray, bins: int = 5) -> list[dict]:
    """Success rate in quantile bins of x (or per value for a few discrete values)."""
    vals = np.unique(x)
    out = []
    if len(vals) <= 6:
        for v in vals:
            m = x == v
            out.append({"lo": float(v), "hi": float(v), "n": int(m.sum()), "success": float(ok[m].mean())})
        return out
    edges = np.quantile(x, np.linspace(0, 1, bins + 1))
    for i in range(bins):
        m = (x >= edges[i]) & ((x < edges[i + 1]) if i < bins - 1 else (x <= edges[i + 1]))
        if m.any():
            out.append({"lo": float(edges[i]), "hi": float(edges[i + 1]), "n": int(m.sum()),
                        "success": float(ok[m].mean())})
    return out


def scale_parameters(d: Draws) -> dict[str, np.ndarray]:
    """One scalar per run per varying parameter, for "success vs parameter" (vectors: geometric/RMS mean)."""
    cand = {
        "inertia_scale (geo. mean)": np.exp(np.log(d.inertia_scale).mean(axis=1)),
        "drag_scale (geo. mean)": np.exp(np.log(np.maximum(d.drag_scale, 1e-300)).mean(axis=1)),
        "rotor_inertia (kg·m²)": d.rotor_inertia,
        "residual_rotor_speed (rad/s)": d.residual_rotor_speed,
        "x0 angle offset RMS (rad)": np.sqrt((d.x0_angle_offset**2).mean(axis=1)),
        "x0 rate offset RMS (rad/s)": np.sqrt((d.x0_rate_offset**2).mean(axis=1)),
        "angle_noise_std (rad)": d.angle_noise_std,
        "rate_noise_std (rad/s)": d.rate_noise_std,
        "delay_periods": d.delay_periods.astype(float),
        "control_period (s)": d.control_period,
        "rotor_lag_tau (s)": d.rotor_lag_tau,
        "rotor_speed_min (rad/s)": d.rotor_speed_min,
        "rotor_speed_max (rad/s)": d.rotor_speed_max,
    }
    return {k: v for k, v in cand.items() if v.size and np.ptp(v) > 0}


def summarise(study: Study) -> dict:
    """summary.json: the spec, and per law success, divergence, settle/peak/saturation percentiles."""
    cfg, d = study.cfg, study.draws
    scales = scale_parameters(d)
    laws: dict[str, dict] = {}
    for law, res in study.results.items():
        ok = res["success"]
        n, k = int(ok.size), int(ok.sum())
        lo, hi = wilson(k, n)
        div = res["diverged"]
        st = res["settle_time_s"]
        st_all = np.where(np.isfinite(st), st, np.inf).max(axis=1)
        st_all = np.where(div, np.inf, st_all)
        fin = ~div
        peaks = {ch: _q(res["u_peak"][fin, i], QS) for i, ch in enumerate(CHANNELS)}
        laws[law] = {
            "label": LAW_LABELS[law],
            "runs": n,
            "success": k,
            "success_rate": k / n,
            "success_ci95": [lo, hi],
            "diverged": int(div.sum()),
            "never_settled": int((~np.isfinite(st_all)).sum()),
            "settle_time_s": dict(zip(("p50", "p90", "p99"), _q(st_all, QS), strict=True)),
            "settle_time_s_per_axis_p50": {ch: _q(np.where(np.isfinite(st[:, i]), st[:, i], np.inf), (0.5,))[0]
                                           for i, ch in enumerate(CHANNELS)},
            "u_peak_Nm": {ch: dict(zip(("p50", "p90", "p99"), v, strict=True)) for ch, v in peaks.items()},
            "sat_max_s": dict(zip(("p50", "p90", "p99"), _q(res["sat_max_s"], QS), strict=True)),
            "saturated_runs": int((res["sat_frac"] > 0).sum()),
            "success_vs_parameter": {name: _binned(x, ok) for name, x in scales.items()},
        }
    paired = {}
    names = list(study.results)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            sa, sb = study.results[a]["success"], study.results[b]["success"]
            paired[f"{a}_vs_{b}"] = {"both": int((sa & sb).sum()), f"only_{a}": int((sa & ~sb).sum()),
                                     f"only_{b}": int((~sa & sb).sum()), "neither": int((~sa & ~sb).sum())}
    total_runs = d.n * len(study.results)
    return {
        "spec": {
            "text": spec_text(cfg),
            "settle_tol_rad": cfg.spec.settle_tol,
            "settle_within_s": cfg.spec.settle_within,
            "max_saturation_s": cfg.spec.max_saturation,
            "max_rate_rad_s": cfg.max_rate,
        },
        "runs_per_law": d.n,
        "seed": cfg.seed,
        "batch_size": cfg.batch_size,
        "duration_s": cfg.duration,
        "allocation": cfg.allocation,
        "airframe": cfg.airframe.preset,
        "workers": study.workers,
        "wall_s": study.wall_s,
        "runs_per_s_wall": total_runs / study.wall_s if study.wall_s > 0 else None,
        "cpu_s_per_law": study.cpu_s,
        "laws": laws,
        "paired": paired,
        "config": to_dict(cfg),
    }


def spec_text(cfg: MonteCarloConfig) -> str:
    """The success specification in words (summary.json, summary.md)."""
    s = cfg.spec
    if cfg.allocation != "eq4":
        alloc = "ideal torques (no allocation)"
    elif cfg.airframe.model().is_paper_plus:
        alloc = f"no eq. (4) allocation saturation lasting longer than {s.max_saturation:g} s"
    else:
        alloc = (f"no allocation saturation ({cfg.airframe.preset}, PX4 sequential desaturation, MC_AIRMODE "
                 f"{cfg.airmode}) lasting longer than {s.max_saturation:g} s")
    return (f"success = every axis |z1| ≤ {s.settle_tol:g} rad from t ≤ {s.settle_within:g} s to the end of the "
            f"{cfg.duration:g} s horizon, {alloc}, and not diverged (non-finite state or |rate| > "
            f"{cfg.max_rate:g} rad/s)")


def _s(v: float | None, fmt: str = ".2f") -> str:
    return "never" if v is None else format(v, fmt)


def summary_markdown(doc: dict) -> str:
    """summary.md from the summary.json document."""
    lines = [
        f"# attctl montecarlo — {doc['runs_per_law']} runs per law, seed {doc['seed']}, "
        f"horizon {doc['duration_s']:g} s",
        "",
        f"Spec: {doc['spec']['text']}.",
        "",
        "| law | success | 95 % CI | diverged | settle p50 / p90 / p99 (s) | never settled | "
        "peak u p50 / p99 roll, pitch, yaw (N·m) | longest saturation p50 / p99 (s) |",
        "| --- | ---: | :---: | ---: | :---: | ---: | :---: | :---: |",
    ]
    for law, s in doc["laws"].items():
        st = s["settle_time_s"]
        pk = s["u_peak_Nm"]
        peaks = ", ".join(f"{_s(pk[ch]['p50'], '.3g')} / {_s(pk[ch]['p99'], '.3g')}" for ch in CHANNELS)
        sm = s["sat_max_s"]
        lines.append(
            f"| {law.upper()} | {100 * s['success_rate']:.1f} % ({s['success']}/{s['runs']}) | "
            f"{100 * s['success_ci95'][0]:.1f}–{100 * s['success_ci95'][1]:.1f} % | {s['diverged']} | "
            f"{_s(st['p50'])} / {_s(st['p90'])} / {_s(st['p99'])} | {s['never_settled']} | {peaks} | "
            f"{_s(sm['p50'], '.3f')} / {_s(sm['p99'], '.3f')} |")
    first = next(iter(doc["laws"].values()))
    for pname in ("control_period (s)", "delay_periods"):
        if pname not in first["success_vs_parameter"]:
            continue
        bins = first["success_vs_parameter"][pname]
        lines += ["", f"Success rate by {pname}:", "",
                  "| " + pname + " | runs | " + " | ".join(law.upper() for law in doc["laws"]) + " |",
                  "| ---: | ---: |" + " ---: |" * len(doc["laws"])]
        for i, b in enumerate(bins):
            row = [f"{b['lo']:g}", str(b["n"])]
            row += [f"{100 * s['success_vs_parameter'][pname][i]['success']:.1f} %" for s in doc["laws"].values()]
            lines.append("| " + " | ".join(row) + " |")
    if doc["paired"]:
        lines += ["", "Paired (same draws): runs where both / only one / neither law met the spec:", ""]
        for key, v in doc["paired"].items():
            lines.append(f"- {key.replace('_vs_', ' vs ').upper()}: " + ", ".join(f"{k} {n}" for k, n in v.items()))
    lines += ["", f"{doc['workers']} worker(s), {doc['wall_s']:.1f} s wall; CPU s per law: "
              + ", ".join(f"{k} {v:.1f}" for k, v in doc["cpu_s_per_law"].items())]
    return "\n".join(lines) + "\n"


def plot_study(study: Study, doc: dict, out: Path) -> list[Path]:
    """settle_time.png, peak_torque.png, success_vs_parameter.png (needs matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    cfg = study.cfg
    fig, ax = plt.subplots(figsize=(8, 4.5))
    bins = np.linspace(0, cfg.duration, 61)
    for law, res in study.results.items():
        st = np.where(np.isfinite(res["settle_time_s"]), res["settle_time_s"], np.inf).max(axis=1)
        st = st[np.isfinite(st) & ~res["diverged"]]
        never = res["settle_time_s"].shape[0] - st.size
        ax.hist(st, bins=bins, histtype="step", lw=1.5, label=f"{LAW_LABELS[law]} ({never} never settled)")
    ax.axvline(cfg.spec.settle_within, color="k", ls="--", lw=1, label="spec")
    ax.set_xlabel(f"settle time, slowest axis (s) — |z1| ≤ {cfg.spec.settle_tol:g} rad to the end")
    ax.set_ylabel("runs")
    ax.set_title("Settle-time distribution")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "settle_time.png", dpi=110)
    plt.close(fig)
    files.append(out / "settle_time.png")

    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    allp = np.concatenate([r["u_peak"][~r["diverged"]].ravel() for r in study.results.values()])
    allp = allp[np.isfinite(allp) & (allp > 0)]
    if allp.size:
        edges = np.logspace(np.log10(allp.min()), np.log10(allp.max()) + 1e-9, 50)
        for i, ch in enumerate(CHANNELS):
            for law, res in study.results.items():
                v = res["u_peak"][~res["diverged"], i]
                axes[i].hist(v[np.isfinite(v) & (v > 0)], bins=edges, histtype="step", lw=1.5,
                             label=LAW_LABELS[law])
            axes[i].set_xscale("log")
            axes[i].set_xlabel(f"peak |u{i + 2}| (N·m), {ch}")
        axes[0].set_ylabel("runs")
        axes[0].legend()
    fig.suptitle("Peak commanded torque")
    fig.tight_layout()
    fig.savefig(out / "peak_torque.png", dpi=110)
    plt.close(fig)
    files.append(out / "peak_torque.png")

    first = next(iter(doc["laws"].values()))["success_vs_parameter"]
    names = list(first)
    if names:
        ncol = 4
        nrow = -(-len(names) // ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3.2 * nrow), squeeze=False)
        for a, name in zip(axes.flat, names, strict=False):
            for law, s in doc["laws"].items():
                bins_ = s["success_vs_parameter"][name]
                xc = [0.5 * (b["lo"] + b["hi"]) for b in bins_]
                a.plot(xc, [100 * b["success"] for b in bins_], "o-", label=law.upper())
            a.set_xlabel(name)
            a.set_ylim(-5, 105)
            a.grid(alpha=0.3)
        for a in axes.flat[len(names):]:
            a.axis("off")
        axes[0, 0].set_ylabel("success (%)")
        axes[0, 0].legend()
        fig.suptitle("Success rate vs drawn parameter (quantile bins)")
        fig.tight_layout()
        fig.savefig(out / "success_vs_parameter.png", dpi=100)
        plt.close(fig)
        files.append(out / "success_vs_parameter.png")
    return files
