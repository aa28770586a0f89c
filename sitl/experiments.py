"""Offline closed loops on the pure plant: `attctl paper` (figures 2–6, metrics.json).

No sockets here: the law, the reference and the plant are called directly,
with the torque held over each control period (zero-order hold), as a digital
controller would apply it.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from attctl.core.laws import PAPER_LAWS, AttitudeState, LawParams, Reference
from attctl.core.lyapunov import bound_M, bound_M_smooth, k_bar, lyapunov_V, region_V, region_V_from_M, settle_bound
from attctl.core.metrics import CHANNELS, MetricsAccumulator
from attctl.core.model import Airframe
from attctl.core.reference import paper_trajectory
from attctl.core.registry import LAW_LABELS, OWN_LAWS, make_law
from sitl.plant import PAPER_X0, PaperPlantParams, paper_step


@dataclass
class OfflineRun:
    """A recorded offline run: samples at the control instants t_k = k·dt.

    t (n,) s; x (n,6) [φ,θ,ψ,p,q,r] rad, rad/s; ref, ref_rate (n,3) rad, rad/s;
    z1 (n,3) rad; z2 (n,3) rad/s; u (n,3) N·m (held over [t_k, t_k+dt)).
    """

    law: str
    dt: float
    duration: float
    t: np.ndarray
    x: np.ndarray
    ref: np.ndarray
    ref_rate: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    u: np.ndarray
    metrics: MetricsAccumulator


def plant_params(airframe: Airframe) -> PaperPlantParams:
    """Paper-model parameters from an airframe."""
    return PaperPlantParams(airframe.inertia_array, airframe.drag_array, airframe.rotor_inertia,
                            airframe.residual_rotor_speed)


def simulate_paper(law: str, params: LawParams, airframe: Airframe, dt: float = 1e-3,
                   duration: float = 10.0, x0: np.ndarray = PAPER_X0) -> OfflineRun:
    """Fly `law` (any of attctl.core.registry) on the paper model from x0 along the section IV references,
    ideal torques held over each period."""
    n = int(round(duration / dt))
    plant = plant_params(airframe)
    ctl = make_law(law, params, airframe)
    ts = np.arange(n) * dt
    ref, ref_rate, ref_acc, _ = paper_trajectory(ts)
    xs = np.empty((n, 6))
    z1s = np.empty((n, 3))
    z2s = np.empty((n, 3))
    us = np.empty((n, 3))
    acc = MetricsAccumulator(dt, duration)
    x = np.array(x0, dtype=float)
    for k in range(n):
        u, z1, z2 = ctl.step(float(ts[k]), AttitudeState(x[:3], x[3:]), Reference(ref[k], ref_rate[k], ref_acc[k]))
        xs[k], z1s[k], z2s[k], us[k] = x, z1, z2, u
        acc.update(z1, u)
        if np.isfinite(x).all():
            x = paper_step(x, u, plant, dt)
    return OfflineRun(law, dt, duration, ts, xs, ref, ref_rate, z1s, z2s, us, acc)


def lyapunov_summary(params: LawParams, run: OfflineRun, theta: float = 0.5) -> dict:
    """M, k̄, the Lemma 2 region and the per-channel settling bound from the run's x(0)."""
    s, k1, k2, width = params.s, params.k1, params.k2, params.smoothing_width
    V0 = lyapunov_V(run.z1[0], run.z2[0])
    return {
        "M": bound_M(k1, s, width),
        "k_bar": k_bar(k1, k2, s),
        "theta": float(theta),
        "region_V": region_V(k1, k2, s, width, theta),
        "settle_bound_s": {ch: settle_bound(float(V0[i]), k1, k2, s, theta) for i, ch in enumerate(CHANNELS)},
    }


def claims(metrics: dict, lyap: dict) -> dict[str, bool]:
    """The paper's claims checked against the numbers (never tuned to agree)."""
    def st(law: str, ch: str) -> float:
        v = metrics[law][ch]["settle_time_s"]
        return np.inf if v is None else v

    faster = all(st("nftbsc", ch) < st("cbsc", ch) for ch in CHANNELS)
    peaks = all(metrics["sftbsc"][ch]["u_peak"] > metrics["nftbsc"][ch]["u_peak"] for ch in CHANNELS)
    within = all(st("nftbsc", ch) <= lyap["settle_bound_s"][ch] for ch in CHANNELS)
    return {
        "nftbsc_settles_faster_than_cbsc": bool(faster),
        "sftbsc_peaks_exceed_nftbsc": bool(peaks),
        "nftbsc_within_lyapunov_bound": bool(within),
    }


