"""`attctl demo --airframe` end to end: real `attctl sitl` + `attctl run` subprocesses flying the paper's
trajectories on PX4's rotor layouts (HIL_ACTUATOR_CONTROLS in the airframe's output order, N outputs), and a
hexa with one rotor stopped (`--rotor-failure`: the SITL stops it, the daemon's allocation leaves it out)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow


def _demo(out: Path, *args: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "attctl", "demo", "--duration", "5", "--no-plots", "--out", str(out),
                           *args], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads((out / "metrics.json").read_text())


def _record(out: Path) -> list[dict[str, str]]:
    with open(out / "state_nftbsc.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize(("airframe", "rotors"), [("quad_x", 4), ("hexa_x", 6)])
def test_the_demo_flies_px4_layouts(tmp_path: Path, airframe: str, rotors: int) -> None:
    doc = _demo(tmp_path, "--airframe", airframe)
    assert doc["airframe"] == {"preset": airframe, "rotors": rotors, "failed_rotors": []}
    for axis in ("roll", "pitch", "yaw"):
        m = doc["laws"]["nftbsc"][axis]
        assert m["settle_time_s"] is not None and m["settle_time_s"] < 3.0, (axis, m)
        assert m["final_error"] < 0.01, (axis, m)
    rows = _record(tmp_path)
    assert [k for k in rows[0] if k.startswith("w")] == [f"w{i}" for i in range(1, rotors + 1)]


def test_the_hexa_flies_with_a_rotor_stopped(tmp_path: Path) -> None:
    doc = _demo(tmp_path, "--airframe", "hexa_x", "--rotor-failure", "1")
    assert doc["airframe"] == {"preset": "hexa_x", "rotors": 6, "failed_rotors": [1]}
    for axis in ("roll", "pitch"):  # yaw is given up: a PNPNPN hexa with a rotor out cannot hold it
        m = doc["laws"]["nftbsc"][axis]
        assert m["settle_time_s"] is not None and m["final_error"] < 0.01, (axis, m)
    rows = _record(tmp_path)
    armed = [r for r in rows if r["armed"] == "1"]
    assert armed and all(float(r["w1"]) == 0.0 for r in armed)
    # the opposite rotor is not idled with it (PX4's re-solve would): it carries thrust most of the time
    assert sum(float(r["w2"]) > 0.0 for r in armed) > 0.8 * len(armed)
