"""The numba kernel of attctl.core.compiled.tick_kernel (imported only when `controller.kernel: numba` asks for it).

One function, `controller_step`, is the reference and law of attctl.control.controller.AttitudeController's
tick — setpoint filter (attctl.core.reference.ScalarFilter / _filter_axis), paper law
(attctl.core.laws.ScalarBacksteppingLaw, eqs. 9–16 with the shapings of eqs. 11, 24, 25) — written operation
for operation as the Python forms evaluate it, in the
same order, with no fast-math (no reassociation, no fused multiply-add). The transcendental calls (pow, exp,
expm1) go to the same C library as CPython's float operations, so the results are the same bits;
tests/unit/test_tick_kernel.py checks that on random states, every law and mode, and a closed loop.
Module-level functions, so that numba's on-disk cache (cache=True) serves every process after the first.
The control allocation after it is the controller's own (attctl.core.rotor_allocation, for every airframe).
Units as in the Python forms: rad, rad/s, rad/s², N·m.
"""

from __future__ import annotations

import math

import numba

from attctl.core.rotor_allocation import allocate_flat

jit = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False)

#: The control allocation, compiled: attctl.core.rotor_allocation.allocate_flat itself (one source for CPython
#: and numba), called on float64 arrays (its parameter vector and an output of n rotor speeds).
allocate = jit(allocate_flat)

_PI = math.pi
_TAU = 2.0 * math.pi

# Indices of the parameter vector built by attctl.core.compiled.tick_kernel.kernel_params.
# The law's constants (ScalarBacksteppingLaw.constants), then the filter's.
(K1, K2, A, WIDTH, JX, JY, JZ, KD0, KD1, KD2, JR_OR,
 C3, C2, C1, K_HI, K_LO, RL, AL, N_PARAMS) = range(19)

LAW_CBSC, LAW_SFTBSC, LAW_NFTBSC = 0, 1, 2
SFTBSC_Z_FLOOR = 1e-15  # attctl.core.shaping.SFTBSC_Z_FLOOR (checked equal by the kernel's test)


@jit
def _wrap(x):
    # attctl.core.angles.wrap_angle_scalar: Python's float % (numba implements its semantics)
    y = (x + _PI) % _TAU - _PI
    return _PI if y == -_PI else y


@jit
def _clamp_sym(x, lim):
    return -lim if x < -lim else (lim if x > lim else x)


@jit
def _filter_axis(P, n, h, tg, ff, ang, rate, acc):
    # attctl.core.reference._filter_axis
    c3, c2, c1, k_hi, k_lo, rl, al = P[C3], P[C2], P[C1], P[K_HI], P[K_LO], P[RL], P[AL]
    for _ in range(n):
        err = _wrap(tg - ang)
        jerk = c3 * err + c2 * (ff - rate) - c1 * acc
        hi = _clamp_sym(k_hi * (rl - rate), al)
        lo = _clamp_sym(k_lo * (rl + rate), al)
        acc = acc + h * jerk
        acc = lo if acc < lo else (hi if acc > hi else acc)
        rate = rate + h * acc
        rate = _clamp_sym(rate, rl)
        ang = _wrap(ang + h * rate)
    return ang, rate, acc


@jit
def _pow_neg(x, e):
    # attctl.core.shaping._pow_neg: x**e, +inf on overflow (libm pow returns it)
    return x**e


@jit
def _shape(law, z, a, width):
    # attctl.core.shaping._shape_cbsc / _shape_sftbsc / _shape_nftbsc: (φ(z), φ′(z))
    if law == LAW_CBSC:
        return z, 1.0
    if law == LAW_SFTBSC:
        absz = abs(z)
        if z > 0.0:
            phi = absz**a
        elif z < 0.0:
            phi = -(absz**a)
        else:
            phi = z * 0.0
        zf = absz if not absz < SFTBSC_Z_FLOOR else SFTBSC_Z_FLOOR
        return phi, a * _pow_neg(zf, a - 1.0)
    zw = z / width
    x = zw * zw
    gate = -math.expm1(-x)
    ex = math.exp(-x)
    absz = abs(z)
    pa = absz**a
    if z > 0.0:
        phi = pa * gate
    elif z < 0.0:
        phi = -pa * gate
    else:
        phi = z * 0.0 * gate
    if not absz > 0.0:
        return phi, 0.0
    xe = x * ex if math.isfinite(x) else 0.0
    dphi = _pow_neg(absz, a - 1.0) * (a * gate + 2.0 * xe)
    return phi, (dphi if math.isfinite(dphi) else 0.0)


