"""Draw docs/foxglove-layout.json's panels from an MCAP file with matplotlib (the Foxglove app needs a GUI).

    python docs/mcap_plot.py FLIGHT.mcap [-o docs/foxglove-mcap.png] [--prefix attctl/1]

Same panels, same message paths (attctl.telemetry.tool.layout.PANELS), same x axis as the layout's Plot panels:
receive time (the MCAP log time) in seconds since the first message of the file. Reads files cut short
too (a recorder killed with SIGKILL), up to their last chunk. Needs the plot and mcap extras.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from attctl.telemetry.tool.layout import PANELS, evaluate, full_path, parse_path  # noqa: E402
from attctl.telemetry.tool.recording import read_mcap  # noqa: E402


def load(path: Path) -> dict[str, list[tuple[int, dict]]]:
    """topic → [(log_time ns, payload)] in file order."""
    out: dict[str, list[tuple[int, dict]]] = defaultdict(list)
    for _schema, channel, message in read_mcap(path):
        out[channel.topic].append((message.log_time, json.loads(message.data)))
    return out


def plot(data: dict[str, list[tuple[int, dict]]], prefix: str, out: Path, title: str) -> None:
    t0 = min((msgs[0][0] for msgs in data.values() if msgs), default=0)
    rows = (len(PANELS) + 1) // 2
    fig, axes = plt.subplots(rows, 2, figsize=(13, 3.0 * rows), squeeze=False)
    for ax, panel in zip(axes.flat, PANELS, strict=False):
        ax.set_title(panel.title, fontsize=10)
        if panel.kind == "RawMessages":
            msgs = data.get(f"{prefix}/{panel.raw_topic}", [])
            text = json.dumps(msgs[-1][1], indent=1)[:900] if msgs else "(no message)"
            ax.text(0.01, 0.98, text, va="top", ha="left", family="monospace", fontsize=6.5, transform=ax.transAxes)
            ax.set_axis_off()
            continue
        for s in panel.series:
            topic, parts = parse_path(full_path(prefix, s.path))
            pts = [((ns - t0) / 1e9, evaluate(p, parts)) for ns, p in data.get(topic, [])]
            pts = [(x, y) for x, y in pts if isinstance(y, (int, float)) and not isinstance(y, bool)]
            if pts:
                xs, ys = zip(*pts, strict=True)
                ax.plot(xs, ys, color=s.color, lw=1.2, ls="--" if s.dashed else "-", label=s.label,
                        marker="." if len(pts) < 30 else None)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        ax.set_xlabel("receive time (s)", fontsize=8)
        ax.tick_params(labelsize=8)
    for ax in list(axes.flat)[len(PANELS):]:
        ax.set_axis_off()
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mcap", type=Path)
    ap.add_argument("-o", "--out", type=Path, default=Path("foxglove-mcap.png"))
    ap.add_argument("--prefix", help="vehicle key prefix (default: the first attctl/<sysid>/state in the file)")
    args = ap.parse_args(argv)
    data = load(args.mcap)
    prefix = args.prefix or next((t.rsplit("/", 1)[0] for t in data if t.endswith("/state")), "attctl/1")
    n = sum(len(v) for v in data.values())
    plot(data, prefix, args.out, f"{args.mcap.name}: {prefix}, {n} messages on {len(data)} channels "
                                 "(panels of docs/foxglove-layout.json)")
    print(f"{args.out}: {len(PANELS)} panels from {n} messages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
