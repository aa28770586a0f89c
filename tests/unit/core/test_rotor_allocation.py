"""PX4 sequential-desaturation allocation: PX4's own test vectors, the eq. (4) mixer, the twins, properties."""

from __future__ import annotations

import math

import numpy as np
import pytest

from attctl.core.allocation import DEMAND_LIMIT, ScalarMixer
from attctl.core.geometry import PRESETS, Geometry, Rotor, hummingbird_geometry, preset
from attctl.core.model import Airframe
from attctl.core.rotor_allocation import (
    P_FAST,
    P_HEADER,
    RotorAllocator,
    ScalarRotorAllocator,
    allocate_flat,
    build_params,
)

ARM, C, B, W_MAX = 0.232, 3.13e-5, 7.5e-7 / 3.13e-5, 400.0
CT = C * W_MAX**2  # N per rotor at Ω_max
PX4_TOL = 1e-4  # PX4's is_similar / matrix::isEqual tolerance

# ---------------------------------------------------------------------------------------------------------------
# PX4 src/modules/control_allocator/ControlAllocation/ControlAllocationSequentialDesaturationTest.cpp, the 2024
# version (commit 43d22773): the ActuatorEffectivenessRotorsTest quad (rotors (1,1) km 0.05, (−1,−1) 0.05,
# (1,−1) −0.05, (−1,1) −0.05), setEffectivenessMatrix(..., UPDATE_NORMALIZATION_SCALE = false): the raw
# pseudo-inverse; actuators [0, 1]; MC_AIRMODE 0; control_sp [roll, pitch, yaw, Fx, Fy, Fz].
# (Its AirmodeDisabledThrustReductionDisabled* tests use set_disable_thrust_reduction, not modelled here.)
# ---------------------------------------------------------------------------------------------------------------


def _px4_2024_allocator() -> ScalarRotorAllocator:
    g = Geometry((Rotor((1.0, 1.0, 0.0), 1.0, 0.05), Rotor((-1.0, -1.0, 0.0), 1.0, 0.05),
                  Rotor((1.0, -1.0, 0.0), 1.0, -0.05), Rotor((-1.0, 1.0, 0.0), 1.0, -0.05)))
    return ScalarRotorAllocator(g, 0.0, 1.0, airmode=0, normalize=False)


PX4_2024 = {
    "AirmodeDisabledOnlyYaw": ((0, 0, 1, 0, 0, 0), (0.0, 0.0, 0.0, 0.0)),
    "AirmodeDisabledThrustZ": ((0, 0, 0, 0, 0, -0.75), (0.1875,) * 4),
    "AirmodeDisabledThrustAndYaw": ((0, 0, 0.02, 0, 0, -0.75), (0.2875, 0.2875, 0.0875, 0.0875)),
    "AirmodeDisabledThrustAndSaturatedYaw": ((0, 0, 0.25, 0, 0, -0.75), (0.375, 0.375, 0.0, 0.0)),
    "AirmodeDisabledThrustAndPitch": ((0, 0.1, 0, 0, 0, -0.75), (0.2125, 0.1625, 0.2125, 0.1625)),
    # yaw_diff = 1 + MINIMUM_YAW_MARGIN − 0.8 = 0.35: 0.8 ± 0.35 − 0.15
    "AirmodeDisabledReducedThrustAndYaw": ((0, 0, 1, 0, 0, -3.2), (1.0, 1.0, 0.3, 0.3)),
    # overage = 0.75 + 0.5 − 1 = 0.25: 0.75 ± 0.5 − 0.25
    "AirmodeDisabledReducedThrustAndPitch": ((0, 2, 0, 0, 0, -3.0), (1.0, 0.0, 1.0, 0.0)),
}


@pytest.mark.parametrize("name", list(PX4_2024))
def test_px4_2024_vectors(name: str) -> None:
    """ControlAllocationSequentialDesaturationTest.cpp (2024),
    TEST(ControlAllocationSequentialDesaturationTest, <name>)."""
    control, want = PX4_2024[name]
    np.testing.assert_allclose(_px4_2024_allocator().actuators(control), want, atol=PX4_TOL)


