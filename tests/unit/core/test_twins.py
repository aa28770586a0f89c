"""The scalar forms of attctl.core (the daemon's per-tick path) against the array forms they mirror.

Every figure of the scalar path must equal the numpy implementation to rounding: the laws
(incl. z1 exactly 0, ±1e-12 and subnormal, SFTBSC's floor, NFTBSC's φ′(0) = 0, a tiny
smoothing width), the mixer (finite, saturating, huge and non-finite demands, the
`saturated` flag), the setpoint filter (steps across ±π, rate feed-forward, sub-steps),
wrap_angle, the section IV reference, and whole closed loops (the paper runs of
sitl.experiments re-flown with the scalar law; the daemon's HOLD chain filter → law → mixer).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from attctl.core.allocation import Mixer, ScalarMixer
from attctl.core.angles import wrap_angle
from attctl.core.angles import wrap_angle_scalar as wrap
from attctl.core.laws import PAPER_LAWS, AttitudeState, LawParams, Reference, ScalarBacksteppingLaw, law_torque
from attctl.core.model import Airframe, lumped_dynamics
from attctl.core.reference import FilterParams, ScalarFilter, SetpointFilter, paper_trajectory
from attctl.core.reference import paper_reference_scalar as paper_reference
from attctl.core.shaping import SFTBSC_Z_FLOOR, shaping
from sitl.experiments import plant_params, simulate_paper
from sitl.plant import PAPER_X0, paper_step

AF = Airframe()
RTOL = 1e-12


class ScalarLaw:
    """The scalar law called with the five vectors of the old fast-path signature."""

    def __init__(self, law: str, params: LawParams, af: Airframe) -> None:
        self.law = ScalarBacksteppingLaw(law, params, af)

    def step(self, ang, rates, ra, rr, racc):
        return self.law.step(0.0, AttitudeState(ang, rates), Reference(ra, rr, racc))

PARAM_SETS = [
    LawParams(),
    LawParams(k1=3.5, k2=0.7, exponent=Fraction(3, 5), smoothing_width=0.02),
    LawParams(k1=1.0, k2=5.0, exponent=Fraction(1, 3), smoothing_width=1.0),
    LawParams(k1=2.0, k2=2.0, exponent=Fraction(1, 7), smoothing_width=1e-200),  # (z/l)² overflows
]
PARAM_IDS = ["paper", "a3_5", "a1_3", "tiny_l"]


def _vec(law: str, params: LawParams, ang, rates, ra, rr, racc, af: Airframe = AF):
    """The vectorised core for a batch (n, 3)."""
    return law_torque(law, np.asarray(ang, float), np.asarray(rates, float), np.asarray(ra, float),
                      np.asarray(rr, float), np.asarray(racc, float), params, af.inertia_array, af.drag_array,
                      af.rotor_inertia, af.residual_rotor_speed)


def _u_scale(law: str, params: LawParams, ang, rates, ra, rr, racc) -> np.ndarray:
    """Magnitude of the terms summed into u = J (−f + α̇ + v): the scale rounding is relative to (N·m).

    The terms can be much larger than u (SFTBSC's φ′ ~ 1e12 near z1 = 0), so u itself is no measure of it."""
    ang, rates, ra, rr, racc = (np.asarray(v, float) for v in (ang, rates, ra, rr, racc))
    with np.errstate(all="ignore"):
        z1 = wrap_angle(ang - ra)
        phi, dphi = shaping(law, z1, params.a, params.smoothing_width)
        z2 = rates - (rr - params.k1 * phi)
        f = lumped_dynamics(rates, AF.inertia_array, AF.drag_array, AF.rotor_inertia, AF.residual_rotor_speed)
        terms = (np.abs(f) + np.abs(racc) + params.k1 * np.abs(dphi * (rates - rr)) + np.abs(z1)
                 + params.k2 * np.abs(z2) ** (1.0 if law == "cbsc" else params.a))
    return AF.inertia_array * terms


def _close(got, want, what: str, scale=None) -> None:
    """Equal to RTOL relative, with an absolute floor of RTOL × `scale` (default: the row's largest magnitude)."""
    got, want = np.asarray(got, float), np.asarray(want, float)
    assert got.shape == want.shape
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want), err_msg=f"{what}: finiteness")
    fin = np.isfinite(want)
    if scale is None:
        scale = np.max(np.abs(np.where(fin, want, 0.0)), axis=-1, keepdims=True)
    else:
        scale = np.where(np.isfinite(scale), scale, 0.0)
    tol = RTOL * np.maximum(np.abs(want), scale) + 1e-300
    with np.errstate(invalid="ignore"):
        bad = fin & ~(np.abs(got - want) <= tol)
    assert not bad.any(), f"{what}: {np.argwhere(bad)[:5].tolist()} got {got[bad][:5]} want {want[bad][:5]}"


