"""The numba kernels of sitl/montecarlo/compiled.py (imported only when numba is installed and wanted).

Module-level functions, so that numba's on-disk cache (cache=True) serves every process after the first.
Each mirrors a numpy stage (control_stages.py, actuation_stages.py, plant_stages.py) operation for
operation; see compiled.py.
"""

from __future__ import annotations

import numba
import numpy as np

jit = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False)


@jit
def _acc(p, q, r, a0, a1, a2, k0, k1, k2, cx, cy, cz, jx, jy, jz, jro, signed):
    # eq. (8) as sitl.plant.PaperBatchStepper._acc / attctl.core.model.lumped_dynamics evaluate it
    if signed:
        d0, d1, d2 = (k0 * p) * abs(p), (k1 * q) * abs(q), (k2 * r) * abs(r)
    else:
        d0, d1, d2 = (k0 * p) * p, (k1 * q) * q, (k2 * r) * r
    f0 = (((q * r) * cx - d0) - jro * q) / jx
    f1 = (((p * r) * cy - d1) + jro * p) / jy
    f2 = ((p * q) * cz - d2) / jz
    return a0 + f0, a1 + f1, a2 + f2


@jit
def _rk4_pass(ang, rates, torque, J, drag, cross, jr_or, signed, h, ang_out, rates_out):
    # one RK4 step of every run (straight-line body: the loop over runs vectorises)
    hh, c = 0.5 * h, h / 6.0
    for i in range(ang.shape[0]):
        jx, jy, jz = J[i, 0], J[i, 1], J[i, 2]
        k0, k1, k2 = drag[i, 0], drag[i, 1], drag[i, 2]
        cx, cy, cz = cross[i, 0], cross[i, 1], cross[i, 2]
        jro = jr_or[i]
        a0, a1, a2 = (torque[i, 0] + 0.0) / jx, (torque[i, 1] + 0.0) / jy, (torque[i, 2] + 0.0) / jz
        p, q, r = rates[i, 0], rates[i, 1], rates[i, 2]
        e0, e1, e2 = _acc(p, q, r, a0, a1, a2, k0, k1, k2, cx, cy, cz, jx, jy, jz, jro, signed)
        p2, q2, r2 = e0 * hh + p, e1 * hh + q, e2 * hh + r
        sw0, sw1, sw2 = e0, e1, e2
        sa0, sa1, sa2 = p2 * 2.0 + p, q2 * 2.0 + q, r2 * 2.0 + r
        e0, e1, e2 = _acc(p2, q2, r2, a0, a1, a2, k0, k1, k2, cx, cy, cz, jx, jy, jz, jro, signed)
        sw0, sw1, sw2 = sw0 + e0 * 2.0, sw1 + e1 * 2.0, sw2 + e2 * 2.0
        p3, q3, r3 = e0 * hh + p, e1 * hh + q, e2 * hh + r
        sa0, sa1, sa2 = sa0 + p3 * 2.0, sa1 + q3 * 2.0, sa2 + r3 * 2.0
        e0, e1, e2 = _acc(p3, q3, r3, a0, a1, a2, k0, k1, k2, cx, cy, cz, jx, jy, jz, jro, signed)
        sw0, sw1, sw2 = sw0 + e0 * 2.0, sw1 + e1 * 2.0, sw2 + e2 * 2.0
        p4, q4, r4 = e0 * h + p, e1 * h + q, e2 * h + r
        e0, e1, e2 = _acc(p4, q4, r4, a0, a1, a2, k0, k1, k2, cx, cy, cz, jx, jy, jz, jro, signed)
        sw0, sw1, sw2 = sw0 + e0, sw1 + e1, sw2 + e2
        sa0, sa1, sa2 = sa0 + p4, sa1 + q4, sa2 + r4
        ang_out[i, 0] = ang[i, 0] + sa0 * c
        ang_out[i, 1] = ang[i, 1] + sa1 * c
        ang_out[i, 2] = ang[i, 2] + sa2 * c
        rates_out[i, 0], rates_out[i, 1], rates_out[i, 2] = p + sw0 * c, q + sw1 * c, r + sw2 * c


@jit
def paper_rk4(ang, rates, torque, J, drag, cross, jr_or, signed, dt, substeps, ang_out, rates_out):
    """`PaperBatchStepper.step` fused over the runs (same operations, same order)."""
    h = dt / substeps
    _rk4_pass(ang, rates, torque, J, drag, cross, jr_or, signed, h, ang_out, rates_out)
    for _ in range(substeps - 1):
        _rk4_pass(ang_out, rates_out, torque, J, drag, cross, jr_or, signed, h, ang_out, rates_out)


