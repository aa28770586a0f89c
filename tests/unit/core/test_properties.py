"""Property-based checks (hypothesis): finite torques for any admissible state; a sound allocation."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from attctl.core.allocation import Mixer
from attctl.core.laws import PAPER_LAWS, LawParams, law_torque

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def finite(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def positive(hi: float) -> st.SearchStrategy[float]:
    """(0, hi], as the config's lo_open ranges allow (including tiny values)."""
    return st.floats(0.0, hi, exclude_min=True, allow_nan=False, allow_infinity=False)


vec3 = st.tuples


@st.composite
def exponents(draw) -> Fraction:
    """a = p/q, p and q odd, 0 < a < 1 (what parse_exponent accepts)."""
    q = draw(st.integers(1, 499)) * 2 + 1
    p = draw(st.integers(0, (q - 3) // 2)) * 2 + 1
    return Fraction(p, q)


@SETTINGS
@given(
    law=st.sampled_from(PAPER_LAWS),
    ang=vec3(finite(-math.pi, math.pi), finite(-math.pi, math.pi), finite(-math.pi, math.pi)),
    rate=vec3(finite(-50, 50), finite(-50, 50), finite(-50, 50)),
    ref=vec3(finite(-math.pi, math.pi), finite(-math.pi, math.pi), finite(-math.pi, math.pi)),
    ref_rate=vec3(finite(-50, 50), finite(-50, 50), finite(-50, 50)),
    ref_acc=vec3(finite(-1000, 1000), finite(-1000, 1000), finite(-1000, 1000)),
    k1=positive(1000.0),
    k2=positive(1000.0),
    exponent=exponents(),
    width=positive(10.0),
    inertia=vec3(finite(1e-6, 10), finite(1e-6, 10), finite(1e-6, 10)).filter(lambda j: min(j) > 1e-6),
    drag=vec3(finite(0, 1), finite(0, 1), finite(0, 1)),
    jr=finite(0.0, 1.0),
    omega_r=finite(-1e4, 1e4),
)
def test_laws_return_finite_torques(law, ang, rate, ref, ref_rate, ref_acc, k1, k2, exponent, width, inertia,
                                    drag, jr, omega_r) -> None:
    params = LawParams(k1, k2, exponent, width)
    u, z1, z2 = law_torque(law, np.array(ang), np.array(rate), np.array(ref), np.array(ref_rate),
                           np.array(ref_acc), params, np.array(inertia), np.array(drag), jr, omega_r)
    assert u.shape == (3,)
    assert np.isfinite(u).all(), (u, z1, z2)
    assert np.isfinite(z1).all() and np.isfinite(z2).all()
    assert (np.abs(z1) <= math.pi).all()


demand = st.one_of(
    finite(-1e3, 1e3),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, -0.0]),
)


@st.composite
def mixers(draw) -> Mixer:
    """Airframes within the config ranges (arm, c, b, rotor-speed bounds)."""
    arm = draw(finite(0.01, 5.0))
    c = draw(finite(1e-9, 1.0))
    b = draw(finite(1e-6, 1.0))
    w_max = draw(finite(1.0, 1e5))
    w_min = draw(finite(0.0, w_max * 0.99))
    return Mixer(arm, c, b, w_min, w_max)


@SETTINGS
@given(m=mixers(), thrust=demand, torque=vec3(demand, demand, demand))
def test_allocation_finite_bounded_and_consistent(m: Mixer, thrust, torque) -> None:
    al = m.allocate(thrust, np.array(torque))
    w = al.rotor_speed
    assert np.isfinite(w).all()
    assert (w >= m.rotor_speed_min).all() and (w <= m.rotor_speed_max).all(), (w, m.rotor_speed_min,
                                                                               m.rotor_speed_max)
    assert np.isfinite(al.thrust) and np.isfinite(al.torque).all()
    # The reported (realised) thrust and torque are what the rotor speeds produce through eq. (4).
    u1, tq = m.forward(w)
    scale = m.t_max * 4 * max(1.0, float(np.abs(m.M).max()))
    assert abs(u1 - al.thrust) <= 1e-9 * scale
    assert (np.abs(tq - al.torque) <= 1e-9 * scale).all()
    # Unsaturated means the finite demand was met.
    if not al.saturated:
        assert abs(al.thrust - al.thrust_cmd) <= 1e-6 * scale
        assert (np.abs(al.torque - al.torque_cmd) <= 1e-6 * scale).all()
