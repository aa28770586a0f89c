"""On the rigid-body SITL (p, q, r are body rates, not Euler rates) the paper's p = φ̇ assumption
breaks down on the paper's large-angle trajectory; `controller.kinematics: euler` restores tracking."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from daemon_harness import free_udp_port, read_state, start_daemon, start_sitl  # noqa: E402


def _fly(tmp_path: Path, kinematics: str) -> np.ndarray:
    sim_port = free_udp_port()
    state = tmp_path / f"state_{kinematics}.csv"
    sitl = start_sitl(tmp_path, sim_port, "sim.speed=max", "sim.duration=6", "plant.model=rigid_body",
                      name=f"sitl_{kinematics}")
    d = start_daemon(tmp_path, sim_port, free_udp_port(), "mode=TRAJECTORY", "safety.auto_arm=true",
                     f"controller.kinematics={kinematics}", f"record.state_file={state}", name=f"d_{kinematics}")
    try:
        assert sitl.p.wait(90) == 0, sitl.text()[-1000:]
        assert d.interrupt() == 0, d.text()[-1000:]
    finally:
        d.close()
        sitl.close()
    cols = read_state(state)
    t = np.array(cols["t"])
    z1 = np.abs(np.stack([cols["z1_roll"], cols["z1_pitch"], cols["z1_yaw"]], axis=1))
    return z1[t > 4.0].max(axis=0)


def test_euler_kinematics_tracks_rigid_body(tmp_path: Path) -> None:
    euler = _fly(tmp_path, "euler")
    paper = _fly(tmp_path, "paper")
    assert (euler < 0.01).all(), euler
    assert paper.max() > 10 * euler.max(), (paper, euler)