@jit
def noise_pre(keys, inc, m1, m2, sin_c, cos_c, u, cs, sn):
    """`CounterNoise.polar` up to the log: u ← (hi32 + ½)·2⁻³², cos θ and sin θ (same operations; flat
    loop, Horner unrolled, so that it vectorises)."""
    s1, s2, s3, s4, s5 = sin_c[0], sin_c[1], sin_c[2], sin_c[3], sin_c[4]
    c1, c2, c3, c4, c5, c6 = cos_c[0], cos_c[1], cos_c[2], cos_c[3], cos_c[4], cos_c[5]
    kf, uf, cf, sf = keys.ravel(), u.ravel(), cs.ravel(), sn.ravel()
    for n in range(kf.shape[0]):
        z = kf[n] + inc
        z = z ^ (z >> np.uint64(30))
        z = z * m1
        z = z ^ (z >> np.uint64(27))
        z = z * m2
        z = z ^ (z >> np.uint64(31))
        uf[n] = (float(z >> np.uint64(32)) + 0.5) * 2.0**-32
        b = (float(z & np.uint64(0xFFFFFFFF)) * 2.0**-32 - 0.5) * (0.5 * np.pi)
        b2 = b * b
        s = (((s5 * b2 + s4) * b2 + s3) * b2 + s2) * b2 + s1  # CounterNoise's Horner order
        s = (s * b2 + 1.0) * b
        c = ((((c6 * b2 + c5) * b2 + c4) * b2 + c3) * b2 + c2) * b2 + c1
        c = c * b2 + 1.0
        t1 = s * c  # sin 2x = 2 sin x cos x, cos 2x = cos² x − sin² x, twice
        c = c * c - s * s
        s = t1 * 2.0
        t1 = s * c
        c = c * c - s * s
        s = t1 * 2.0
        cf[n], sf[n] = c, s


@jit
def noise_measure(log_u, cs, sn, sig_a, sig_r, ang, rates, meas_a, meas_r):
    """r = √(−2 ln u); measured = r cos θ · σ + x (angles), r sin θ · σ + x (rates)."""
    for i in range(ang.shape[0]):
        for j in range(3):
            r = np.sqrt(log_u[i, j] * -2.0)
            meas_a[i, j] = (r * cs[i, j]) * sig_a[i, j] + ang[i, j]
            meas_r[i, j] = (r * sn[i, j]) * sig_r[i, j] + rates[i, j]


@jit
def metrics_update(z1, u, u_prev, first, k, dt, tol, tail, sat, last_out, iae, u_peak, du_peak,
                   final_error, diverged, sat_run, sat_max, sat_count):
    """`MetricsAccumulator.update` (with `saturated`) fused over the runs."""
    inf = np.inf
    for i in range(z1.shape[0]):
        s = sat[i]
        sat_run[i] = (sat_run[i] + 1) * s
        if sat_run[i] > sat_max[i]:
            sat_max[i] = sat_run[i]
        sat_count[i] += s
        bad = False
        for j in range(3):
            az = abs(z1[i, j])
            if az != az:
                az = inf
            au = abs(u[i, j])
            if au != au:
                au = inf
            if az == inf or au == inf:
                bad = True
            if az > tol:
                last_out[i, j] = k
            iae[i, j] = iae[i, j] + az * dt
            if au > u_peak[i, j]:
                u_peak[i, j] = au
            if not first:
                du = abs(u[i, j] - u_prev[i, j]) / dt
                if du != du:
                    du = inf
                if du > du_peak[i, j]:
                    du_peak[i, j] = du
            u_prev[i, j] = u[i, j]
            if tail and az > final_error[i, j]:
                final_error[i, j] = az
        if bad:
            diverged[i] = True


@jit
def alloc_inside(u, t_base, m1, m2, m3, lo_in, hi_in, c, T, w_cmd, want_w):
    """Per-rotor thrusts of the demand (`Allocation.apply`'s order); True where strictly inside the
    limits; the commanded rotor speeds √(T/c) into w_cmd (4, B) when `want_w`."""
    inside = np.empty(u.shape[0], dtype=np.bool_)
    for i in range(u.shape[0]):
        ok = True
        for j in range(4):
            t = ((t_base[j] + u[i, 0] * m1[j]) + u[i, 1] * m2[j]) + u[i, 2] * m3[j]
            T[j, i] = t
            if not (t >= lo_in[i] and t <= hi_in[i]):
                ok = False
            if want_w:
                w_cmd[j, i] = np.sqrt(t / c)
        inside[i] = ok
    return inside


@jit
def lag_wrench(w, w_cmd, e, frac, c, arm, yaw, tq):
    """`RotorLag.step_into` (speeds (4, B) in place) and the eq. (4) torques of the mean speeds."""
    for i in range(w.shape[1]):
        t0 = t1 = t2 = t3 = 0.0
        for j in range(4):
            diff = w[j, i] - w_cmd[j, i]
            m = diff * frac[i] + w_cmd[j, i]
            w[j, i] = diff * e[i] + w_cmd[j, i]
            t = (m * m) * c
            if j == 0:
                t0 = t
            elif j == 1:
                t1 = t
            elif j == 2:
                t2 = t
            else:
                t3 = t
        tq[i, 0] = (t1 - t3) * arm
        tq[i, 1] = (t2 - t0) * arm
        tq[i, 2] = (((t1 - t0) - t2) + t3) * yaw


# --- the paper's laws (attctl.core.laws.law_torque / shaping / sig, the same operations) -----------

pi, tau = np.pi, 2.0 * np.pi


