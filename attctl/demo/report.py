"""What the demo writes at the end: metrics.json (`metrics_document`), the summary table
(`summary_table`) and the plots (`plot_flights`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from attctl.core.metrics import CHANNELS, MetricsAccumulator
from attctl.core.registry import LAW_LABELS
from attctl.demo.recording import Flight


def record_metrics(rec: dict[str, np.ndarray], dt: float, duration: float) -> tuple[dict, dict]:
    """(per-axis metrics as in `attctl paper`, saturation) of one recorded flight.

    z1 (rad) and the commanded torques u2..u4 (N·m, the law's output, as in the paper) go through
    MetricsAccumulator sample by sample at their recorded times t (s since arming)."""
    acc = MetricsAccumulator(dt, duration)
    z1 = np.column_stack([rec[f"z1_{ch}"] for ch in CHANNELS])
    u = np.column_stack([rec[f"torque_cmd_{ch}"] for ch in ("roll", "pitch", "yaw")])
    sat = rec["saturated"] > 0.5
    for k in range(len(rec["t"])):
        acc.update(z1[k], u[k], float(rec["t"][k]), saturated=np.asarray(sat[k]))
    s = acc.saturation()
    return acc.as_json(), {"sat_frac": float(s["sat_frac"]), "sat_max_s": float(s["sat_max_s"])}


def metrics_document(flights: Sequence[Flight], dt: float, duration: float, realtime: bool) -> dict:
    """metrics.json: {"dt", "duration", "laws": {law: {axis: {...}}}, "runs", ["vehicles"]}."""
    laws: dict[str, dict] = {}
    runs: dict[str, dict] = {}
    per_vehicle: dict[str, dict[str, dict]] = {}
    for fl in flights:
        run_v: dict[str, dict] = {}
        for sysid, rec in fl.records.items():
            m, sat = record_metrics(rec, dt, duration)
            per_vehicle.setdefault(str(sysid), {})[fl.law] = m
            if sysid == 1:
                laws[fl.law] = m
            wall = fl.wall[sysid]
            sim = float(rec["t"][-1] + dt)
            run_v[str(sysid)] = {"sim_s": sim, "wall_s": wall, "ticks": int(rec["t"].size),
                                 "sim_wall_ratio": sim / wall if wall > 0 else None, **sat}
        runs[fl.law] = run_v["1"] if len(run_v) == 1 else {"vehicles": run_v}
    doc: dict = {"dt": float(dt), "duration": float(duration), "laws": laws,
                 "runs": runs, "mode": "realtime" if realtime else "lockstep"}
    if len(per_vehicle) > 1:
        doc["vehicles"] = per_vehicle
    return doc


def summary_table(doc: dict) -> str:
    """The metrics as a plain-text table (one line per law and axis, per vehicle if several)."""
    head = (f"{'vehicle':>7} {'law':<7} {'axis':<5} {'settle (s)':>10} {'IAE (rad·s)':>11} {'|u| peak (N·m)':>14} "
            f"{'|du/dt| peak':>12} {'final |z1| (rad)':>16}")
    lines = [f"attctl demo — {doc['mode']}, dt = {doc['dt']:g} s, horizon = {doc['duration']:g} s", head,
             "-" * len(head)]
    per = doc.get("vehicles") or {"1": doc["laws"]}
    for sysid, laws in per.items():
        for law, axes in laws.items():
            for ch in CHANNELS:
                m = axes[ch]
                st = "never" if m["settle_time_s"] is None else f"{m['settle_time_s']:.3f}"
                lines.append(f"{sysid:>7} {law.upper():<7} {ch:<5} {st:>10} {m['iae']:>11.4f} {m['u_peak']:>14.4g} "
                             f"{m['du_peak']:>12.4g} {m['final_error']:>16.2e}")
    lines.append("")
    for law, r in doc["runs"].items():
        for sysid, rv in (r["vehicles"].items() if "vehicles" in r else [("1", r)]):
            ratio = rv["sim_wall_ratio"]
            lines.append(f"{law.upper()} vehicle {sysid}: {rv['ticks']} ticks, sim {rv['sim_s']:.3f} s in "
                         f"{rv['wall_s']:.2f} s wall (sim/wall {ratio:.2f}), saturated "
                         f"{100 * rv['sat_frac']:.1f}% (longest {rv['sat_max_s']:.3f} s)")
    return "\n".join(lines)


COLORS = {"cbsc": "C0", "sftbsc": "C3", "nftbsc": "C1", "snftbsc": "C2"}


def _axes3(plt: Any, title: str, ylabel: str) -> tuple[Any, Any]:
    fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    fig.suptitle(title)
    for ax, ch in zip(axs, CHANNELS, strict=True):
        ax.set_ylabel(f"{ch} {ylabel}")
        ax.grid(True, alpha=0.3)
    axs[-1].set_xlabel("t (s)")
    return fig, axs


def _attitude_figure(plt: Any, flights: Sequence[Flight]) -> Any:
    fig, axs = _axes3(plt, "Attitude vs reference (closed loop over MAVLink, vehicle 1)", "(rad)")
    for n, fl in enumerate(flights):
        r = fl.records[1]
        for i, ch in enumerate(CHANNELS):
            if n == 0:
                axs[i].plot(r["t"], np.unwrap(r[f"ref_{ch}"]), "k--", lw=1.2, label="reference")
            axs[i].plot(r["t"], np.unwrap(r[ch]), color=COLORS[fl.law], label=LAW_LABELS[fl.law])
    axs[0].legend(loc="best", fontsize=8)
    return fig


def _errors_figure(plt: Any, flights: Sequence[Flight]) -> Any:
    fig, axs = _axes3(plt, "Tracking error z1 = ξ − ξ_d", "z1 (rad)")
    for fl in flights:
        r = fl.records[1]
        for i, ch in enumerate(CHANNELS):
            axs[i].plot(r["t"], r[f"z1_{ch}"], color=COLORS[fl.law], label=LAW_LABELS[fl.law])
    axs[0].legend(loc="best", fontsize=8)
    return fig


def _torques_figure(plt: Any, flights: Sequence[Flight]) -> Any:
    fig, axs = _axes3(plt, "Torques: commanded by the law (solid) vs applied after allocation (dashed)", "(N·m)")
    for fl in flights:
        r = fl.records[1]
        for i, (ch, col) in enumerate(zip(CHANNELS, ("u2", "u3", "u4"), strict=True)):
            axs[i].plot(r["t"], r[f"torque_cmd_{ch}"], color=COLORS[fl.law], lw=1.2,
                        label=f"{LAW_LABELS[fl.law]} cmd")
            axs[i].plot(r["t"], r[f"torque_applied_{ch}"], color=COLORS[fl.law], lw=1.0, ls="--", alpha=0.8,
                        label=f"{LAW_LABELS[fl.law]} applied")
            axs[i].set_ylabel(f"{col} {ch} (N·m)")
    axs[0].legend(loc="best", fontsize=7)
    return fig


def _rotors_figure(plt: Any, flights: Sequence[Flight], rotor_speed_max: float) -> Any:
    n = sum(1 for k in flights[0].records[1] if k[0] == "w" and k[1:].isdigit()) if flights else 4
    fig, axs = plt.subplots(n, 1, figsize=(9, 2.25 * n), sharex=True, squeeze=False)
    axs = axs[:, 0]
    fig.suptitle("Rotor speeds (control allocation)")
    for fl in flights:
        r = fl.records[1]
        for j in range(n):
            axs[j].plot(r["t"], r[f"w{j + 1}"], color=COLORS[fl.law], label=LAW_LABELS[fl.law])
    for j in range(n):
        axs[j].axhline(rotor_speed_max, color="k", lw=0.8, ls=":")
        axs[j].set_ylabel(f"Ω{j + 1} (rad/s)")
        axs[j].grid(True, alpha=0.3)
    axs[0].legend(loc="best", fontsize=8)
    axs[-1].set_xlabel("t (s)")
    return fig


def plot_flights(flights: Sequence[Flight], out: Path, rotor_speed_max: float) -> list[Path]:
    """attitude.png, errors.png, torques.png, rotors.png of vehicle 1, the laws overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = {"attitude.png": lambda: _attitude_figure(plt, flights),
               "errors.png": lambda: _errors_figure(plt, flights),
               "torques.png": lambda: _torques_figure(plt, flights),
               "rotors.png": lambda: _rotors_figure(plt, flights, rotor_speed_max)}
    files: list[Path] = []
    for name, make in figures.items():
        fig = make()
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=100)
        plt.close(fig)
        files.append(p)
    return files
