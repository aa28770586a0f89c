"""sitl/rotorpy_plant.py without a controller: its initial attitude in RotorPy's frames and its argument checks."""

from __future__ import annotations

import numpy as np
import pytest

from attctl.core.angles import quat_to_euler
from sitl import rotorpy_plant


@pytest.mark.parametrize("angles", [(0.3, 0.0, 0.0), (0.0, 0.3, 0.0), (0.0, 0.0, 0.5), (0.39, 0.25, 0.3),
                                    (-1.0, 0.7, -2.5)])
def test_initial_attitude_reads_back_through_rotorpys_own_conversion(angles: tuple[float, float, float]) -> None:
    """What the launcher gives RotorPy (FLU body in ENU, scalar last) is what RotorPy's HIL_STATE_QUATERNION
    conversion (`Ardupilot._quaternion_rotorpy_to_aerospace`) turns back into the same FRD/NED Euler angles."""
    from rotorpy.vehicles.ardupilot_multirotor import Ardupilot

    q = rotorpy_plant.rotorpy_quaternion(*angles)
    back = quat_to_euler(np.asarray(Ardupilot._quaternion_rotorpy_to_aerospace(q)))
    np.testing.assert_allclose(back, angles, atol=1e-12)


def test_a_roll_tilts_rotorpys_body_about_its_forward_axis() -> None:
    """Frames, independently of RotorPy's conversion: roll φ > 0 is right wing down (FRD), so the body's left
    axis (FLU y) tips up: its ENU z is sin φ; yaw 0 in NED faces north, ENU +y."""
    from scipy.spatial.transform import Rotation

    phi = 0.3
    rot = Rotation.from_quat(rotorpy_plant.rotorpy_quaternion(phi, 0.0, 0.0))
    left_in_enu = rot.apply([0.0, 1.0, 0.0])
    assert left_in_enu[2] == pytest.approx(np.sin(phi))
    forward_in_enu = rot.apply([1.0, 0.0, 0.0])  # yaw 0 in NED: facing north = ENU +y
    np.testing.assert_allclose(forward_in_enu, [0.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("argv", [["--host", "0.0.0.0"], ["--attitude", "nan", "0", "0"], ["--dt", "0"],
                                  ["--rates", "0", "inf", "0"], ["--port", "70000"], ["--duration", "-1"]])
def test_bad_arguments_exit_2_naming_the_option(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert rotorpy_plant.main(argv) == 2
    assert argv[0] in capsys.readouterr().err
