"""On the rigid-body SITL (p, q, r are body rates, not Euler rates) the paper's p = φ̇ assumption
breaks down on the paper's large-angle trajectory; `controller.kinematics: euler` restores tracking."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from testkit import Harness, read_state


def _fly(tmp_path: Path, harness: Harness, kinematics: str) -> np.ndarray:
    state = tmp_path / f"state_{kinematics}.csv"
    sitl = harness.sitl("sim.speed=max", "sim.duration=6", "plant.model=rigid_body", name=f"sitl_{kinematics}")
    d = harness.daemon(sitl, None, "mode=TRAJECTORY", "safety.auto_arm=true",
                       f"controller.kinematics={kinematics}", f"record.state_file={state}", name=f"d_{kinematics}")
    try:
        assert sitl.wait(90) == 0, sitl.text()[-1000:]
        assert d.stop() == 0, d.text()[-1000:]
    finally:
        d.close()
        sitl.close()
    cols = read_state(state)
    t = np.array(cols["t"])
    z1 = np.abs(np.stack([cols["z1_roll"], cols["z1_pitch"], cols["z1_yaw"]], axis=1))
    return z1[t > 4.0].max(axis=0)


def test_euler_kinematics_tracks_rigid_body(tmp_path: Path, harness: Harness) -> None:
    euler = _fly(tmp_path, harness, "euler")
    paper = _fly(tmp_path, harness, "paper")
    assert (euler < 0.01).all(), euler
    assert paper.max() > 10 * euler.max(), (paper, euler)