# ---------------------------------------------------------------------------------------------------------------
# The same file, 2025 version: fixture ControlAllocationSequentialDesaturationTestQuadX — rotors (1,1), (−1,1),
# (−1,−1), (1,−1) ("clockwise motor numbering"), km 1, −1, 1, −1, ct 1, update_normalization_scale = true,
# setNormalizeRPY not called (false): thrust normalised, roll/pitch/yaw raw. allocate(roll, pitch, yaw, thrust_z).
# ---------------------------------------------------------------------------------------------------------------


def _px4_quadx(airmode: int) -> ScalarRotorAllocator:
    g = Geometry((Rotor((1.0, 1.0, 0.0), 1.0, 1.0), Rotor((-1.0, 1.0, 0.0), 1.0, -1.0),
                  Rotor((-1.0, -1.0, 0.0), 1.0, 1.0), Rotor((1.0, -1.0, 0.0), 1.0, -1.0)))
    return ScalarRotorAllocator(g, 0.0, 1.0, airmode=airmode, normalize=True, normalize_rpy=False)


def _px4_alloc(al: ScalarRotorAllocator, roll: float, pitch: float, yaw: float,
               thrust_z: float) -> tuple[float, ...]:
    return al.actuators((roll, pitch, yaw, 0.0, 0.0, thrust_z))


QUADX_CASES = {  # TEST_F name: (airmode, [((roll, pitch, yaw, thrust_z), expected actuators)])
    "Zero": (0, [((0, 0, 0, 0), (0, 0, 0, 0))]),
    "RollPitchYaw": (0, [((1, 0, 0, -.5), (.25, .25, .75, .75)), ((-1, 0, 0, -.5), (.75, .75, .25, .25)),
                         ((0, 1, 0, -.5), (.75, .25, .25, .75)), ((0, -1, 0, -.5), (.25, .75, .75, .25)),
                         ((0, 0, 1, -.5), (.75, .25, .75, .25)), ((0, 0, -1, -.5), (.25, .75, .25, .75))]),
    # "a special case to deprioritize yaw down to 30% authority with maximum thrust" (mixYaw's 15 % margin)
    "RollPitchYawFullThrust": (0, [((1, 0, 0, -1), (.5, .5, 1, 1)), ((-1, 0, 0, -1), (1, 1, .5, .5)),
                                   ((0, 1, 0, -1), (1, .5, .5, 1)), ((0, -1, 0, -1), (.5, 1, 1, .5)),
                                   ((0, 0, 1, -1), (1, .7, 1, .7)), ((0, 0, -1, -1), (.7, 1, .7, 1))]),
    "RollPitchYawZeroThrust": (0, [((r, p, y, 0), (0, 0, 0, 0)) for r, p, y in
                                   ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))]),
    "RollPitchYawZeroThrustAirmodeRP": (1, [((1, 0, 0, 0), (0, 0, .5, .5)), ((-1, 0, 0, 0), (.5, .5, 0, 0)),
                                            ((0, 1, 0, 0), (.5, 0, 0, .5)), ((0, -1, 0, 0), (0, .5, .5, 0)),
                                            ((0, 0, 1, 0), (0, 0, 0, 0)), ((0, 0, -1, 0), (0, 0, 0, 0))]),
    "RollPitchYawZeroThrustAirmodeRPY": (2, [((1, 0, 0, 0), (0, 0, .5, .5)), ((-1, 0, 0, 0), (.5, .5, 0, 0)),
                                             ((0, 1, 0, 0), (.5, 0, 0, .5)), ((0, -1, 0, 0), (0, .5, .5, 0)),
                                             ((0, 0, 1, 0), (.5, 0, .5, 0)), ((0, 0, -1, 0), (0, .5, 0, .5))]),
    "AirmodeDisabledOnlyYaw": (0, [((0, 0, 1, 0), (0, 0, 0, 0))]),
    "AirmodeDisabledThrustZ": (0, [((0, 0, 0, -.75), (.75, .75, .75, .75))]),
    "AirmodeDisabledThrustAndYaw": (0, [((0, 0, .02, -.75), (.755, .745, .755, .745))]),
    "AirmodeDisabledThrustAndSaturatedYaw": (0, [((0, 0, 1, -.75), (1, .5, 1, .5))]),
    "AirmodeDisabledThrustAndPitch": (0, [((0, .1, 0, -.75), (.775, .725, .725, .775))]),
    "AirmodeDisabledReducedThrustAndYaw": (0, [((0, 0, 1, -3.2), (1, .7, 1, .7))]),  # 1 − 2·MINIMUM_YAW_MARGIN
    "AirmodeDisabledReducedThrustAndPitch": (0, [((0, 2, 0, -3), (1, 0, 0, 1))]),
}


