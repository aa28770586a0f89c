"""PX4's multirotor control allocation (sequential desaturation) for an N-rotor `Geometry`.

The algorithm is PX4's `ControlAllocationSequentialDesaturation`
(src/modules/control_allocator/ControlAllocation/ControlAllocationSequentialDesaturation.cpp) on the
pseudo-inverse of PX4's `ControlAllocationPseudoInverse` (ControlAllocationPseudoInverse.cpp), in double
precision:

- mix = pinv(E) of the (6, n) effectiveness (`Geometry.effectiveness`, numpy.linalg.pinv; PX4's
  matrix::geninv). `updateControlAllocationMatrixScale`: roll and pitch share the scale
  sqrt(max(‖mix_roll‖², ‖mix_pitch‖²) / (n/2)), yaw is scaled by its column's max (with `normalize_rpy`,
  PX4's setNormalizeRPY, true for multirotors; otherwise 1), thrust by the mean norm of the mix's rows'
  thrust part [Fx, Fy, Fz] over the rotors whose norm exceeds FLT_EPSILON (for a planar multirotor
  −Σ mix_Fz / n). `normalizeControlAllocationMatrix` divides each column by its scale when the scale
  exceeds FLT_EPSILON and sets every element with |·| < 1e-3 to 0. `normalize=False` keeps every scale
  at 1 (PX4's update_normalization_scale = false): the raw pseudo-inverse.
- A physical demand c = [τx, τy, τz (N·m), 0, 0, −thrust (N)] is the normalised control c_j·scale_j.
  Only the roll, pitch, yaw and thrust-z columns of the mix are used (Fx, Fy demands are 0).
- Airmode (PX4's MC_AIRMODE): 0 `mixAirmodeDisabled` (thrust only reduced, then roll and pitch reduced,
  then `mixYaw`), 1 `mixAirmodeRP` (thrust moved either way, then `mixYaw`), 2 `mixAirmodeRPY` (full mix,
  thrust moved either way, then yaw reduced). `mixYaw` adds yaw, desaturates it against an upper bound
  raised by 15 % of the range (MINIMUM_YAW_MARGIN), then reduces thrust only. `desaturateActuators`
  applies the gain of `computeDesaturationGain` (k_min + k_max over the actuators outside their range,
  ignoring those whose |vector entry| < 0.2), then half the gain computed again; with increase_only
  a negative first gain stops it.
- `ControlAllocation::clipActuatorSetpoint` clips to [a_min, a_max].

Model: actuator a_i ∈ [a_min, 1] is rotor i's normalised thrust (T_i = ct_i·a_i N), a_min =
(Ω_min/Ω_max)², rotor speed Ω_i = Ω_max·√a_i (rad/s, clipped to [Ω_min, Ω_max]). The realised wrench is
E·a' with a' = Ω_i²/Ω_max² of the returned speeds (so it equals `forward` of them); realised thrust = −Fz.

Failed rotors (PX4's ControlAllocator with CA_FAILURE_MODE, ControlAllocator.cpp
`update_effectiveness_matrix_if_needed`): their effectiveness columns are zeroed and the pseudo-inverse
solved again, the normalisation scales of the healthy geometry kept (PX4 updates them only on a
CONFIGURATION_UPDATE, not on a motor failure); their mix rows are 0 and their command and speed are
forced to 0.

Differences from PX4, on purpose: double precision; non-finite demands count as 0, thrust is clipped to
[0, DEMAND_LIMIT], torques to ±DEMAND_LIMIT; the full mix is computed as (roll + pitch + thrust) + yaw in
every airmode (PX4's mixAirmodeRPY sums the six terms in axis order: equal up to rounding); the module's
zeroing of effectiveness rows whose entries are all <= 0.05 (ControlAllocator.cpp) is not applied (it is
unit-dependent; it only clears the Fx, Fy rows of a planar multirotor, which are zero anyway). PX4's
thrust-reduction-disabled option is not modelled.

`saturated` (both forms): True when any healthy actuator left [a_min, a_max] before the clip, or the
realised thrust differs from the sanitised demand by more than THRUST_TOL_REL × T_max, or a realised
torque component differs from its demand by more than TORQUE_TOL_REL × τ_max, where T_max = Σ_i |E_Fz,i|
and τ_max = max over x, y, z of Σ_i |E_axis,i| of the healthy geometry (N, N·m).

One implementation of the arithmetic: `allocate_flat` works on a flat parameter vector P (layout: the
P_* constants below) in CPython on lists and, the same source, under numba.njit on float64 arrays.
`ScalarRotorAllocator` (floats, one vehicle; the daemon's per-tick call) and `RotorAllocator` (numpy,
broadcasting over a batch axis) are built on it and agree with it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from attctl.core.allocation import DEMAND_LIMIT, Allocation, clean_demand
from attctl.core.geometry import FLT_EPSILON, Geometry

Vec3 = tuple[float, float, float]

#: PX4's ControlAllocationSequentialDesaturation::MINIMUM_YAW_MARGIN: mixYaw's raise of the upper bound.
MINIMUM_YAW_MARGIN = 0.15
#: computeDesaturationGain ignores actuators whose |desaturation vector entry| is below this.
DESAT_MIN_EFFECTIVENESS = 0.2
#: normalizeControlAllocationMatrix sets mix elements with |·| below this to 0.
MIX_CLEAN = 1e-3
#: `saturated` tolerances, relative to the airframe's maximum thrust / torque (see the module doc).
THRUST_TOL_REL = 1e-9
TORQUE_TOL_REL = 1e-9

# Layout of the flat parameter vector P (floats). Per-rotor blocks follow the header; their offsets
# depend on n: failed flags at P_HEADER + i, the mix at P_HEADER + n + 4·i + j (j: MIX_ROLL, MIX_PITCH,
# MIX_YAW, MIX_THRUST; normalised, cleaned, row-major), the effectiveness used by the forward map at
# P_HEADER + 5·n + 4·i + j (j: EFF_MX, EFF_MY, EFF_MZ, EFF_FZ; failed columns zeroed). len(P) = P_HEADER + 9·n.
P_N = 0  # n, rotors (1..8)
P_AIRMODE = 1  # MC_AIRMODE: 0, 1 or 2
P_A_MIN = 2  # a_min = (Ω_min/Ω_max)²
P_A_MAX = 3  # a_max = 1
P_W_MIN = 4  # Ω_min, rad/s
P_W_MAX = 5  # Ω_max, rad/s
P_INV_W_MAX2 = 6  # 1/Ω_max², s²
P_DEMAND_LIMIT = 7  # DEMAND_LIMIT, N and N·m
P_THRUST_TOL = 8  # N (THRUST_TOL_REL · T_max)
P_TORQUE_TOL = 9  # N·m (TORQUE_TOL_REL · τ_max)
P_YAW_MARGIN = 10  # MINIMUM_YAW_MARGIN
P_DESAT_MIN = 11  # DESAT_MIN_EFFECTIVENESS
P_SCALE_ROLL = 12  # normalised control = physical × scale (1 where PX4 does not divide)
P_SCALE_PITCH = 13
P_SCALE_YAW = 14
P_SCALE_THRUST = 15
P_FAST = 16  # 1.0: take the exact fast path when it applies; 0.0: always the full algorithm
P_HEADER = 17
MIX_ROLL, MIX_PITCH, MIX_YAW, MIX_THRUST = 0, 1, 2, 3
EFF_MX, EFF_MY, EFF_MZ, EFF_FZ = 0, 1, 2, 3


def allocate_flat(P: Sequence[float] | np.ndarray, thrust: float, tx: float, ty: float, tz: float,  # noqa: C901, PLR0912, PLR0915
                  out: list[float] | np.ndarray) -> tuple[float, float, float, float, bool]:
    """PX4 sequential desaturation on the parameter vector P; the one implementation of the arithmetic.

    P: the flat parameters (P_* layout), a list of floats or a 1-D float64 array. thrust (N, up) and
    tx, ty, tz (N·m, body FRD) the demand. out (length >= n, list or array) receives the n rotor speeds
    (rad/s); it is also the scratch storage of the actuator values while they are desaturated.
    Returns (realised thrust N, τx, τy, τz N·m, saturated).

    Written for CPython and numba.njit alike (one source, one operation order, so a compiled twin gives
    the same bits): float/int arithmetic, math functions, range loops and indexing only; it is one
    function with its steps inline because nopython code cannot call Python helpers.
    """
    n = int(P[P_N])
    airmode = int(P[P_AIRMODE])
    a_min = P[P_A_MIN]
    a_max = P[P_A_MAX]
    lim = P[P_DEMAND_LIMIT]
    th = float(thrust)
    th = 0.0 if not math.isfinite(th) else (0.0 if th < 0.0 else (lim if th > lim else th))
    ur = float(tx)
    ur = 0.0 if not math.isfinite(ur) else (-lim if ur < -lim else (lim if ur > lim else ur))
    up = float(ty)
    up = 0.0 if not math.isfinite(up) else (-lim if up < -lim else (lim if up > lim else up))
    uy = float(tz)
    uy = 0.0 if not math.isfinite(uy) else (-lim if uy < -lim else (lim if uy > lim else uy))
    # normalised control [roll, pitch, yaw, thrust-z] (thrust-z = −thrust, FRD)
    cr = ur * P[P_SCALE_ROLL]
    cp = up * P[P_SCALE_PITCH]
    cy = uy * P[P_SCALE_YAW]
    cz = -th * P[P_SCALE_THRUST]
    f0 = P_HEADER
    m0 = P_HEADER + n
    e0 = P_HEADER + 5 * n

    # Mix: out = roll + pitch + thrust (without yaw); `fits` says whether it and the full mix
    # (+ yaw) are within [a_min, a_max] for every healthy rotor: then PX4's gains are all 0.
    fits = P[P_FAST] > 0.5
    for i in range(n):
        b = m0 + 4 * i
        v = P[b + MIX_ROLL] * cr + P[b + MIX_PITCH] * cp + P[b + MIX_THRUST] * cz
        out[i] = v
        if P[f0 + i] < 0.5:
            full = v + P[b + MIX_YAW] * cy
            if v < a_min or v > a_max or full < a_min or full > a_max:
                fits = False
    clipped = False
    if fits:
        for i in range(n):
            out[i] = out[i] + P[m0 + 4 * i + MIX_YAW] * cy
    else:
        if airmode == 2:
            for i in range(n):
                out[i] = out[i] + P[m0 + 4 * i + MIX_YAW] * cy
        # The desaturation steps: (mix column, increase_only, add yaw first and raise the upper bound).
        # airmode 0: thrust (reduce only), roll, pitch, then mixYaw: yaw (raised bound), thrust (reduce only)
        # airmode 1: thrust, then mixYaw;  airmode 2: thrust, yaw.
        n_steps = 5 if airmode == 0 else (3 if airmode == 1 else 2)
        thr = P[P_DESAT_MIN]
        raised = a_max + (a_max - a_min) * P[P_YAW_MARGIN]
        for step in range(n_steps):
            col = MIX_THRUST
            increase_only = False
            upper = a_max
            if airmode == 0:
                if step == 0 or step == 4:
                    increase_only = True
                elif step == 1:
                    col = MIX_ROLL
                elif step == 2:
                    col = MIX_PITCH
                else:
                    col = MIX_YAW
            elif airmode == 1:
                if step == 1:
                    col = MIX_YAW
                elif step == 2:
                    increase_only = True
            elif step == 1:
                col = MIX_YAW
            if col == MIX_YAW and airmode != 2:
                # mixYaw: add yaw to the outputs, desaturate it against the raised upper bound
                upper = raised
                for i in range(n):
                    out[i] = out[i] + P[m0 + 4 * i + MIX_YAW] * cy
            # desaturateActuators: gain, then half the gain computed again
            for half in range(2):
                k_min = 0.0
                k_max = 0.0
                for i in range(n):
                    d = P[m0 + 4 * i + col]
                    if abs(d) < thr:
                        continue
                    a = out[i]
                    if a < a_min:
                        k = (a_min - a) / d
                        if k < k_min:
                            k_min = k
                        if k > k_max:
                            k_max = k
                    if a > upper:
                        k = (upper - a) / d
                        if k < k_min:
                            k_min = k
                        if k > k_max:
                            k_max = k
                gain = k_min + k_max
                if half == 0:
                    if increase_only and gain < 0.0:
                        break
                else:
                    gain = 0.5 * gain
                for i in range(n):
                    out[i] = out[i] + gain * P[m0 + 4 * i + col]

    # clip, rotor speeds, realised wrench
    w_min = P[P_W_MIN]
    w_max = P[P_W_MAX]
    inv_w2 = P[P_INV_W_MAX2]
    fz = 0.0
    mx = 0.0
    my = 0.0
    mz = 0.0
    for i in range(n):
        if P[f0 + i] > 0.5:
            out[i] = 0.0
            continue
        a = out[i]
        if a < a_min:
            a = a_min
            clipped = True
        elif a > a_max:
            a = a_max
            clipped = True
        w = w_max * math.sqrt(a)
        w = w_min if w < w_min else (w_max if w > w_max else w)
        out[i] = w
        u = w * w * inv_w2
        b = e0 + 4 * i
        mx += P[b + EFF_MX] * u
        my += P[b + EFF_MY] * u
        mz += P[b + EFF_MZ] * u
        fz += P[b + EFF_FZ] * u
    t_real = -fz
    tol_t = P[P_THRUST_TOL]
    tol_m = P[P_TORQUE_TOL]
    saturated = (clipped or abs(t_real - th) > tol_t or abs(mx - ur) > tol_m or abs(my - up) > tol_m
                 or abs(mz - uy) > tol_m)
    return t_real, mx, my, mz, saturated


def _mix_and_scales(geometry: Geometry, failed: tuple[int, ...], normalize: bool,
                    normalize_rpy: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mix (n, 4) [roll, pitch, yaw, thrust-z] normalised and cleaned, scales (4,) with which a physical
    demand is multiplied, the effectiveness (6, n) with failed columns zeroed).

    PX4 ControlAllocationPseudoInverse.cpp: updatePseudoInverse, updateControlAllocationMatrixScale (on the
    healthy geometry only), normalizeControlAllocationMatrix."""
    n = geometry.n
    eff_healthy = geometry.effectiveness()
    eff = eff_healthy.copy()
    for i in failed:
        eff[:, i] = 0.0
    scale = np.ones(6)
    if normalize:
        mix_h = np.linalg.pinv(eff_healthy)  # (n, 6)
        if normalize_rpy:
            rp = math.sqrt(max(float(mix_h[:, 0] @ mix_h[:, 0]), float(mix_h[:, 1] @ mix_h[:, 1])) / (n / 2.0))
            scale[0] = scale[1] = rp
            scale[2] = float(mix_h[:, 2].max())
        norms = np.sqrt(np.sum(mix_h[:, 3:6] ** 2, axis=1))
        nonzero = int(np.count_nonzero(norms > FLT_EPSILON))
        if nonzero > 0:
            scale[3:6] = float(norms.sum()) / nonzero
    mix = np.linalg.pinv(eff)
    if failed:
        # Beyond PX4 (which re-solves the whole pseudo-inverse without the failed columns, CA_FAILURE_MODE=1):
        # roll, pitch and thrust are mixed from the effectiveness without its yaw row. The full re-solve
        # meets a zero-yaw hover on a PNPNPN hexa by stopping the failed rotor's opposite one too; the four
        # left have dependent roll and yaw rows (Du et al., "Controllability analysis for multirotor
        # helicopter rotor degradation and failure", J. Guid. Control Dyn. 38(5), 2015), so at hover one
        # rotor sits at zero thrust and roll is one-sided. Without the yaw row every healthy rotor carries
        # thrust and roll/pitch act both ways; their yaw by-product is what the yaw column (the full
        # re-solve's, pure yaw) and its desaturation, last in priority, correct as far as they can.
        no_yaw = eff.copy()
        no_yaw[2, :] = 0.0
        mix_rpt = np.linalg.pinv(no_yaw)
        mix[:, [0, 1, 3, 4, 5]] = mix_rpt[:, [0, 1, 3, 4, 5]]
    # PX4 divides a column only when its scale exceeds FLT_EPSILON: the effective scale is 1 otherwise
    eff_scale = np.where(scale > FLT_EPSILON, scale, 1.0)
    if eff_scale[0] != scale[0] or eff_scale[1] != scale[1]:
        eff_scale[0] = eff_scale[1] = 1.0  # PX4 tests scale(0) only and divides roll and pitch together
    mix = mix / eff_scale
    mix[np.abs(mix) < MIX_CLEAN] = 0.0
    for i in failed:
        mix[i, :] = 0.0
    used = mix[:, [0, 1, 2, 5]]
    return used, eff_scale[[0, 1, 2, 5]], eff