@jit
def _sig(z, a):
    # attctl.core.shaping.sig_scalar
    if z > 0.0:
        return z**a
    if z < 0.0:
        return -((-z) ** a)
    return z * 0.0


@jit
def _axis_law(P, law, angle, rate, ra, rr, rc, f, j):
    # ScalarBacksteppingLaw.step on one axis: (u N·m, z1 rad, z2 rad/s)
    a, k1, k2 = P[A], P[K1], P[K2]
    z1 = _wrap(angle - ra)  # eq. (9)
    phi, dphi = _shape(law, z1, a, P[WIDTH])
    z2 = rate - (rr - k1 * phi)  # eqs. (10), (11)
    ad = rc - k1 * dphi * (rate - rr)
    s = z2 if law == LAW_CBSC else _sig(z2, a)
    return j * (-f + ad + (-z1 - k2 * s)), z1, z2  # eqs. (14), (16)


@jit
def _paper_reference(t):
    # attctl.core.reference.paper_reference_scalar: section IV's references at t (s), ξ_d wrapped
    s1, c1 = math.sin(t), math.cos(t)
    s2, c2 = math.sin(2 * t), math.cos(2 * t)
    s8, c8 = math.sin(0.8 * t), math.cos(0.8 * t)
    return (_wrap(2 * s1 + c2), _wrap(0.3 * s8), _wrap(0.1 * s1 + c1),
            2 * c1 - 2 * s2, 0.24 * c8, 0.1 * c1 - s1,
            -2 * s1 - 4 * c2, -0.192 * s8, -0.1 * s1 - c1)


# One signature, compiled when the module is imported (or loaded from the cache): ints and numpy scalars are
# converted to it, nothing is ever compiled a second time in the middle of a flight.
_f = numba.float64
_SIGNATURE = (numba.float64[::1], numba.int64, numba.boolean, numba.int64, _f, *([_f] * 15), *([_f] * 6))


@numba.njit(_SIGNATURE, cache=True, nogil=True, error_model="numpy", fastmath=False)
def controller_step(P, law, filt, n, h, x0, x1, x2, x3, x4, x5, x6, x7, x8, g0, g1, g2, g3, g4, g5,
                    phi, theta, psi, p, q, r):
    """One tick of AttitudeController.update (see the module docstring).

    `filt`: x0..x8 are the setpoint filter's state (angle rad, rate rad/s, accel rad/s²), advanced n sub-steps
    of h s towards the target g0..g2 (rad) with rate feed-forward g3..g5 (rad/s); else the reference is the
    paper's (section IV) at x0 = time since the mode's entry (s). Returns (ξ_d, ξ̇_d, ξ̈_d), z1, z2, the torque
    demand (N·m) and flags (1: a non-finite torque demand replaced by 0).
    """
    if filt:
        rl = P[RL]
        x0, x3, x6 = _filter_axis(P, n, h, g0, _clamp_sym(g3, rl), x0, x3, x6)
        x1, x4, x7 = _filter_axis(P, n, h, g1, _clamp_sym(g4, rl), x1, x4, x7)
        x2, x5, x8 = _filter_axis(P, n, h, g2, _clamp_sym(g5, rl), x2, x5, x8)
    else:
        x0, x1, x2, x3, x4, x5, x6, x7, x8 = _paper_reference(x0)
    jx, jy, jz = P[JX], P[JY], P[JZ]
    kd0, kd1, kd2, jr_or = P[KD0], P[KD1], P[KD2], P[JR_OR]
    # eq. (8), attctl.core.model.lumped_dynamics_scalar (k·ω² drag as printed)
    f0 = (q * r * (jy - jz) - kd0 * p * p - jr_or * q) / jx
    f1 = (p * r * (jz - jx) - kd1 * q * q + jr_or * p) / jy
    f2 = (p * q * (jx - jy) - kd2 * r * r) / jz
    u0, z1_0, z2_0 = _axis_law(P, law, phi, p, x0, x3, x6, f0, jx)
    u1_, z1_1, z2_1 = _axis_law(P, law, theta, q, x1, x4, x7, f1, jy)
    u2, z1_2, z2_2 = _axis_law(P, law, psi, r, x2, x5, x8, f2, jz)
    flags = 0
    if not (math.isfinite(u0) and math.isfinite(u1_) and math.isfinite(u2)):
        flags = 1
        u0 = u1_ = u2 = 0.0
    ref = ((x0, x1, x2), (x3, x4, x5), (x6, x7, x8))
    return ref, (z1_0, z1_1, z1_2), (z2_0, z2_1, z2_2), (u0, u1_, u2), flags