@pytest.mark.parametrize("name", list(QUADX_CASES))
def test_px4_2025_quadx(name: str) -> None:
    """ControlAllocationSequentialDesaturationTest.cpp (2025), TEST_F(ControlAllocationSequentialDesaturationTestQuadX,
    <name>)."""
    airmode, cases = QUADX_CASES[name]
    al = _px4_quadx(airmode)
    for (r, p, y, t), want in cases:
        np.testing.assert_allclose(_px4_alloc(al, r, p, y, t), want, atol=PX4_TOL, err_msg=str((r, p, y, t)))


def test_px4_2025_collective_thrust() -> None:
    """TEST_F(ControlAllocationSequentialDesaturationTestQuadX, CollectiveThrust): thrust 0, 0.1, ... (float32)."""
    al = _px4_quadx(0)
    thrust = np.float32(0.0)
    count = 0
    while thrust <= np.float32(1.0) + np.finfo(np.float32).eps:
        t = float(thrust)
        np.testing.assert_allclose(_px4_alloc(al, 0, 0, 0, -t), (t,) * 4, atol=PX4_TOL)
        thrust = np.float32(thrust + np.float32(0.1))
        count += 1
    assert count == 11


# PreviousMixingTests{NoAirmode, AirmodeRP, AirmodeRPY}: 13 (roll, pitch, yaw) × thrust_z −(0, 0.1, 0.45, 0.9, 1),
# numbered 1..65 in PX4's file in this order.
PREV_RPY = ((0, 0, 0), (-.05, 0, 0), (.05, -.05, 0), (.05, .05, -.025), (0, .2, -.025), (.2, .05, .09),
            (-.125, .02, .04), (1, 0, 0), (0, -1, 0), (0, 0, 1), (1, 1, -1), (-1, .9, -.9), (-1, .9, 0))