def build_params(geometry: Geometry, rotor_speed_min: float, rotor_speed_max: float, airmode: int = 0,
                 failed: Sequence[int] = (), normalize: bool = True, normalize_rpy: bool = True,
                 fast: bool = True) -> list[float]:
    """The flat parameter vector P of `allocate_flat` (a list of floats; the P_* constants give its layout).

    rotor_speed_min/max: Ω_min, Ω_max (rad/s), 0 <= Ω_min < Ω_max. airmode: PX4's MC_AIRMODE (0, 1, 2).
    failed: 0-based indices of failed rotors. normalize / normalize_rpy: see the module doc.
    fast: allow the exact fast path (tests turn it off to compare)."""
    if not (0.0 <= rotor_speed_min < rotor_speed_max):
        raise ValueError("need 0 <= rotor_speed_min < rotor_speed_max")
    if airmode not in (0, 1, 2):
        raise ValueError("airmode (MC_AIRMODE) is 0, 1 or 2")
    n = geometry.n
    fset = tuple(sorted({int(i) for i in failed}))
    if any(not (0 <= i < n) for i in fset):
        raise ValueError(f"failed rotor indices must be in 0..{n - 1}")
    mix, scales, eff = _mix_and_scales(geometry, fset, normalize, normalize_rpy)
    eff_h = geometry.effectiveness()
    t_max = float(np.abs(eff_h[5]).sum())
    m_max = float(np.abs(eff_h[0:3]).sum(axis=1).max())
    w_min, w_max = float(rotor_speed_min), float(rotor_speed_max)
    header = [0.0] * P_HEADER
    header[P_N] = float(n)
    header[P_AIRMODE] = float(airmode)
    header[P_A_MIN] = (w_min / w_max) ** 2
    header[P_A_MAX] = 1.0
    header[P_W_MIN] = w_min
    header[P_W_MAX] = w_max
    header[P_INV_W_MAX2] = 1.0 / (w_max * w_max)
    header[P_DEMAND_LIMIT] = DEMAND_LIMIT
    header[P_THRUST_TOL] = THRUST_TOL_REL * t_max
    header[P_TORQUE_TOL] = TORQUE_TOL_REL * m_max
    header[P_YAW_MARGIN] = MINIMUM_YAW_MARGIN
    header[P_DESAT_MIN] = DESAT_MIN_EFFECTIVENESS
    header[P_SCALE_ROLL:P_SCALE_THRUST + 1] = [float(s) for s in scales]
    header[P_FAST] = 1.0 if fast else 0.0
    flags = [1.0 if i in fset else 0.0 for i in range(n)]
    mix_flat = [float(v) for v in mix.reshape(-1)]
    eff_used = eff[[0, 1, 2, 5], :].T  # (n, 4): Mx, My, Mz, Fz per rotor
    eff_flat = [float(v) for v in eff_used.reshape(-1)]
    return header + flags + mix_flat + eff_flat


