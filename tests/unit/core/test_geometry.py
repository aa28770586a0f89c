"""Rotor geometry: PX4's effectiveness matrix, the presets, RotorPy's Hummingbird."""

from __future__ import annotations

import math

import numpy as np
import pytest

from attctl.core.allocation import effectiveness as eq4_effectiveness
from attctl.core.geometry import (
    HUMMINGBIRD,
    HUMMINGBIRD_PX4_ORDER,
    PRESETS,
    Geometry,
    Rotor,
    hummingbird_geometry,
    preset,
)

ARM, C, B, W_MAX = 0.232, 3.13e-5, 7.5e-7 / 3.13e-5, 400.0


def test_px4_all_zero_case() -> None:
    """PX4 src/modules/control_allocator/ActuatorEffectiveness/ActuatorEffectivenessRotorsTest.cpp, AllZeroCase."""
    g = Geometry((Rotor((1.0, 1.0, 0.0), 1.0, 0.05), Rotor((-1.0, -1.0, 0.0), 1.0, 0.05),
                  Rotor((1.0, -1.0, 0.0), 1.0, -0.05), Rotor((-1.0, 1.0, 0.0), 1.0, -0.05)))
    want = np.array([
        [-1.0, 1.0, 1.0, -1.0],
        [1.0, -1.0, 1.0, -1.0],
        [0.05, 0.05, -0.05, -0.05],
        [0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0],
        [-1.0, -1.0, -1.0, -1.0],
    ])
    np.testing.assert_array_equal(g.effectiveness(), want)


def test_axis_normalised_and_bad_rotors_skipped() -> None:
    """ActuatorEffectivenessRotors::computeEffectivenessMatrix: axis normalised; axis norm <= FLT_EPSILON or
    |ct| < FLT_EPSILON leaves the rotor's column 0."""
    g = Geometry((Rotor((0.0, 0.0, 0.0), 2.0, 0.0, axis=(0.0, 0.0, -5.0)),
                  Rotor((1.0, 0.0, 0.0), 2.0, 0.1, axis=(0.0, 0.0, 0.0)),
                  Rotor((1.0, 0.0, 0.0), 1e-9, 0.1)))
    e = g.effectiveness()
    np.testing.assert_array_equal(e[:, 0], [0.0, 0.0, 0.0, 0.0, 0.0, -2.0])
    np.testing.assert_array_equal(e[:, 1:], 0.0)
    tilted = Geometry((Rotor((0.0, 0.5, 0.0), 1.0, 0.0, axis=(1.0, 0.0, -1.0)),)).effectiveness()
    s = 1.0 / math.sqrt(2.0)
    np.testing.assert_allclose(tilted[3:, 0], [s, 0.0, -s], rtol=1e-15)
    np.testing.assert_allclose(tilted[:3, 0], np.cross([0.0, 0.5, 0.0], [s, 0.0, -s]), rtol=1e-15)


def test_paper_plus_is_eq4() -> None:
    """The paper's eq. (4) M (attctl.core.allocation.effectiveness) = rows (Mx, My, Mz, −Fz) of paper_plus, ct = 1."""
    e = preset("paper_plus", ARM, 1.0, B).effectiveness()
    m = np.vstack([-e[5], e[0], e[1], e[2]])
    np.testing.assert_array_equal(m, eq4_effectiveness(ARM, B))


def test_paper_plus_spin_is_residual_sign() -> None:
    g = preset("paper_plus", ARM, 1.0, B)
    assert g.spin == (1.0, -1.0, 1.0, -1.0)
    w = np.array([100.0, 200.0, 300.0, 150.0])
    assert g.residual(w) == pytest.approx(100.0 - 200.0 + 300.0 - 150.0)
    assert g.residual_scalar(list(w)) == pytest.approx(50.0)
    batch = np.random.default_rng(0).uniform(0, 400, (7, 4))
    np.testing.assert_allclose(g.residual(batch), [g.residual_scalar(list(r)) for r in batch], rtol=1e-14)


def test_quad_x_is_px4_test_geometry() -> None:
    """quad_x with d = 1 is the geometry of PX4's ActuatorEffectivenessRotorsTest.cpp AllZeroCase (PX4's
    ROMFS/px4fmu_common/init.d/airframes/4001_quad_x rotor order and CA_ROTORn_KM signs +, +, −, −)."""
    g = preset("quad_x", math.sqrt(2.0), 1.0, 0.05)
    want = np.array([[-1, 1, 1, -1], [1, -1, 1, -1], [0.05, 0.05, -0.05, -0.05], [0, 0, 0, 0], [0, 0, 0, 0],
                     [-1, -1, -1, -1]], dtype=float)
    np.testing.assert_allclose(g.effectiveness(), want, rtol=1e-15, atol=1e-15)


def test_quad_plus_order() -> None:
    """PX4 ROMFS/px4fmu_common/init.d/airframes/5001_quad_+: 0 right, 1 left, 2 front, 3 rear; km +, +, −, −."""
    g = preset("quad_plus", 0.25, 1.0, 0.05)
    assert [r.position[:2] for r in g.rotors] == [(0.0, 0.25), (0.0, -0.25), (0.25, 0.0), (-0.25, 0.0)]
    assert [r.km for r in g.rotors] == [0.05, 0.05, -0.05, -0.05]