PREV_THRUST = (0.0, 0.1, 0.45, 0.9, 1.0)
_Z = (0, 0, 0, 0)
PREV_EXPECTED = {
    0: [_Z, (.1,) * 4, (.45,) * 4, (.9,) * 4, (1,) * 4,
        _Z, (.1125, .1125, .0875, .0875), (.4625, .4625, .4375, .4375), (.9125, .9125, .8875, .8875),
        (1, 1, .975, .975),
        _Z, (.075, .1, .125, .1), (.425, .45, .475, .45), (.875, .9, .925, .9), (.95, .975, 1, .975),
        _Z, (.09375, .08125, .09375, .13125), (.44375, .43125, .44375, .48125), (.89375, .88125, .89375, .93125),
        (.9625, .95, .9625, 1),
        _Z, (.14375, .05625, .04375, .15625), (.49375, .40625, .39375, .50625), (.94375, .85625, .84375, .95625),
        (.9875, .9, .8875, 1),
        _Z, (.085, .015, .16, .14), (.435, .365, .51, .49), (.885, .815, .96, .94), (.9225, .8525, .9975, .9775),
        _Z, (.14625, .11625, .07375, .06375), (.49625, .46625, .42375, .41375), (.94625, .91625, .87375, .86375),
        (1, .97, .9275, .9175),
        _Z, (0, 0, .2, .2), (.2, .2, .7, .7), (.5, .5, 1, 1), (.5, .5, 1, 1),
        _Z, (0, .2, .2, 0), (.2, .7, .7, .2), (.5, 1, 1, .5), (.5, 1, 1, .5),
        _Z, (.2, 0, .2, 0), (.7, .2, .7, .2), (1, .5, 1, .5), (1, .7, 1, .7),
        _Z, (.2, 0, 0, .2), (.1, .1, 0, 1), (.2, 0, .2, 1), (.2, 0, .2, 1),
        _Z, (.2, 0, 0, .2), (.9, .45, 0, .45), (.95, .6, 0, .55), (.95, .6, 0, .55),
        _Z, (.2, 0, 0, .2), (.9, .45, 0, .45), (1, .55, .05, .5), (1, .55, .05, .5)],
    1: [_Z, (.1,) * 4, (.45,) * 4, (.9,) * 4, (1,) * 4,
        (.025, .025, 0, 0), (.1125, .1125, .0875, .0875), (.4625, .4625, .4375, .4375), (.9125, .9125, .8875, .8875),
        (1, 1, .975, .975),
        (0, .025, .05, .025), (.075, .1, .125, .1), (.425, .45, .475, .45), (.875, .9, .925, .9), (.95, .975, 1, .975),
        (.01875, .00625, .01875, .05625), (.09375, .08125, .09375, .13125), (.44375, .43125, .44375, .48125),
        (.89375, .88125, .89375, .93125), (.9625, .95, .9625, 1),
        (.1, 0, 0, .1), (.14375, .05625, .04375, .15625), (.49375, .40625, .39375, .50625),
        (.94375, .85625, .84375, .95625), (.9875, .9, .8875, 1),
        (.025, 0, .1, .125), (.085, .015, .16, .14), (.435, .365, .51, .49), (.885, .815, .96, .94),
        (.9225, .8525, .9975, .9775),
        (.0825, .0525, .01, 0), (.14625, .11625, .07375, .06375), (.49625, .46625, .42375, .41375),
        (.94625, .91625, .87375, .86375), (1, .97, .9275, .9175),
        (0, 0, .5, .5), (0, 0, .5, .5), (.2, .2, .7, .7), (.5, .5, 1, 1), (.5, .5, 1, 1),
        (0, .5, .5, 0), (0, .5, .5, 0), (.2, .7, .7, .2), (.5, 1, 1, .5), (.5, 1, 1, .5),
        _Z, (.2, 0, .2, 0), (.7, .2, .7, .2), (1, .5, 1, .5), (1, .7, 1, .7),
        (.2, 0, .2, 1), (.2, 0, .2, 1), (.2, 0, .2, 1), (.2, 0, .2, 1), (.2, 0, .2, 1),
        (.95, .5, 0, .45), (.95, .5, 0, .45), (.95, .5, 0, .45), (.95, .6, 0, .55), (.95, .6, 0, .55),
        (.95, .5, 0, .45), (.95, .5, 0, .45), (.95, .5, 0, .45), (1, .55, .05, .5), (1, .55, .05, .5)],
    2: [_Z, (.1,) * 4, (.45,) * 4, (.9,) * 4, (1,) * 4,
        (.025, .025, 0, 0), (.1125, .1125, .0875, .0875), (.4625, .4625, .4375, .4375), (.9125, .9125, .8875, .8875),
        (1, 1, .975, .975),
        (0, .025, .05, .025), (.075, .1, .125, .1), (.425, .45, .475, .45), (.875, .9, .925, .9), (.95, .975, 1, .975),
        (.0125, 0, .0125, .05), (.09375, .08125, .09375, .13125), (.44375, .43125, .44375, .48125),
        (.89375, .88125, .89375, .93125), (.9625, .95, .9625, 1),
        (.1, .0125, 0, .1125), (.14375, .05625, .04375, .15625), (.49375, .40625, .39375, .50625),
        (.94375, .85625, .84375, .95625), (.9875, .9, .8875, 1),
        (.07, 0, .145, .125), (.085, .015, .16, .14), (.435, .365, .51, .49), (.885, .815, .96, .94),
        (.925, .855, 1, .98),
        (.0825, .0525, .01, 0), (.14625, .11625, .07375, .06375), (.49625, .46625, .42375, .41375),
        (.94625, .91625, .87375, .86375), (1, .97, .9275, .9175),
        (0, 0, .5, .5), (0, 0, .5, .5), (.2, .2, .7, .7), (.5, .5, 1, 1), (.5, .5, 1, 1),
        (0, .5, .5, 0), (0, .5, .5, 0), (.2, .7, .7, .2), (.5, 1, 1, .5), (.5, 1, 1, .5),
        (.5, 0, .5, 0), (.5, 0, .5, 0), (.7, .2, .7, .2), (1, .5, 1, .5), (1, .5, 1, .5),
        (0, 0, 0, 1), (0, 0, 0, 1), (0, 0, 0, 1), (0, 0, 0, 1), (0, 0, 0, 1),
        (.95, .95, 0, .9), (.95, .95, 0, .9), (.95, .95, 0, .9), (1, 1, .05, .95), (1, 1, .05, .95),
        (.95, .5, 0, .45), (.95, .5, 0, .45), (.95, .5, 0, .45), (1, .55, .05, .5), (1, .55, .05, .5)],
}
PREV_NAMES = {0: "PreviousMixingTestsNoAirmode", 1: "PreviousMixingTestsAirmodeRP", 2: "PreviousMixingTestsAirmodeRPY"}