class _AllocatorSettings:
    """What both forms report: the rotor count, PX4's MC_AIRMODE (0 disabled, 1 roll/pitch, 2 roll/pitch/yaw)
    and the failed rotors (0-based)."""

    _n: int
    _airmode: int
    _failed: tuple[int, ...]

    @property
    def n(self) -> int:
        """Number of rotors."""
        return self._n

    @property
    def airmode(self) -> int:
        """PX4's MC_AIRMODE (0 disabled, 1 roll/pitch, 2 roll/pitch/yaw)."""
        return self._airmode

    @property
    def failed(self) -> tuple[int, ...]:
        """0-based indices of the failed rotors."""
        return self._failed


class ScalarRotorAllocator(_AllocatorSettings):
    """PX4 sequential desaturation for one vehicle on floats (the daemon's per-tick allocator).

    `allocate(thrust N, torque [τx, τy, τz] N·m)` returns (rotor speeds Ω_1..Ω_n rad/s, realised thrust N,
    realised torque N·m, saturated): the return shape of `attctl.core.allocation.ScalarMixer.allocate`.
    The arithmetic is `allocate_flat`'s; the unsaturated case is inlined here (the same operations in the
    same order, so the same bits) to keep the per-call cost low.
    """

    def __init__(self, geometry: Geometry, rotor_speed_min: float, rotor_speed_max: float, airmode: int = 0,
                 failed: Sequence[int] = (), normalize: bool = True, normalize_rpy: bool = True) -> None:
        self.geometry = geometry
        self.rotor_speed_min = float(rotor_speed_min)
        self.rotor_speed_max = float(rotor_speed_max)
        self._normalize = bool(normalize)
        self._normalize_rpy = bool(normalize_rpy)
        self._failed = tuple(sorted({int(i) for i in failed}))
        self._airmode = int(airmode)
        self._P = build_params(geometry, rotor_speed_min, rotor_speed_max, airmode, self._failed, normalize,
                               normalize_rpy)
        P = self._P
        n = geometry.n
        m0, e0 = P_HEADER + n, P_HEADER + 5 * n
        self._n = n
        self._rows = tuple((P[m0 + 4 * i + MIX_ROLL], P[m0 + 4 * i + MIX_PITCH], P[m0 + 4 * i + MIX_THRUST],
                            P[m0 + 4 * i + MIX_YAW]) for i in range(n))
        self._eff = tuple(tuple(P[e0 + 4 * i + j] for j in range(4)) for i in range(n))
        self._out = [0.0] * n
        # everything the inlined fast path reads, in one tuple (one attribute lookup per call)
        self._k = (P[P_DEMAND_LIMIT], P[P_SCALE_ROLL], P[P_SCALE_PITCH], P[P_SCALE_YAW], P[P_SCALE_THRUST],
                   P[P_A_MIN], P[P_A_MAX], P[P_W_MIN], P[P_W_MAX], P[P_INV_W_MAX2], P[P_THRUST_TOL],
                   P[P_TORQUE_TOL], tuple(r + e for r, e in zip(self._rows, self._eff, strict=True)),
                   not self._failed)

    def params(self) -> np.ndarray:
        """P as a float64 array, for a compiled caller of `allocate_flat`."""
        return np.asarray(self._P, dtype=np.float64)

    def with_failed(self, indices: Sequence[int]) -> ScalarRotorAllocator:
        """The same allocator with the rotors `indices` (0-based) failed (the healthy scales kept)."""
        return ScalarRotorAllocator(self.geometry, self.rotor_speed_min, self.rotor_speed_max, self._airmode,
                                    indices, self._normalize, self._normalize_rpy)

    def forward(self, rotor_speed: Sequence[float]) -> tuple[float, Vec3]:
        """Realised (thrust N, [τx, τy, τz] N·m) of rotor speeds Ω (rad/s): E·(Ω²/Ω_max²), failed rotors 0."""
        inv_w2 = self._P[P_INV_W_MAX2]
        fz = mx = my = mz = 0.0
        for (ex, ey, ez, ef), w in zip(self._eff, rotor_speed, strict=True):
            w = float(w)
            u = w * w * inv_w2
            mx += ex * u
            my += ey * u
            mz += ez * u
            fz += ef * u
        return -fz, (mx, my, mz)

    def allocate(self, thrust: float, torque: Sequence[float]) -> tuple[tuple[float, ...], float, Vec3, bool]:
        """Rotor speeds (rad/s) for collective thrust (N) and torque [τx, τy, τz] (N·m, body FRD)."""
        lim, s_r, s_p, s_y, s_z, a_min, a_max, w_min, w_max, inv_w2, tol_t, tol_m, rows, healthy = self._k
        th, ur, up, uy = clean_demand(thrust, torque, lim)
        if healthy:
            cr, cp, cy, cz = ur * s_r, up * s_p, uy * s_y, -th * s_z
            sqrt = math.sqrt
            speeds = []
            fz = mx = my = mz = 0.0
            for mr, mp, mt, my_, ex, ey, ez, ef in rows:
                v = mr * cr + mp * cp + mt * cz
                a = v + my_ * cy
                if v < a_min or v > a_max or a < a_min or a > a_max:
                    break
                w = w_max * sqrt(a)
                w = w_min if w < w_min else (w_max if w > w_max else w)
                speeds.append(w)
                u = w * w * inv_w2
                mx += ex * u
                my += ey * u
                mz += ez * u
                fz += ef * u
            else:
                t_real = -fz
                sat = (abs(t_real - th) > tol_t or abs(mx - ur) > tol_m or abs(my - up) > tol_m
                       or abs(mz - uy) > tol_m)
                return tuple(speeds), t_real, (mx, my, mz), sat
        out = self._out
        t_real, mx, my, mz, sat = allocate_flat(self._P, th, ur, up, uy, out)
        return tuple(out), t_real, (mx, my, mz), sat

    def actuators(self, control: Sequence[float]) -> tuple[float, ...]:
        """The actuator vector a (clipped, failed rotors 0) for a control in PX4's normalised units.

        control: [roll, pitch, yaw, Fx, Fy, Fz] as PX4's setControlSetpoint takes it (Fx, Fy must be 0;
        Fz = −thrust). With normalize=False these are physical units (N·m, N)."""
        if control[3] != 0.0 or control[4] != 0.0:
            raise ValueError("only the roll, pitch, yaw and thrust-z axes are allocated (Fx = Fy = 0)")
        P = self._P
        w_speeds, _, _, _ = self.allocate(-float(control[5]) / P[P_SCALE_THRUST],
                                          (float(control[0]) / P[P_SCALE_ROLL], float(control[1]) / P[P_SCALE_PITCH],
                                           float(control[2]) / P[P_SCALE_YAW]))
        inv_w2 = P[P_INV_W_MAX2]
        return tuple(w * w * inv_w2 for w in w_speeds)