def _random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    ang = rng.uniform(-np.pi, np.pi, (n, 3))
    ang[: n // 5] *= 6.0  # unwrapped angles too (errors wrap across ±π)
    rates = rng.normal(0.0, 3.0, (n, 3))
    ra = rng.uniform(-np.pi, np.pi, (n, 3))
    rr = rng.normal(0.0, 2.0, (n, 3))
    racc = rng.normal(0.0, 10.0, (n, 3))
    # Near-zero tracking errors: z1 = 0 exactly, ±1e-12, around the SFTBSC floor, subnormal.
    tiny = np.array([0.0, 1e-12, -1e-12, 1e-15, -1e-16, 5e-324, -1e-300, 1e-8])
    m = n // 3
    ra[:m] = ang[:m] - rng.choice(tiny, (m, 3))
    # ...and near-zero z2 (rates = α) for some of them.
    k = m // 2
    ra[:k] = ang[:k]
    ang[:k] = np.clip(ang[:k], -3.0, 3.0)
    ra[:k] = ang[:k]
    return ang, rates, ra, rr, racc


@pytest.mark.parametrize("params", PARAM_SETS, ids=PARAM_IDS)
@pytest.mark.parametrize("law", PAPER_LAWS)
def test_law_matches_vectorised_core_on_random_states(law: str, params: LawParams) -> None:
    rng = np.random.default_rng(7 + PAPER_LAWS.index(law))
    ang, rates, ra, rr, racc = _random_states(rng, 1500)
    with np.errstate(all="ignore"):
        u, z1, z2 = _vec(law, params, ang, rates, ra, rr, racc)
    fast = ScalarLaw(law, params, AF)
    got = [fast.step(tuple(ang[i]), tuple(rates[i]), tuple(ra[i]), tuple(rr[i]), tuple(racc[i]))
           for i in range(len(ang))]
    _close([g[1] for g in got], z1, "z1")
    _close([g[2] for g in got], z2, "z2")
    _close([g[0] for g in got], u, "u", _u_scale(law, params, ang, rates, ra, rr, racc))
    assert np.isfinite(u).all()  # finite states → finite torques (including z1 = 0 exactly)


@pytest.mark.parametrize("law", PAPER_LAWS)
def test_law_near_zero_error_cases(law: str) -> None:
    """z1 exactly 0 and ±1e-12 on every channel: SFTBSC's φ′ floor, NFTBSC's φ′(0) = 0."""
    params = LawParams()
    fast = ScalarLaw(law, params, AF)
    rates, rr, racc = (0.3, -0.2, 0.1), (0.1, 0.1, -0.4), (0.0, 0.5, 0.0)
    for dz in (0.0, 1e-12, -1e-12, SFTBSC_Z_FLOOR / 2, 1e-15, -5e-324):
        ra = (0.5, -1.0, 3.0)
        ang = tuple(np.asarray(ra) + dz)
        u, z1, z2 = _vec(law, params, [ang], [rates], [ra], [rr], [racc])
        got = fast.step(ang, rates, ra, rr, racc)
        _close([got[0]], u, f"u dz={dz}", _u_scale(law, params, [ang], [rates], [ra], [rr], [racc]))
        _close([got[1]], z1, f"z1 dz={dz}")
        assert np.isfinite(got[0]).all()


@pytest.mark.parametrize("law", PAPER_LAWS)
def test_law_non_finite_state_gives_non_finite_exactly_where_the_core_does(law: str) -> None:
    fast = ScalarLaw(law, LawParams(), AF)
    cases = [((np.nan, 0.1, 0.2), (0.0, 0.0, 0.0)), ((0.1, 0.2, 0.3), (np.inf, 0.0, 0.0)),
             ((np.inf, 0.0, 0.0), (0.0, 0.0, 0.0)), ((0.1, 0.2, 0.3), (0.0, -np.inf, np.nan))]
    for ang, rates in cases:
        with np.errstate(all="ignore"):
            u, z1, z2 = _vec(law, LawParams(), [ang], [rates], [(0.0, 0.0, 0.0)], [(0.0,) * 3], [(0.0,) * 3])
        got = fast.step(ang, rates, (0.0, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3)
        _close([got[0]], u, f"u {ang} {rates}")
        _close([got[2]], z2, f"z2 {ang} {rates}")


finite = st.floats(-20.0, 20.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(PAPER_LAWS), st.lists(finite, min_size=15, max_size=15),
       st.sampled_from([0.0, 1e-12, -1e-12, 1e-3, None]))
def test_law_matches_core_property(law: str, xs: list[float], dz: float | None) -> None:
    ang, rates, ra, rr, racc = (tuple(xs[i:i + 3]) for i in range(0, 15, 3))
    if dz is not None:
        ra = tuple(a - dz for a in ang)
    u, z1, z2 = _vec(law, LawParams(), [ang], [rates], [ra], [rr], [racc])
    got = ScalarLaw(law, LawParams(), AF).step(ang, rates, ra, rr, racc)
    _close([got[0]], u, "u", _u_scale(law, LawParams(), [ang], [rates], [ra], [rr], [racc]))
    _close([got[1]], z1, "z1")
    _close([got[2]], z2, "z2")


def test_unknown_law_is_refused() -> None:
    with pytest.raises(KeyError, match="unknown law"):
        ScalarLaw("pid", LawParams(), AF)


# ------------------------------------------------------------------------------------------ wrap


def test_wrap_matches_wrap_angle() -> None:
    rng = np.random.default_rng(3)
    xs = np.concatenate([rng.uniform(-50, 50, 3000), [0.0, -0.0, np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 2 * np.pi,
                                                      1e-300, -1e-300, -5e-324, 1e17, -1e300, np.nextafter(np.pi, 4),
                                                      np.nextafter(-np.pi, -4), np.inf, -np.inf, np.nan]])
    with np.errstate(invalid="ignore"):
        want = wrap_angle(xs)
    got = np.array([wrap(float(x)) for x in xs])
    np.testing.assert_array_equal(got, want)  # bit for bit, NaN where the core gives NaN
    fin = got[np.isfinite(got)]
    assert ((fin > -np.pi) & (fin <= np.pi)).all()


def test_paper_reference_matches_trajectory() -> None:
    ts = np.linspace(0.0, 40.0, 2001)
    ang, rate, acc, _ = paper_trajectory(ts)
    got = [paper_reference(float(t)) for t in ts]
    _close([g[0] for g in got], wrap_angle(ang), "angle")
    _close([g[1] for g in got], rate, "rate")
    _close([g[2] for g in got], acc, "accel")


# ----------------------------------------------------------------------------------------- mixer


@pytest.fixture(params=[(0.0, 400.0), (100.0, 400.0), (0.0, 900.0)], ids=["wmin0", "wmin100", "wmax900"])
def mixers(request) -> tuple[Mixer, ScalarMixer]:
    lo, hi = request.param
    return (Mixer(AF.arm_length, AF.thrust_coeff, AF.yaw_ratio, lo, hi),
            ScalarMixer(AF.arm_length, AF.thrust_coeff, AF.yaw_ratio, lo, hi))


def _demands(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    thrust = rng.uniform(-2.0, 25.0, n)
    mag = 10.0 ** rng.uniform(-6, 1, (n, 3))
    torque = mag * rng.choice([-1.0, 1.0], (n, 3))
    torque[rng.random((n, 3)) < 0.1] = 0.0
    specials = np.array([np.nan, np.inf, -np.inf, 1e7, -1e7, 1e300, -1e300, 5e-324])
    k = n // 8
    torque[:k] = np.where(rng.random((k, 3)) < 0.5, rng.choice(specials, (k, 3)), torque[:k])
    thrust[:k] = np.where(rng.random(k) < 0.5, rng.choice(specials, k), thrust[:k])
    return thrust, torque


def _close_rotors(fast: ScalarMixer, w: np.ndarray, want: np.ndarray) -> None:
    """Per-rotor thrusts cΩ² equal to RTOL × T_max (the batch matmul rounds differently by ~1e-16 N, which
    sqrt turns into ~1e-6 rad/s at Ω ≈ 0); rotor speeds equal to RTOL relative wherever they are not ~0."""
    c = fast.c
    np.testing.assert_allclose(c * w**2, c * want**2, rtol=RTOL, atol=RTOL * fast.t_max)
    np.testing.assert_allclose(w, want, rtol=RTOL, atol=np.sqrt(RTOL * fast.t_max / c))


def test_mixer_matches_vectorised_allocation(mixers) -> None:
    mixer, fast = mixers
    rng = np.random.default_rng(11)
    thrust, torque = _demands(rng, 4000)
    al = mixer.allocate(thrust, torque)
    got = [fast.allocate(float(thrust[i]), tuple(torque[i])) for i in range(len(thrust))]
    w = np.array([g[0] for g in got])
    _close_rotors(fast, w, al.rotor_speed)
    _close([g[1] for g in got], al.thrust, "thrust")
    # Realised torques are differences of rotor thrusts: compare on the scale of l·T_max.
    tq = np.array([g[2] for g in got])
    np.testing.assert_allclose(tq, al.torque, rtol=RTOL, atol=RTOL * 4 * fast.t_max)
    np.testing.assert_array_equal([g[3] for g in got], al.saturated)
    assert np.isfinite(w).all() and (w >= fast.rotor_speed_min).all() and (w <= fast.rotor_speed_max).all()
    # the sample exercises every branch of the desaturation
    sat = al.saturated
    assert sat.any() and (~sat).any()


def test_mixer_single_demand_cases(mixers) -> None:
    mixer, fast = mixers
    hover = AF.hover_thrust
    cases = [(hover, (0.0, 0.0, 0.0)), (hover, (0.05, -0.03, 0.002)), (hover, (2.0, 0.0, 0.0)),
             (hover, (0.0, 0.0, 5.0)), (0.0, (0.1, 0.1, 0.1)), (40.0, (0.0, 0.0, 0.0)),
             (np.nan, (np.nan, np.inf, -np.inf)), (1e300, (1e300, -1e300, 1e300)), (-5.0, (0.0, 0.0, -0.01))]
    for thrust, torque in cases:
        al = mixer.allocate(thrust, np.array(torque))
        w, u1, tq, sat = fast.allocate(thrust, torque)
        _close_rotors(fast, np.array([w]), al.rotor_speed[None])
        assert u1 == pytest.approx(float(al.thrust), rel=RTOL, abs=1e-12)
        np.testing.assert_allclose(tq, al.torque, rtol=RTOL, atol=RTOL * 4 * fast.t_max)
        assert sat == bool(al.saturated), (thrust, torque)


@pytest.mark.parametrize("direction,axis", [((1.0, 0.0, 0.0), 0), ((0.3, -1.0, 0.0), 1), ((0.0, 0.0, 1.0), 2),
                                            ((0.02, 0.01, -1.0), 2), ((0.0, 0.0, 0.0), None)],
                         ids=["roll", "roll_pitch", "yaw", "yaw_rp", "thrust"])
def test_mixer_agrees_just_either_side_of_each_desaturation_step(mixers, direction, axis) -> None:
    """Bisect (on the vectorised mixer) the demand scale at which a step of the desaturation starts to give up
    authority — roll/pitch, yaw (realised torque falls short of the demand on `axis`) or the collective (the
    `saturated` flag) — and compare the scalar mixer just below and just above it."""
    mixer, fast = mixers
    d = np.asarray(direction)

    def demand(k: float) -> tuple[float, np.ndarray]:
        if axis is None:  # collective only: thrust from hover upwards
            return AF.hover_thrust * (1.0 + k), np.zeros(3)
        return AF.hover_thrust, k * d

    def gives_up(k: float) -> bool:
        thrust, torque = demand(k)
        al = mixer.allocate(thrust, torque)
        if axis is None:
            return bool(al.saturated)
        return abs(float(al.torque[axis]) - torque[axis]) > 1e-9 * abs(torque[axis])

    lo, hi = 0.0, 1e3
    assert not gives_up(lo) and gives_up(hi)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if gives_up(mid) else (mid, hi)
    for k in (lo * (1 - 1e-4), lo * (1 - 1e-6), hi * (1 + 1e-6), hi * (1 + 1e-4)):
        thrust, torque = demand(k)
        al = mixer.allocate(thrust, torque)
        w, u1, tq, sat = fast.allocate(thrust, tuple(torque))
        assert sat == bool(al.saturated), (k, direction)
        _close_rotors(fast, np.array([w]), al.rotor_speed[None])
        np.testing.assert_allclose(tq, al.torque, rtol=RTOL, atol=RTOL * 4 * fast.t_max)


def test_mixer_forward_and_limits() -> None:
    fast = ScalarMixer.from_airframe(AF)
    mixer = Mixer(AF.arm_length, AF.thrust_coeff, AF.yaw_ratio, AF.rotor_speed_min, AF.rotor_speed_max)
    w = (100.0, 200.0, 300.0, 150.0)
    u1, tq = fast.forward(w)
    v1, vq = mixer.forward(np.array(w))
    assert u1 == pytest.approx(float(v1), rel=RTOL)
    np.testing.assert_allclose(tq, vq, rtol=RTOL, atol=1e-15)
    with pytest.raises(ValueError, match="rotor_speed_min"):
        ScalarMixer(AF.arm_length, AF.thrust_coeff, AF.yaw_ratio, 500.0, 400.0)


# ---------------------------------------------------------------------------------------- filter


@pytest.mark.parametrize("fp,dt", [(FilterParams(), 1e-3), (FilterParams(bandwidth=30.0, rate_limit=2.0,
                                                                         accel_limit=10.0), 4e-3),
                                   (FilterParams(bandwidth=3.0, rate_limit=8.0, accel_limit=200.0), 0.05),
                                   (FilterParams(bandwidth=40.0), 0.1)])
def test_filter_matches_setpoint_filter(fp: FilterParams, dt: float) -> None:
    rng = np.random.default_rng(5)
    vec, fast = SetpointFilter(fp), ScalarFilter(fp)
    start = (0.3, -0.2, 3.0)
    vec.reset(np.array(start), np.array([0.5, -0.1, 0.0]))
    fast.reset(start, (0.5, -0.1, 0.0))
    target = np.array([1.0, -0.5, -3.0])  # yaw crosses ±π the short way
    rows_v, rows_f = [], []
    for k in range(600):
        if k % 150 == 0 and k:
            target = rng.uniform(-np.pi, np.pi, 3)
        ff = None if k % 3 == 0 else rng.normal(0.0, 4.0, 3)  # sometimes beyond rate_limit
        ref = vec.update(dt, target, ff)
        a, r, acc = fast.update(dt, tuple(target), None if ff is None else tuple(ff))
        rows_v.append(np.concatenate([ref.angle, ref.rate, ref.accel]))
        rows_f.append(a + r + acc)
    _close(rows_f, rows_v, "filter trajectory")
    assert fast.angle == tuple(vec.angle) and fast.rate == tuple(vec.rate) and fast.accel == tuple(vec.accel)


def test_filter_initial_state() -> None:
    fast, vec = ScalarFilter(FilterParams(), (0.1, 0.2, 0.3)), SetpointFilter(FilterParams(), np.array([.1, .2, .3]))
    assert fast.angle == tuple(vec.angle) and fast.rate == (0.0, 0.0, 0.0) and fast.accel == (0.0, 0.0, 0.0)
    fast.reset((1.0, 2.0, 3.0))
    assert fast.angle == (1.0, 2.0, 3.0) and fast.rate == (0.0, 0.0, 0.0)


# ---------------------------------------------------------------------------------- closed loops


def _fly_scalar(law: str, params: LawParams, dt: float, n: int, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """simulate_paper's loop with ScalarLaw in place of law_torque (same plant, same references)."""
    fast = ScalarLaw(law, params, AF)
    plant = plant_params(AF)
    ref, ref_rate, ref_acc, _ = paper_trajectory(np.arange(n) * dt)
    x = np.array(x0, dtype=float)
    z1s, us = np.empty((n, 3)), np.empty((n, 3))
    for k in range(n):
        u, z1, _ = fast.step(tuple(x[:3]), tuple(x[3:]), tuple(ref[k]), tuple(ref_rate[k]), tuple(ref_acc[k]))
        z1s[k], us[k] = z1, u
        x = paper_step(x, np.array(u), plant, dt)
    return z1s, us


@pytest.mark.parametrize("law", PAPER_LAWS)
def test_paper_run_with_scalar_law_gives_the_same_errors(law: str) -> None:
    """The paper run (10 s at 1 ms) of sitl.experiments: the scalar law evaluated at every recorded state gives
    the recorded torque to rounding, and re-flying the loop with it gives the same z1 to 1e-9.

    SFTBSC is the exception the paper is about: near z1 = 0 its φ′ is singular and the closed loop amplifies
    rounding chaotically (the core against itself with x(0) moved by one ulp differs by ~1e-2 rad). numpy's
    array power and libm's pow differ in the last bit, so there z1 agrees to 1e-9 only until the pitch error first
    enters the singular band (~1.4 s), and from then on stays within the core's own one-ulp sensitivity."""
    params, dt, duration = LawParams(), 1e-3, 10.0
    n = int(round(duration / dt))
    run = simulate_paper(law, params, AF, dt, duration)
    fast = ScalarLaw(law, params, AF)
    ref, ref_rate, ref_acc, _ = paper_trajectory(run.t)
    u_at = [fast.step(tuple(run.x[k, :3]), tuple(run.x[k, 3:]), tuple(ref[k]), tuple(ref_rate[k]), tuple(ref_acc[k]))[0]
            for k in range(n)]
    _close(u_at, run.u, "u along the recorded run", _u_scale(law, params, run.x[:, :3], run.x[:, 3:], ref, ref_rate,
                                                             ref_acc))

    z1s, us = _fly_scalar(law, params, dt, n, PAPER_X0)
    dev = np.abs(z1s - run.z1).max(axis=1)
    if law != "sftbsc":
        assert dev.max() <= 1e-9, f"z1 deviates by {dev.max():.3g} rad at t = {np.argmax(dev) * dt:.3f} s"
        np.testing.assert_allclose(us, run.u, rtol=1e-9, atol=1e-9 * np.abs(run.u).max())
        return
    assert dev[:1000].max() <= 1e-9, f"z1 deviates by {dev[:1000].max():.3g} rad in the first second"
    ulp = simulate_paper(law, params, AF, dt, duration, x0=np.nextafter(PAPER_X0, np.inf))
    core_sensitivity = np.abs(ulp.z1 - run.z1).max()
    assert core_sensitivity > 1e-6  # the chaos is real: the core itself is not reproducible to 1e-9 here
    assert dev.max() <= core_sensitivity, (dev.max(), core_sensitivity)


def test_hold_tick_chain_matches_vectorised_chain() -> None:
    """The daemon's HOLD tick (filter → law → mixer, realised torque into the plant), both ways."""
    params, fp, dt = LawParams(), FilterParams(), 1e-3
    plant = plant_params(AF)
    law_v = lambda ang, rates, ref: _vec("nftbsc", params, ang, rates, ref.angle, ref.rate, ref.accel)  # noqa: E731
    law_f = ScalarLaw("nftbsc", params, AF)
    mix_v = Mixer(AF.arm_length, AF.thrust_coeff, AF.yaw_ratio, AF.rotor_speed_min, AF.rotor_speed_max)
    mix_f = ScalarMixer.from_airframe(AF)
    filt_v, filt_f = SetpointFilter(fp), ScalarFilter(fp)
    x_v = np.array(PAPER_X0, dtype=float)
    x_f = x_v.copy()
    filt_v.reset(x_v[:3], np.clip(x_v[3:], -fp.rate_limit, fp.rate_limit))
    filt_f.reset(tuple(x_f[:3]), tuple(np.clip(x_f[3:], -fp.rate_limit, fp.rate_limit)))
    target = np.array([0.0, 0.0, 0.3])
    sat_seen = 0
    for k in range(1500):
        if k == 700:
            target = np.array([0.6, -0.4, -2.9])
        ref = filt_v.update(dt, target)
        u, _, _ = law_v(wrap_angle(x_v[:3]), x_v[3:], ref)
        al = mix_v.allocate(AF.hover_thrust, u)
        ra, rr, racc = filt_f.update(dt, tuple(target))
        uf, _, _ = law_f.step(tuple(wrap_angle(x_f[:3])), tuple(x_f[3:]), ra, rr, racc)
        w, _, tq, sat = mix_f.allocate(AF.hover_thrust, uf)
        assert sat == bool(al.saturated)
        sat_seen += sat
        np.testing.assert_allclose(w, al.rotor_speed, rtol=1e-9, atol=1e-9)
        x_v = paper_step(x_v, al.torque, plant, dt)
        x_f = paper_step(x_f, np.array(tq), plant, dt)
    np.testing.assert_allclose(x_f, x_v, rtol=1e-9, atol=1e-9)
    assert sat_seen > 0  # the initial transient saturates: the flag path is compared too


# ------------------------------------------------------------------------ attctl's own law (stateful)


@pytest.mark.parametrize("params", [LawParams(), LawParams(k1=3.0, k2=1.0, exponent=Fraction(3, 5), smooth_eps=0.02,
                                                           observer_bw=40.0), LawParams(observer_bw=0.0)],
                         ids=["default", "other", "no_observer"])
def test_snftbsc_scalar_equals_array_along_a_sequence(params: LawParams) -> None:
    """Both forms fed the same (hostile) state sequence — random, near-zero errors, a repeated time, a
    non-finite rate, a reset — give the same torques, errors and observer states to rounding."""
    from attctl.core.snftbsc import ScalarSNFTBSCLaw, SNFTBSCLaw

    rng = np.random.default_rng(17)
    ang, rates, ra, rr, racc = _random_states(rng, 600)
    arr, sca = SNFTBSCLaw(params, AF), ScalarSNFTBSCLaw(params, AF)
    t = 0.0
    for i in range(len(ang)):
        t += 0.0 if i == 300 else (0.001 if i % 50 else 0.004)  # a repeat, and coarser steps
        r = rates[i].copy()
        if i == 400:
            r[1] = np.nan
        if i == 500:
            arr.reset()
            sca.reset()
        a = arr.step(t, AttitudeState(ang[i], r), Reference(ra[i], rr[i], racc[i]))
        s = sca.step(t, AttitudeState(tuple(ang[i]), tuple(r)), Reference(tuple(ra[i]), tuple(rr[i]), tuple(racc[i])))
        _close([s.z1], [a.z1], f"z1 step {i}")
        _close([s.torque], [a.torque], f"u step {i}")
        _close([sca.d_hat], [arr.d_hat], f"d_hat step {i}")


def test_quat_multiply_scalar_matches_quat_multiply() -> None:
    """The Hamilton product's scalar twin (attctl.ros2.frames' conversions use it) equals the array form."""
    from attctl.core.angles import quat_multiply, quat_multiply_scalar

    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(200, 4)), rng.normal(size=(200, 4))
    want = quat_multiply(a, b)
    got = np.array([quat_multiply_scalar(tuple(x), tuple(y)) for x, y in zip(a, b, strict=True)])
    np.testing.assert_array_equal(got, want)