def test_hexa_x_is_px4_6001() -> None:
    """PX4 ROMFS/px4fmu_common/init.d/airframes/6001_hexa_x (radius 0.5): CA_ROTORn_PX/PY and KM (−0.05 where set,
    the default +0.05 elsewhere)."""
    px4 = [((0.0, 0.5), -0.05), ((0.0, -0.5), 0.05), ((0.43, -0.25), -0.05), ((-0.43, 0.25), 0.05),
           ((0.43, 0.25), 0.05), ((-0.43, -0.25), -0.05)]
    g = preset("hexa_x", 0.5, 1.0, 0.05)
    for r, ((x, y), km) in zip(g.rotors, px4, strict=True):
        assert r.position[0] == pytest.approx(x, abs=0.005)
        assert r.position[1] == pytest.approx(y, abs=1e-15)
        assert r.km == km
        assert math.hypot(r.position[0], r.position[1]) == pytest.approx(0.5, rel=1e-15)


@pytest.mark.parametrize("name", PRESETS)
def test_presets_are_balanced(name: str) -> None:
    """Every preset: equal rotors on a ring, torques zero-sum, yaw reaction alternates in sign."""
    g = preset(name, ARM, 5.0, 0.02)
    e = g.effectiveness()
    np.testing.assert_allclose(e[0:3].sum(axis=1), 0.0, atol=1e-14)
    np.testing.assert_array_equal(e[5], -5.0)
    assert sum(g.spin) == 0.0
    for r in g.rotors:
        assert math.hypot(r.position[0], r.position[1]) == pytest.approx(ARM, rel=1e-15)


def test_bad_inputs() -> None:
    with pytest.raises(ValueError):
        Geometry(())
    with pytest.raises(ValueError):
        Geometry(tuple(Rotor((0.0, 0.0, 0.0), 1.0, 0.0) for _ in range(9)))
    with pytest.raises(ValueError):
        preset("octo", 1.0, 1.0, 0.1)
    with pytest.raises(ValueError):
        preset("quad_x", -1.0, 1.0, 0.1)


def _rotorpy_f_to_tm() -> np.ndarray:
    """RotorPy's map from rotor thrusts to [T, Mx, My, Mz] (FLU), rotorpy/vehicles/multirotor.py,
    Multirotor.__init__ ("Control allocation"):
        k = k_m/k_eta
        f_to_TM = vstack((ones((1, n)), hstack([cross(rotor_pos[key], [0, 0, 1]).reshape(-1, 1)[0:2] ...]),
                          (k * rotor_dir).reshape(1, -1)))
    with the numbers of rotorpy/vehicles/hummingbird_params.py quad_params (d = 0.17, r1..r4 =
    d·(±0.70710678118, ±0.70710678118, 0), rotor_directions (1, −1, 1, −1), k_eta 5.57e-06, k_m 1.36e-07)."""
    d, s = 0.17, 0.70710678118
    pos = [d * np.array([s, s, 0.0]), d * np.array([s, -s, 0.0]), d * np.array([-s, -s, 0.0]),
           d * np.array([-s, s, 0.0])]
    rotor_dir = np.array([1.0, -1.0, 1.0, -1.0])
    k = 1.36e-07 / 5.57e-06
    return np.vstack((np.ones((1, 4)), np.hstack([np.cross(p, np.array([0, 0, 1])).reshape(-1, 1)[0:2] for p in pos]),
                      (k * rotor_dir).reshape(1, -1)))


def test_hummingbird_numbers() -> None:
    """RotorPy rotorpy/vehicles/hummingbird_params.py quad_params."""
    h = HUMMINGBIRD
    assert (h.mass, h.Ixx, h.Iyy, h.Izz) == (0.5, 3.65e-3, 3.68e-3, 7.03e-3)
    assert (h.k_eta, h.k_m, h.rotor_speed_min, h.rotor_speed_max, h.tau_m) == (5.57e-06, 1.36e-07, 0.0, 1500.0, 0.005)
    assert h.rotor_directions == (1.0, -1.0, 1.0, -1.0)
    assert h.arm_length == 0.17


def test_hummingbird_matches_rotorpy_f_to_tm() -> None:
    """hummingbird_geometry().effectiveness() realises RotorPy's wrench (rotorpy/vehicles/multirotor.py f_to_TM,
    FLU) converted to FRD (Mx same, My and Mz negated; thrust up), for random rotor thrusts (N)."""
    f_to_tm = _rotorpy_f_to_tm()
    g = hummingbird_geometry()
    e = g.effectiveness()
    ct = HUMMINGBIRD.k_eta * HUMMINGBIRD.rotor_speed_max**2
    rng = np.random.default_rng(3)
    for _ in range(100):
        f_rotorpy = rng.uniform(0.0, ct, 4)  # thrusts of RotorPy's r1..r4, N
        t, mx, my, mz = f_to_tm @ f_rotorpy
        a = f_rotorpy[list(HUMMINGBIRD_PX4_ORDER)] / ct  # PX4 order, normalised commands
        w = e @ a
        np.testing.assert_allclose([-w[5], w[0], w[1], w[2]], [t, mx, -my, -mz], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(w[3:5], 0.0, atol=1e-15)


def test_hummingbird_is_px4_quad_x_order() -> None:
    """PX4 quad-X order (0 front-right, 1 rear-left, 2 front-left, 3 rear-right) and km signs +, +, −, −
    (ROMFS/px4fmu_common/init.d/airframes/4001_quad_x)."""
    g = hummingbird_geometry()
    quadrants = [(math.copysign(1, r.position[0]), math.copysign(1, r.position[1])) for r in g.rotors]
    assert quadrants == [(1, 1), (-1, -1), (1, -1), (-1, 1)]
    assert [math.copysign(1, r.km) for r in g.rotors] == [1, 1, -1, -1]
    assert g.rotors[0].ct == pytest.approx(5.57e-6 * 1500.0**2, rel=1e-15)
    assert abs(g.rotors[0].km) == pytest.approx(1.36e-7 / 5.57e-6, rel=1e-15)