class RotorAllocator(_AllocatorSettings):
    """`ScalarRotorAllocator`'s algorithm vectorised with numpy (masks instead of branches).

    allocate(thrust (...) N, torque (..., 3) N·m) → `attctl.core.allocation.Allocation` with
    rotor_speed (..., n) rad/s; agrees with `allocate_flat` to rounding (the same operations elementwise).
    """

    def __init__(self, geometry: Geometry, rotor_speed_min: float, rotor_speed_max: float, airmode: int = 0,
                 failed: Sequence[int] = (), normalize: bool = True, normalize_rpy: bool = True) -> None:
        self.geometry = geometry
        self.rotor_speed_min = float(rotor_speed_min)
        self.rotor_speed_max = float(rotor_speed_max)
        self._normalize, self._normalize_rpy = bool(normalize), bool(normalize_rpy)
        self._failed = tuple(sorted({int(i) for i in failed}))
        self._airmode = int(airmode)
        P = build_params(geometry, rotor_speed_min, rotor_speed_max, airmode, self._failed, normalize, normalize_rpy)
        self._P = P
        n = geometry.n
        self._n = n
        m0, e0 = P_HEADER + n, P_HEADER + 5 * n
        self._mix = np.asarray(P[m0:m0 + 4 * n]).reshape(n, 4)
        self._eff = np.asarray(P[e0:e0 + 4 * n]).reshape(n, 4)
        self._failed_mask = np.asarray(P[P_HEADER:P_HEADER + n]) > 0.5

    def with_failed(self, indices: Sequence[int]) -> RotorAllocator:
        """The same allocator with the rotors `indices` failed."""
        return RotorAllocator(self.geometry, self.rotor_speed_min, self.rotor_speed_max, self._airmode, indices,
                              self._normalize, self._normalize_rpy)

    def forward(self, rotor_speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Realised (thrust (...) N, torque (..., 3) N·m) of rotor speeds Ω (rad/s, (..., n))."""
        w = np.asarray(rotor_speed, dtype=float)
        u = w * w * self._P[P_INV_W_MAX2]
        acc = np.zeros((4,) + u.shape[:-1])
        for i in range(self._n):
            for j in range(4):
                acc[j] = acc[j] + self._eff[i, j] * u[..., i]
        return -acc[3], np.stack([acc[0], acc[1], acc[2]], axis=-1)

    def _desaturate(self, a: np.ndarray, col: int, upper: float, increase_only: bool) -> np.ndarray:
        """PX4's desaturateActuators on a batch (..., n) along mix column `col`."""
        P = self._P
        a_min, thr = P[P_A_MIN], P[P_DESAT_MIN]
        d = self._mix[:, col]
        use = np.abs(d) >= thr
        d_safe = np.where(use, d, 1.0)
        apply = np.ones(a.shape[:-1], dtype=bool)
        for half in range(2):
            lo = use & (a < a_min)
            hi = use & (a > upper)
            k_lo = np.where(lo, (a_min - a) / d_safe, 0.0)
            k_hi = np.where(hi, (upper - a) / d_safe, 0.0)
            k_min = np.minimum(0.0, np.minimum(k_lo, k_hi).min(axis=-1))
            k_max = np.maximum(0.0, np.maximum(k_lo, k_hi).max(axis=-1))
            gain = k_min + k_max
            if half == 0:
                if increase_only:
                    apply = ~(gain < 0.0)
            else:
                gain = 0.5 * gain
            gain = np.where(apply, gain, 0.0)
            a = np.where(apply[..., None], a + gain[..., None] * d, a)
        return a

    def allocate(self, thrust: np.ndarray | float, torque: np.ndarray) -> Allocation:
        """Rotor speeds for collective thrust (N, (...)) and torque [τx, τy, τz] (N·m, (..., 3))."""
        P = self._P
        lim = P[P_DEMAND_LIMIT]
        th = np.asarray(thrust, dtype=float)
        tq = np.asarray(torque, dtype=float)
        th = np.clip(np.where(np.isfinite(th), th, 0.0), 0.0, lim)
        tq = np.clip(np.where(np.isfinite(tq), tq, 0.0), -lim, lim)
        th, tq = np.broadcast_arrays(th, tq[..., 0])[0].copy(), tq
        cr = tq[..., 0] * P[P_SCALE_ROLL]
        cp = tq[..., 1] * P[P_SCALE_PITCH]
        cy = tq[..., 2] * P[P_SCALE_YAW]
        cz = -th * P[P_SCALE_THRUST]
        mix = self._mix
        a = (mix[:, MIX_ROLL] * cr[..., None] + mix[:, MIX_PITCH] * cp[..., None]
             + mix[:, MIX_THRUST] * cz[..., None])
        yaw = mix[:, MIX_YAW] * cy[..., None]
        a_min, a_max = P[P_A_MIN], P[P_A_MAX]
        raised = a_max + (a_max - a_min) * P[P_YAW_MARGIN]
        if self._airmode == 0:
            a = self._desaturate(a, MIX_THRUST, a_max, True)
            a = self._desaturate(a, MIX_ROLL, a_max, False)
            a = self._desaturate(a, MIX_PITCH, a_max, False)
        elif self._airmode == 1:
            a = self._desaturate(a, MIX_THRUST, a_max, False)
        else:
            a = a + yaw
            a = self._desaturate(a, MIX_THRUST, a_max, False)
            a = self._desaturate(a, MIX_YAW, a_max, False)
        if self._airmode != 2:
            a = a + yaw
            a = self._desaturate(a, MIX_YAW, raised, False)
            a = self._desaturate(a, MIX_THRUST, a_max, True)
        healthy = ~self._failed_mask
        clipped = (((a < a_min) | (a > a_max)) & healthy).any(axis=-1)
        a = np.clip(a, a_min, a_max)
        w = np.clip(P[P_W_MAX] * np.sqrt(a), P[P_W_MIN], P[P_W_MAX])
        w = np.where(healthy, w, 0.0)
        t_real, tau = self.forward(w)
        sat = (clipped | (np.abs(t_real - th) > P[P_THRUST_TOL])
               | (np.abs(tau - tq) > P[P_TORQUE_TOL]).any(axis=-1))
        return Allocation(w, th, tq, t_real, tau, sat)