def summary_markdown(doc: dict) -> str:
    """The metrics as a Markdown table."""
    lines = [
        f"# attctl paper — dt = {doc['dt']:g} s, horizon = {doc['duration']:g} s",
        "",
        # No '|' inside cells: GitHub Markdown would split them and not render the table.
        "| law | axis | settle time (s) | IAE (rad·s) | peak u (N·m) | peak du/dt (N·m/s) | final error (rad) |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for law, per in doc["laws"].items():
        for ch in CHANNELS:
            m = per[ch]
            st = "never" if m["settle_time_s"] is None else f"{m['settle_time_s']:.3f}"
            lines.append(f"| {law.upper()} | {ch} | {st} | {m['iae']:.4f} | {m['u_peak']:.4g} | "
                         f"{m['du_peak']:.4g} | {m['final_error']:.2e} |")
    ly = doc["lyapunov"]
    lines += [
        "",
        f"Lyapunov (NFTBSC): M = {ly['M']:.4g}, k̄ = {ly['k_bar']:.4g}, θ = {ly['theta']:g}, "
        f"region V ≤ {ly['region_V']:.3g}; settling bound T_s ≤ "
        + ", ".join(f"{ch} {v:.3f} s" for ch, v in ly["settle_bound_s"].items()),
        "",
        "settle time: first time after which |z1| ≤ 0.02 rad to the end; peak u, peak du/dt: max |u|, "
        "max |Δu|/Δt; final error: max |z1| over the last 2 s.",
        "",
        "Claims: " + ", ".join(f"{k} = {'yes' if v else 'NO'}" for k, v in doc["claims"].items()),
    ]
    for law, ly in doc.get("lyapunov_extended", {}).items():
        lines += ["", f"Lyapunov ({law.upper()}, attctl's own): M_ε = {ly['M']:.4g}, k̄ = {ly['k_bar']:.4g}, "
                  f"region V ≤ {ly['region_V']:.3g}; settling bound T_s ≤ "
                  + ", ".join(f"{ch} {v:.3f} s" for ch, v in ly["settle_bound_s"].items())]
    if "claims_extended" in doc:
        lines += ["", "Own-law targets: " + ", ".join(f"{k} = {'yes' if v else 'NO'}"
                                                   for k, v in doc["claims_extended"].items())]
    return "\n".join(lines) + "\n"


def own_lyapunov_summary(params: LawParams, run: OfflineRun, theta: float = 0.5) -> dict:
    """SNFTBSC's certificate: M_ε, k̄, the Lemma 2 region and the settling bounds from the run's x(0)."""
    s, k1, k2 = params.s, params.k1, params.k2
    M = bound_M_smooth(k1, k2, s, params.smooth_eps)
    V0 = lyapunov_V(run.z1[0], run.z2[0])
    return {"M": M, "k_bar": k_bar(k1, k2, s), "theta": float(theta), "region_V": region_V_from_M(M, k1, k2, s, theta),
            "settle_bound_s": {ch: settle_bound(float(V0[i]), k1, k2, s, theta) for i, ch in enumerate(CHANNELS)}}


def own_claims(metrics: dict, name: str) -> dict[str, bool]:
    """The own law against the issue's targets: every axis peak |du/dt| ≤ 10× CBSC's, settle time ≤ 1.1×
    NFTBSC's, final error ≤ ½ NFTBSC's."""
    m, c, n = metrics[name], metrics["cbsc"], metrics["nftbsc"]

    def st(d: dict) -> float:
        return np.inf if d["settle_time_s"] is None else d["settle_time_s"]

    return {
        f"{name}_du_within_10x_cbsc": all(m[ch]["du_peak"] <= 10 * c[ch]["du_peak"] for ch in CHANNELS),
        f"{name}_settles_within_1.1x_nftbsc": all(st(m[ch]) <= 1.1 * st(n[ch]) for ch in CHANNELS),
        f"{name}_final_error_within_half_nftbsc": all(m[ch]["final_error"] <= 0.5 * n[ch]["final_error"]
                                                      for ch in CHANNELS),
    }


def run_paper(params: LawParams, airframe: Airframe, dt: float = 1e-3, duration: float = 10.0,
              theta: float = 0.5, extended: bool = False) -> tuple[dict, dict[str, OfflineRun]]:
    """The paper's three laws from its x(0) (and, `extended`, attctl's own); returns (metrics document, runs).
    The paper's part of the document is the same with or without `extended`."""
    laws = (*PAPER_LAWS, *(OWN_LAWS if extended else ()))
    runs = {law: simulate_paper(law, params, airframe, dt, duration) for law in laws}
    metrics = {law: runs[law].metrics.as_json() for law in laws}
    lyap = lyapunov_summary(params, runs["nftbsc"], theta)
    doc = {"dt": float(dt), "duration": float(duration), "laws": metrics, "lyapunov": lyap,
           "claims": claims(metrics, lyap)}
    if extended:
        doc["extended"] = list(OWN_LAWS)
        doc["lyapunov_extended"] = {law: own_lyapunov_summary(params, runs[law], theta) for law in OWN_LAWS}
        doc["claims_extended"] = {k: bool(v) for law in OWN_LAWS for k, v in own_claims(metrics, law).items()}
    return doc, runs


def plot_paper(runs: dict[str, OfflineRun], out: Path) -> list[Path]:
    """Figures 2–6 of the paper as PNG files in `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ["roll φ", "pitch θ", "yaw ψ"]
    files = []

    def fig3(title: str):
        fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
        fig.suptitle(title)
        axes[-1].set_xlabel("time t (s)")
        return fig, axes

    def save(fig, name: str) -> None:
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)

    c, n, s = runs["cbsc"], runs["nftbsc"], runs["sftbsc"]
    fig, axes = fig3("Fig. 2 — attitude vs reference")
    for i, ax in enumerate(axes):
        ax.plot(n.t, n.ref[:, i], "k--", lw=1.2, label="reference")
        ax.plot(c.t, c.x[:, i], label=LAW_LABELS["cbsc"])
        ax.plot(n.t, n.x[:, i], label=LAW_LABELS["nftbsc"])
        ax.set_ylabel(f"{names[i]} (rad)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    save(fig, "fig2_attitude.png")

    fig, axes = fig3("Fig. 3 — tracking errors z1")
    for i, ax in enumerate(axes):
        ax.plot(c.t, c.z1[:, i], label=LAW_LABELS["cbsc"])
        ax.plot(n.t, n.z1[:, i], label=LAW_LABELS["nftbsc"])
        ax.set_ylabel(f"z1 {names[i].split()[0]} (rad)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    save(fig, "fig3_errors.png")

    fig, axes = fig3("Fig. 4 — control inputs")
    for i, ax in enumerate(axes):
        ax.plot(c.t, c.u[:, i], label=LAW_LABELS["cbsc"], zorder=3)  # on top of NFTBSC's sample-rate ripple
        ax.plot(n.t, n.u[:, i], label=LAW_LABELS["nftbsc"])
        ax.set_ylabel(f"u{i + 2} (N·m)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    save(fig, "fig4_inputs.png")

    fig, axes = fig3("Fig. 5 — SFTBSC tracking errors z1")
    for i, ax in enumerate(axes):
        ax.plot(s.t, s.z1[:, i], color="C3", label=LAW_LABELS["sftbsc"])
        ax.set_ylabel(f"z1 {names[i].split()[0]} (rad)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    save(fig, "fig5_sftbsc_errors.png")

    fig, axes = fig3("Fig. 6 — SFTBSC control inputs")
    for i, ax in enumerate(axes):
        ax.plot(s.t, s.u[:, i], color="C3", label=LAW_LABELS["sftbsc"])
        ax.set_ylabel(f"u{i + 2} (N·m)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    save(fig, "fig6_sftbsc_inputs.png")
    return files


def plot_smoothness(runs: dict[str, OfflineRun], own: str, out: Path) -> Path:
    """Fig. 7 (attctl): torques and |du/dt| of NFTBSC against attctl's own law."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, o = runs["nftbsc"], runs[own]
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
    fig.suptitle(f"Fig. 7 (attctl) — control inputs and |du/dt|: NFTBSC vs {LAW_LABELS[own]}")
    for i, ch in enumerate(("u2 roll", "u3 pitch", "u4 yaw")):
        for run, label, col in ((n, LAW_LABELS["nftbsc"], "C1"), (o, LAW_LABELS[own], "C2")):
            axes[i, 0].plot(run.t, run.u[:, i], color=col, lw=0.8, label=label)
            du = np.abs(np.diff(run.u[:, i])) / run.dt
            axes[i, 1].semilogy(run.t[1:], np.maximum(du, 1e-6), color=col, lw=0.6, label=label)
        axes[i, 0].set_ylabel(f"{ch} (N·m)")
        axes[i, 1].set_ylabel("|du/dt| (N·m/s)")
        for ax in axes[i]:
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time t (s)")
    axes[0, 0].legend(loc="upper right")
    fig.tight_layout()
    p = out / "fig7_smoothness.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def paper_command(params: LawParams, airframe: Airframe, out: Path, dt: float, duration: float,
                  plots: bool = True, extended: bool = False) -> dict:
    """`attctl paper [--extended]`: run, write metrics.json, summary.md and the figures; return the document."""
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    doc, runs = run_paper(params, airframe, dt, duration, extended=extended)
    sim_s = time.perf_counter() - t0
    (out / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    md = summary_markdown(doc)
    (out / "summary.md").write_text(md)
    print(md)
    print(f"simulated {len(runs)} laws × {duration:g} s at dt = {dt:g} s in {sim_s:.2f} s wall")
    if plots:
        files = plot_paper(runs, out)
        files += [plot_smoothness(runs, own, out) for own in doc.get("extended", [])]
        print("wrote " + ", ".join(str(f) for f in [out / "metrics.json", out / "summary.md", *files]))
    return doc