@jit
def _wrap(x):
    # attctl.core.angles.wrap_angle: (x + π) mod 2π − π (numpy's float mod), −π → π
    y = x + pi
    if not (y >= 0.0 and y < tau):
        y = y % tau  # Python's float mod = numpy's: fmod, then + 2π when negative, +0 for 0
    y -= pi
    return pi if y == -pi else y


@jit
def _sign(z):
    if z > 0.0:
        return 1.0
    if z < 0.0:
        return -1.0
    return 0.0 if z == 0.0 else z  # NaN stays NaN (np.sign)


@jit
def law_pre(ang, ref, width, floor, nftbsc, z1, absz, x_or_m, neg_x):
    """z1 = wrap(ξ − ξ_d), |z1|; NFTBSC: x = (z1/l)² and −x; SFTBSC: max(|z1|, floor)."""
    for i in range(ang.shape[0]):
        for j in range(3):
            z = _wrap(ang[i, j] - ref[j])
            z1[i, j] = z
            a = abs(z)
            absz[i, j] = a
            if nftbsc:
                x = z / width
                x = x * x
                x_or_m[i, j] = x
                neg_x[i, j] = -x
            else:
                x_or_m[i, j] = a if not a < floor else floor  # np.maximum (NaN propagates)


@jit
def law_safe(absz, safe):
    """|z| where z ≠ 0, else 1 (NFTBSC's φ′ base)."""
    for i in range(absz.shape[0]):
        for j in range(3):
            safe[i, j] = absz[i, j] if absz[i, j] > 0.0 else 1.0


@jit
def law_mid(law, z1, absz, pa, pw, x, gate_m1, ex, rates, rr, a, k1, z2, abs_z2, dphi_out):
    """φ, φ′ (law 0 = CBSC: z, 1; law 1 = SFTBSC from pa = |z|^a, pw = max(|z|, floor)^(a−1);
    law 2 = NFTBSC from pa, pw = safe^(a−1), x, expm1(−x), exp(−x)), then α, z2 = ω − α, |z2|, φ′."""
    for i in range(z1.shape[0]):
        for j in range(3):
            z = z1[i, j]
            if law == 0:
                phi, dphi = z, 1.0
            elif law == 1:
                phi = pa[i, j] * _sign(z)
                dphi = pw[i, j] * a
            else:
                gate = -gate_m1[i, j]
                phi = (_sign(z) * pa[i, j]) * gate
                xv = x[i, j]
                xe = xv * ex[i, j] if abs(xv) < np.inf else 0.0
                dphi = pw[i, j] * (gate * a + xe * 2.0)
                if not (absz[i, j] > 0.0 and abs(dphi) < np.inf):
                    dphi = 0.0
            alpha = rr[j] - phi * k1
            w = rates[i, j] - alpha
            z2[i, j] = w
            abs_z2[i, j] = abs(w)
            dphi_out[i, j] = dphi


@jit
def law_post(linear_v, z1, z2, pz2, dphi, rates, rr, racc, k1, k2, J, drag, jr_or, u):
    """α̇, v = −z1 − k2 ψ(z2) (ψ = z2 for CBSC, else pz2 = |z2|^a signed), f_ξ (nominal model), u (eq. 14)."""
    jx, jy, jz = J[0], J[1], J[2]
    cx, cy, cz = jy - jz, jz - jx, jx - jy
    for i in range(z1.shape[0]):
        p, q, r = rates[i, 0], rates[i, 1], rates[i, 2]
        d0, d1, d2 = (drag[0] * p) * p, (drag[1] * q) * q, (drag[2] * r) * r
        f0 = (((q * r) * cx - d0) - jr_or * q) / jx
        f1 = (((p * r) * cy - d1) + jr_or * p) / jy
        f2 = ((p * q) * cz - d2) / jz
        for j in range(3):
            ad = racc[j] - (dphi[i, j] * k1) * (rates[i, j] - rr[j])
            w = z2[i, j]
            psi = w if linear_v else pz2[i, j] * _sign(w)
            v = -z1[i, j] - psi * k2
            f = f0 if j == 0 else (f1 if j == 1 else f2)
            u[i, j] = ((-f + ad) + v) * J[j]



@jit
def true_error(ang, ref, z1):
    """z1 = wrap(ξ − ξ_d) per run (`SensorNoise.true_error`)."""
    for i in range(ang.shape[0]):
        for j in range(3):
            z1[i, j] = _wrap(ang[i, j] - ref[j])


@jit
def delay_push(line, start, u, rows, out):
    """`DelayLine.push`: u into the line's rows start…start+B−1, then out[i] = line[rows[i]]."""
    for i in range(u.shape[0]):
        for j in range(3):
            line[start + i, j] = u[i, j]
    for i in range(u.shape[0]):
        r = rows[i]
        for j in range(3):
            out[i, j] = line[r, j]


@jit
def rates_within(rates, max_rate):
    """True when every |rate| <= max_rate (NaN fails): `DivergenceGuard.check`'s fast test."""
    for i in range(rates.shape[0]):
        for j in range(3):
            if not abs(rates[i, j]) <= max_rate:
                return False
    return True