@pytest.mark.parametrize("airmode", [0, 1, 2], ids=list(PREV_NAMES.values()))
def test_px4_2025_previous_mixing_tests(airmode: int) -> None:
    """TEST_F(ControlAllocationSequentialDesaturationTestQuadX, PreviousMixingTests{NoAirmode,AirmodeRP,AirmodeRPY}):
    all 65 vectors of each."""
    al = _px4_quadx(airmode)
    expected = PREV_EXPECTED[airmode]
    assert len(expected) == 65
    k = 0
    for r, p, y in PREV_RPY:
        for t in PREV_THRUST:
            np.testing.assert_allclose(_px4_alloc(al, r, p, y, -t), expected[k], atol=PX4_TOL,
                                       err_msg=f"{PREV_NAMES[airmode]} #{k + 1}")
            k += 1


# ---------------------------------------------------------------------------------------------------------------
# attctl's own: the eq. (4) mixer, the twins, properties
# ---------------------------------------------------------------------------------------------------------------


def _paper_plus() -> Geometry:
    return preset("paper_plus", ARM, CT, B)


def _demands(rng: np.random.Generator, n: int, t_max: float, wild: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Random thrust (N) and torque (N·m): unsaturated, saturated and (wild) NaN/inf/huge entries."""
    th = rng.uniform(0.0, 1.2 * t_max, n)
    tq = rng.normal(0.0, 1.0, (n, 3)) * rng.choice([0.003, 0.05, 0.5, 5.0], (n, 1))
    if wild:
        bad = rng.random((n, 4)) < 0.03
        th = np.where(bad[:, 0], rng.choice([np.nan, np.inf, -np.inf, 1e12, -5.0], n), th)
        tq = np.where(bad[:, 1:], rng.choice([np.nan, np.inf, -np.inf, 1e12, -1e12], (n, 3)), tq)
    return th, tq


def test_paper_plus_equals_scalar_mixer_unsaturated() -> None:
    """For demands that fit, PX4's allocation on paper_plus gives eq. (4)'s rotor speeds (ScalarMixer) and realises
    the demand."""
    mixer = ScalarMixer.from_airframe(Airframe())
    al = ScalarRotorAllocator(_paper_plus(), 0.0, W_MAX)
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(500):
        th = rng.uniform(1.0, 19.0)
        tq = tuple(rng.normal(0.0, 0.05, 3))
        w_m, _, _, sat_m = mixer.allocate(th, tq)
        if sat_m:
            continue
        w, t, tau, sat = al.allocate(th, tq)
        assert not sat
        np.testing.assert_allclose(w, w_m, rtol=1e-12)
        assert t == pytest.approx(th, rel=1e-12)
        np.testing.assert_allclose(tau, tq, rtol=1e-9, atol=1e-12)
        checked += 1
    assert checked > 300


CONFIGS = [(name, am, failed, w_min) for name in PRESETS for am in (0, 1, 2) for failed in ((), (1,))
           for w_min in (0.0, 100.0)]


@pytest.mark.parametrize(("name", "airmode", "failed", "w_min"), CONFIGS)
def test_array_form_equals_scalar_form(name: str, airmode: int, failed: tuple[int, ...], w_min: float) -> None:
    """RotorAllocator (numpy, batch) == ScalarRotorAllocator == allocate_flat, to 1e-12 relative."""
    g = preset(name, ARM, CT, B)
    sc = ScalarRotorAllocator(g, w_min, W_MAX, airmode=airmode, failed=failed)
    ar = RotorAllocator(g, w_min, W_MAX, airmode=airmode, failed=failed)
    rng = np.random.default_rng(hash((name, airmode, failed, w_min)) % 2**32)
    th, tq = _demands(rng, 300, CT * g.n)
    res = ar.allocate(th, tq)
    assert res.rotor_speed.shape == (300, g.n)
    for k in range(300):
        w, t, tau, sat = sc.allocate(th[k], tq[k])
        np.testing.assert_allclose(res.rotor_speed[k], w, rtol=1e-12, atol=1e-12 * W_MAX)
        assert res.thrust[k] == pytest.approx(t, rel=1e-12, abs=1e-12 * CT)
        np.testing.assert_allclose(res.torque[k], tau, rtol=1e-12, atol=1e-12 * CT)
        assert bool(res.saturated[k]) == sat
    # broadcasting: a scalar thrust with a (2, 3, 3) torque batch
    r2 = ar.allocate(5.0, tq[:6].reshape(2, 3, 3))
    assert r2.rotor_speed.shape == (2, 3, g.n) and r2.thrust.shape == (2, 3)


@pytest.mark.parametrize(("name", "airmode", "failed", "w_min"), CONFIGS)
def test_fast_path_is_exact(name: str, airmode: int, failed: tuple[int, ...], w_min: float) -> None:
    """allocate_flat's fast path (and the inlined one of ScalarRotorAllocator.allocate) == the full algorithm,
    bit for bit: with every actuator in range all of PX4's desaturation gains are 0."""
    g = preset(name, ARM, CT, B)
    al = ScalarRotorAllocator(g, w_min, W_MAX, airmode=airmode, failed=failed)
    p_fast = build_params(g, w_min, W_MAX, airmode, failed)
    p_slow = list(p_fast)
    p_slow[P_FAST] = 0.0
    rng = np.random.default_rng(5)
    th, tq = _demands(rng, 400, CT * g.n)
    th[:200] = rng.uniform(0.3, 0.7, 200) * CT * g.n  # mostly unsaturated
    tq[:200] = rng.normal(0.0, 0.01, (200, 3))
    n_fit = 0
    for k in range(400):
        o1, o2 = [0.0] * g.n, [0.0] * g.n
        r1 = allocate_flat(p_fast, th[k], tq[k, 0], tq[k, 1], tq[k, 2], o1)
        r2 = allocate_flat(p_slow, th[k], tq[k, 0], tq[k, 1], tq[k, 2], o2)
        assert r1 == r2 and o1 == o2
        w, t, tau, sat = al.allocate(th[k], tq[k])
        assert (list(w), (t, *tau, sat)) == (o1, r1)
        n_fit += not sat
    if not failed:  # with a failed rotor few random torques fit (a quad cannot even hold zero torque)
        assert n_fit > 100


@pytest.mark.parametrize(("name", "airmode", "failed", "w_min"), CONFIGS)
def test_properties(name: str, airmode: int, failed: tuple[int, ...], w_min: float) -> None:
    """Any demand (NaN, inf, huge included): finite, Ω within [Ω_min, Ω_max], failed rotors 0, the realised wrench is
    forward(Ω), the demand is echoed sanitised (array form)."""
    g = preset(name, ARM, CT, B)
    ar = RotorAllocator(g, w_min, W_MAX, airmode=airmode, failed=failed)
    sc = ScalarRotorAllocator(g, w_min, W_MAX, airmode=airmode, failed=failed)
    rng = np.random.default_rng(7)
    th, tq = _demands(rng, 2000, CT * g.n)
    res = ar.allocate(th, tq)
    w = res.rotor_speed
    assert np.all(np.isfinite(w)) and np.all(np.isfinite(res.thrust)) and np.all(np.isfinite(res.torque))
    healthy = np.ones(g.n, dtype=bool)
    healthy[list(failed)] = False
    assert np.all(w[:, healthy] >= w_min) and np.all(w[:, healthy] <= W_MAX)
    assert np.all(w[:, ~healthy] == 0.0)
    t_f, tau_f = ar.forward(w)
    np.testing.assert_array_equal(t_f, res.thrust)
    np.testing.assert_array_equal(tau_f, res.torque)
    assert np.all(np.isfinite(res.thrust_cmd))
    assert np.all(res.thrust_cmd >= 0) and np.all(res.thrust_cmd <= DEMAND_LIMIT)
    assert np.all(np.abs(res.torque_cmd) <= DEMAND_LIMIT)
    for k in range(0, 2000, 50):
        wk, t, tau, _ = sc.allocate(th[k], tq[k])
        assert sc.forward(wk) == (t, tau)


def test_airmode_disabled_never_increases_thrust() -> None:
    """What PX4's mixAirmodeDisabled guarantees (ControlAllocationSequentialDesaturation.cpp): thrust is only ever
    reduced (the thrust steps are increase_only: a positive gain on the negative thrust column lowers every
    actuator), and the roll, pitch and yaw columns of a symmetric geometry sum to 0, so their steps leave the
    collective unchanged; mixYaw's 15 % headroom above a_max is taken back by the final thrust-only reduce and the
    clip. So, for the healthy presets with a_min = 0: realised thrust <= demand (+1e-9·T_max).
    Not guaranteed (and not asserted): with Ω_min > 0 the idle floor Σ ct·a_min exceeds a smaller demand; with a
    failed rotor the roll/pitch/yaw columns are no longer zero-sum, so their steps move the collective either way."""
    rng = np.random.default_rng(13)
    for name in PRESETS:
        g = preset(name, ARM, CT, B)
        t_max = CT * g.n
        ar = RotorAllocator(g, 0.0, W_MAX, airmode=0)
        th, tq = _demands(rng, 20000, t_max, wild=False)
        res = ar.allocate(th, tq)
        assert res.saturated.mean() > 0.3
        assert np.all(res.thrust <= th + 1e-9 * t_max)
        # airmodes 1 and 2 may raise thrust to make room (PX4's airmode), e.g. roll at zero thrust
        ar1 = RotorAllocator(g, 0.0, W_MAX, airmode=1)
        assert float(ar1.allocate(0.0, np.array([0.3, 0.0, 0.0])).thrust) > 0.1


def test_saturated_flag() -> None:
    al = ScalarRotorAllocator(_paper_plus(), 0.0, W_MAX)
    assert al.allocate(5.1, (0.01, -0.02, 0.001))[3] is False
    assert al.allocate(5.1, (2.0, 2.0, 0.5))[3] is True
    assert al.allocate(1e9, (0.0, 0.0, 0.0))[3] is True  # thrust beyond 4·ct: clipped
    assert al.allocate(math.nan, (math.nan, math.inf, -math.inf))[:2] == ((0.0,) * 4, 0.0)


@pytest.mark.parametrize("k", range(6))
def test_hexa_single_rotor_failure_hover(k: int) -> None:
    """hexa_x (PX4 ROMFS/px4fmu_common/init.d/airframes/6001_hexa_x) with rotor k failed, hover demand (0.5·max thrust,
    zero torque). PX4's re-solve (ControlAllocator.cpp, CA_FAILURE_MODE: failed column zeroed, healthy
    normalisation kept) would realise this hover with the opposite rotor idle too — at the edge of its range, so
    roll acts one way only (attctl.core.rotor_allocation: the four rotors left have dependent roll and yaw rows).
    attctl's mix without the yaw row keeps every healthy rotor inside its range and realises roll, pitch and
    thrust exactly, both ways; the zero-yaw demand is what is given up (saturated: the yaw by-product)."""
    g = preset("hexa_x", ARM, CT, B)
    for airmode in (0, 1, 2):
        al = ScalarRotorAllocator(g, 0.0, W_MAX, airmode=airmode).with_failed([k])
        assert al.failed == (k,) and al.airmode == airmode and al.n == 6
        for roll in (0.0, 0.05, -0.05):
            w, t, tau, sat = al.allocate(0.5 * CT * 6, (roll, 0.0, 0.0))
            assert w[k] == 0.0
            assert all(wi > 0.05 * W_MAX for i, wi in enumerate(w) if i != k)  # inside the range: both ways
            assert abs(tau[0] - roll) < 1e-9 and abs(tau[1]) < 1e-9
            assert t == pytest.approx(0.5 * CT * 6, rel=1e-12)
            assert sat and abs(tau[2]) > 1e-3  # yaw given up
        # a strong yaw demand is given up before roll/pitch and thrust in airmode 0 (yaw is mixed last)
        if airmode == 0:
            w, t, tau, sat = al.allocate(0.5 * CT * 6, (0.0, 0.0, 0.5))
            assert sat and w[k] == 0.0 and abs(tau[2]) < 0.5
            assert abs(tau[0]) < 1e-9 and abs(tau[1]) < 1e-9


def test_failure_keeps_healthy_scale() -> None:
    """ControlAllocator.cpp: after a motor failure the normalisation scale is not recomputed (update_normalization_scale
    only on CONFIGURATION_UPDATE): P's scales equal the healthy allocator's."""
    g = preset("quad_x", ARM, CT, B)
    p_h = ScalarRotorAllocator(g, 0.0, W_MAX).params()
    p_f = ScalarRotorAllocator(g, 0.0, W_MAX, failed=(2,)).params()
    np.testing.assert_array_equal(p_h[:P_HEADER], p_f[:P_HEADER])
    assert p_f[P_HEADER + 2] == 1.0 and p_h[P_HEADER + 2] == 0.0


def test_hummingbird_allocation_hover() -> None:
    """RotorPy's Hummingbird (hummingbird_geometry): hover at m·g gives four equal speeds of sqrt(m g / 4 / k_eta)."""
    al = ScalarRotorAllocator(hummingbird_geometry(), 0.0, 1500.0)
    w, t, _, sat = al.allocate(0.5 * 9.81, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(w, math.sqrt(0.5 * 9.81 / 4 / 5.57e-6), rtol=1e-12)
    assert not sat


def test_bad_arguments() -> None:
    g = _paper_plus()
    with pytest.raises(ValueError):
        ScalarRotorAllocator(g, 10.0, 5.0)
    with pytest.raises(ValueError):
        ScalarRotorAllocator(g, 0.0, W_MAX, airmode=3)
    with pytest.raises(ValueError):
        ScalarRotorAllocator(g, 0.0, W_MAX, failed=(4,))
    with pytest.raises(ValueError):
        ScalarRotorAllocator(g, 0.0, W_MAX).actuators((0, 0, 0, 1.0, 0, -1))


def test_numba_twin_is_bit_identical() -> None:
    """numba.njit(allocate_flat) on np.asarray(P) gives the same bits as the Python function on lists: the one source
    compiles in nopython mode (no reflected lists, no Python helpers)."""
    numba = pytest.importorskip("numba")
    kernel = numba.njit(cache=False)(allocate_flat)
    rng = np.random.default_rng(17)
    for name, airmode, failed in (("paper_plus", 0, ()), ("quad_x", 1, (3,)), ("hexa_x", 2, ()), ("hexa_x", 0, (2,))):
        g = preset(name, ARM, CT, B)
        al = ScalarRotorAllocator(g, 50.0, W_MAX, airmode=airmode, failed=failed)
        p_list = build_params(g, 50.0, W_MAX, airmode, failed)
        p_arr = al.params()
        assert p_arr.dtype == np.float64 and list(p_arr) == p_list
        th, tq = _demands(rng, 250, CT * g.n)
        out_arr = np.zeros(g.n)
        for k in range(250):
            out_list = [0.0] * g.n
            r_py = allocate_flat(p_list, float(th[k]), float(tq[k, 0]), float(tq[k, 1]), float(tq[k, 2]), out_list)
            r_nb = kernel(p_arr, float(th[k]), float(tq[k, 0]), float(tq[k, 1]), float(tq[k, 2]), out_arr)
            assert tuple(r_nb) == r_py
            assert list(out_arr) == out_list
