"""The `rotorpy_hummingbird` airframe preset (RotorPy's Hummingbird in RotorPy's own rotor order, what its
PX4Multirotor takes HIL_ACTUATOR_CONTROLS.controls[i] as) and `controller.kinematics: auto`."""

from __future__ import annotations

import numpy as np
import pytest

from attctl.config.schema import ConfigError, load_config
from attctl.config.sections import AttctlConfig
from attctl.core.geometry import HUMMINGBIRD, HUMMINGBIRD_PX4_ORDER, hummingbird_geometry


def _airframe(preset: str) -> AttctlConfig:
    return load_config(AttctlConfig, None, [f"airframe.preset={preset}"])


def test_preset_is_the_hummingbird_in_rotorpys_order() -> None:
    rp, px4 = _airframe("rotorpy_hummingbird").airframe, _airframe("hummingbird").airframe
    assert (rp.mass, rp.inertia, rp.rotor_speed_max) == (px4.mass, px4.inertia, px4.rotor_speed_max)
    assert rp.mass == HUMMINGBIRD.mass and rp.rotor_speed_max == HUMMINGBIRD.rotor_speed_max
    g, g_px4 = rp.geometry(), px4.geometry()
    # output i of the PX4-order preset is RotorPy's rotor HUMMINGBIRD_PX4_ORDER[i]
    np.testing.assert_allclose(g.effectiveness()[:, list(HUMMINGBIRD_PX4_ORDER)], g_px4.effectiveness())
    s = 0.17 * 0.70710678118
    expect = [(s, -s, 0.0), (s, s, 0.0), (-s, s, 0.0), (-s, -s, 0.0)]  # FRD: r1 front-left, r2 front-right, ...
    np.testing.assert_allclose([r.position for r in g.rotors], expect, atol=1e-12)
    assert [np.sign(r.km) for r in g.rotors] == [-1.0, 1.0, -1.0, 1.0]  # r1, r3 clockwise from above


def test_bad_order_is_refused() -> None:
    with pytest.raises(ValueError, match="permutation"):
        hummingbird_geometry(order=(0, 0, 1, 2))


def test_effectiveness_matches_rotorpys_own_wrench() -> None:
    """Rotor speeds through RotorPy's Multirotor.compute_body_wrench (FLU, no airspeed) give the torque our
    effectiveness says, in FRD (x, −y, −z), rotor i ↔ RotorPy's r(i+1): the preset is what RotorPy flies."""
    from rotorpy.vehicles.hummingbird_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    vehicle = Multirotor(quad_params, aero=False)
    g = _airframe("rotorpy_hummingbird").airframe.geometry()
    rng = np.random.default_rng(7)
    for _ in range(5):
        speeds = rng.uniform(300.0, 1400.0, 4)
        _, m_flu = vehicle.compute_body_wrench(np.zeros(3), speeds, np.zeros(3))
        ours = g.effectiveness() @ (speeds / HUMMINGBIRD.rotor_speed_max) ** 2  # [Mx, My, Mz, Fx, Fy, Fz] FRD
        torque_frd = np.array([m_flu[0], -m_flu[1], -m_flu[2]])
        np.testing.assert_allclose(ours[:3], torque_frd, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(("sets", "expect"), [
    ([], "paper"),  # attctl's UDP link: our SITL's paper plant (the reproduction)
    (["links.sim=tcp:127.0.0.1:4560"], "euler"),  # PX4's simulator interface: a rigid body
    (["links.sim=tcp:127.0.0.1:4560", "controller.kinematics=paper"], "paper"),
    (["controller.kinematics=euler"], "euler"),
])
def test_kinematics_auto_resolves_by_the_sim_link(sets: list[str], expect: str) -> None:
    cfg = load_config(AttctlConfig, None, sets)
    assert cfg.kinematics() == expect
    given = [s.split("=", 1)[1] for s in sets if s.startswith("controller.kinematics=")]
    assert cfg.controller.kinematics == (given[0] if given else "auto")  # the key keeps what was written


def test_bad_kinematics_is_refused() -> None:
    with pytest.raises(ConfigError, match="controller.kinematics"):
        load_config(AttctlConfig, None, ["controller.kinematics=rigid"])
