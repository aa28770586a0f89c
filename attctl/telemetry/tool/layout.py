"""The Foxglove layout of docs/foxglove-layout.json, and the message paths it plots (pure: no I/O).

`PANELS` is the one description of what a tuning session looks at — attitude vs reference per axis,
the tracking error z1, torques commanded vs applied, rotor speeds, loop lateness and compute time, the
raw status — used both by `foxglove_layout()` (the JSON Foxglove imports: Layouts → Import from file)
and by docs/mcap_plot.py (the same panels drawn with matplotlib from an MCAP file).

Message paths follow Foxglove's syntax, topic then fields: `attctl/1/state.attitude[0]`. The topic is
the zenoh key itself (no leading '/': zenoh keys have none, and Foxglove's path grammar accepts topic
names without one). `evaluate(payload, path)` reads such a path from a decoded sample.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any

AXES = ("φ roll", "θ pitch", "ψ yaw")
COLORS = ("#4e98e2", "#f5774d", "#61cbff", "#a395e2", "#f7df71", "#5cd6a9")


@dataclass(frozen=True)
class Series:
    path: str  # relative to the vehicle prefix: "state.attitude[0]"
    label: str
    color: str
    dashed: bool = False  # drawn dashed by docs/mcap_plot.py (Foxglove's Plot panel has no line styles)


@dataclass(frozen=True)
class PanelSpec:
    panel_id: str  # "Plot!roll"
    title: str
    series: tuple[Series, ...] = ()
    raw_topic: str = ""  # for a RawMessages panel: the key suffix ("status")

    @property
    def kind(self) -> str:
        return self.panel_id.split("!", 1)[0]


def _axis_panel(i: int, name: str) -> PanelSpec:
    axis = AXES[i]
    return PanelSpec(f"Plot!{name}", f"{axis}: attitude vs reference (rad)",
                     (Series(f"state.attitude[{i}]", f"{axis.split()[0]} attitude", COLORS[0]),
                      Series(f"state.ref[{i}]", f"{axis.split()[0]}_d reference", COLORS[1], dashed=True)))


PANELS: tuple[PanelSpec, ...] = (
    _axis_panel(0, "roll"),
    _axis_panel(1, "pitch"),
    _axis_panel(2, "yaw"),
    PanelSpec("Plot!z1", "tracking error z1 = ξ − ξ_d (rad)",
              tuple(Series(f"state.z1[{i}]", f"z1 {AXES[i].split()[1]}", COLORS[i]) for i in range(3))),
    PanelSpec("Plot!torque", "torque commanded vs applied (N·m)",
              tuple(Series(f"state.{f}[{i}]", f"u{i + 2} {'cmd' if f == 'torque' else 'applied'}",
                           COLORS[i + (3 if f == "torque_applied" else 0)], dashed=f == "torque_applied")
                    for f in ("torque", "torque_applied") for i in range(3))),
    PanelSpec("Plot!rotors", "rotor speeds Ω1..Ω4 (rad/s)",
              tuple(Series(f"state.rotor_speed[{i}]", f"Ω{i + 1}", COLORS[i]) for i in range(4))),
    PanelSpec("Plot!lateness", "loop: tick lateness and compute time (µs)",
              (Series("loop.lateness_us.p50", "lateness p50", COLORS[0]),
               Series("loop.lateness_us.p99", "lateness p99", COLORS[1]),
               Series("loop.lateness_us.max", "lateness max", COLORS[2]),
               Series("loop.compute_us.p99", "compute p99", COLORS[3]))),
    PanelSpec("RawMessages!status", "status", raw_topic="status"),
)


def full_path(prefix: str, rel: str) -> str:
    """"attctl/1" + "state.attitude[0]" → "attctl/1/state.attitude[0]"."""
    return f"{prefix}/{rel}"


_PART = re.compile(r"\.([A-Za-z0-9_]+)|\[(-?\d+)\]")


def parse_path(path: str) -> tuple[str, list[str | int]]:
    """("attctl/1/state", ["attitude", 0]) for "attctl/1/state.attitude[0]" (fields and indexes only)."""
    topic, dot, rest = path.partition(".")
    parts: list[str | int] = []
    pos = 0
    rest = dot + rest
    while pos < len(rest):
        m = _PART.match(rest, pos)
        if m is None:
            raise ValueError(f"unsupported message path {path!r} at {rest[pos:]!r}")
        parts.append(m.group(1) if m.group(1) is not None else int(m.group(2)))
        pos = m.end()
    return topic, parts


def evaluate(payload: Any, parts: list[str | int]) -> Any:
    """The value at `parts` in `payload`, or None where the path does not exist."""
    v = payload
    for p in parts:
        if isinstance(p, int):
            if not isinstance(v, list) or not -len(v) <= p < len(v):
                return None
        elif not isinstance(v, dict) or p not in v:
            return None
        v = v[p]
    return v


def _plot_config(panel: PanelSpec, prefix: str) -> dict:
    return {
        "paths": [{"value": full_path(prefix, s.path), "enabled": True, "timestampMethod": "receiveTime",
                   "label": s.label, "color": s.color, "showLine": True, "lineSize": 1.5} for s in panel.series],
        "showLegend": True,
        "legendDisplay": "floating",
        "showPlotValuesInLegend": False,
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "isSynced": True,
        "xAxisVal": "timestamp",
        "sidebarDimension": 240,
        "foxglovePanelTitle": panel.title,
    }


def _raw_config(panel: PanelSpec, prefix: str) -> dict:
    return {"topicPath": f"{prefix}/{panel.raw_topic}", "diffEnabled": False, "diffMethod": "custom",
            "diffTopicPath": "", "showFullMessageForDiff": False, "foxglovePanelTitle": panel.title}


def mosaic(ids: list[str], columns: int = 2) -> Any:
    """Foxglove's panel tree: rows of `columns` panels, rows stacked with equal heights."""
    rows = [ids[i:i + columns] for i in range(0, len(ids), columns)]

    def split(items: list[Any], direction: str) -> Any:
        if len(items) == 1:
            return items[0]
        return {"first": items[0], "second": split(items[1:], direction), "direction": direction,
                "splitPercentage": round(100.0 / len(items), 3)}

    return split([split(r, "row") for r in rows], "column")


def foxglove_layout(prefix: str = "attctl/1") -> dict:
    """The layout JSON (the format the Foxglove app exports and imports) for vehicle `prefix`."""
    config = {p.panel_id: (_plot_config(p, prefix) if p.kind == "Plot" else _raw_config(p, prefix))
              for p in PANELS}
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1.0},
            "layout": mosaic([p.panel_id for p in PANELS])}


def layout_json(prefix: str = "attctl/1") -> str:
    """docs/foxglove-layout.json's text."""
    return json.dumps(foxglove_layout(prefix), indent=2, ensure_ascii=False) + "\n"


if __name__ == "__main__":  # python -m attctl.telemetry.tool.layout [PREFIX] > docs/foxglove-layout.json
    import sys

    sys.stdout.write(layout_json(sys.argv[1] if len(sys.argv) > 1 else "attctl/1"))
