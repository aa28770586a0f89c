"""N-rotor geometry in body FRD and its effectiveness matrix, as PX4's control allocator builds it.

A `Rotor` is what PX4 calls one entry of `ActuatorEffectivenessRotors::Geometry` (the parameters
CA_ROTORn_PX/PY/PZ, CA_ROTORn_AX/AY/AZ, CA_ROTORn_CT, CA_ROTORn_KM): its position (m, body FRD), its
thrust axis (body FRD, normalised when used), ct (N: the thrust at full command, Ω = Ω_max) and km
(m: the moment ratio; km > 0 means the rotor spins counter-clockwise seen from above, its reaction
moment is +z yaw in FRD). `Geometry.effectiveness()` is PX4's
`ActuatorEffectivenessRotors::computeEffectivenessMatrix`
(src/modules/control_allocator/ActuatorEffectiveness/ActuatorEffectivenessRotors.cpp): per unit actuator
command, rows [Mx, My, Mz (N·m), Fx, Fy, Fz (N)].

Presets (`preset(name, arm_length, ct, km)`) give the paper's eq. (4) '+' quad and PX4's generic quad X,
quad + and hexa X layouts; `HUMMINGBIRD` / `hummingbird_geometry()` are RotorPy's AscTec Hummingbird.

Pure: numpy and math only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]

#: C's FLT_EPSILON (2⁻²³): PX4's threshold for a rotor's axis norm and its |ct| (single precision there).
FLT_EPSILON = 1.1920928955078125e-07

#: Most rotors a geometry may have (PX4's ActuatorEffectivenessRotors::NUM_ROTORS_MAX is 12; attctl's
#: allocation is specified for 1..8).
MAX_ROTORS = 8

PRESETS = ("paper_plus", "quad_x", "quad_plus", "hexa_x")


@dataclass(frozen=True)
class Rotor:
    """One rotor (PX4's CA_ROTORn_* parameters).

    position: (x, y, z) m, body FRD, relative to the centre of mass.
    ct: N, the rotor's thrust at full command (Ω = Ω_max), PX4's CA_ROTORn_CT.
    km: m, moment ratio, PX4's CA_ROTORn_KM; > 0: spins counter-clockwise seen from above (reaction
        moment +z in FRD), < 0: clockwise.
    axis: thrust direction, body FRD (normalised when used), default (0, 0, −1) = up.
    """

    position: Vec3
    ct: float
    km: float
    axis: Vec3 = (0.0, 0.0, -1.0)


@dataclass(frozen=True)
class Geometry:
    """1..8 rotors in PX4's actuator order (index i is PX4's motor i+1, CA_ROTORi)."""

    rotors: tuple[Rotor, ...]

    def __post_init__(self) -> None:
        if not (1 <= len(self.rotors) <= MAX_ROTORS):
            raise ValueError(f"a geometry has 1..{MAX_ROTORS} rotors, got {len(self.rotors)}")

    @property
    def n(self) -> int:
        """Number of rotors."""
        return len(self.rotors)

    @property
    def spin(self) -> tuple[float, ...]:
        """s_i = −sign(km_i): +1 for a clockwise rotor (seen from above), −1 counter-clockwise, 0 for km = 0.

        With this sign the paper's residual rotor speed is Ω_r = Σ s_i Ω_i (Ω1 − Ω2 + Ω3 − Ω4 for the
        `paper_plus` preset)."""
        return tuple(-1.0 if r.km > 0 else (1.0 if r.km < 0 else 0.0) for r in self.rotors)

    def effectiveness(self) -> np.ndarray:
        """(6, n): rows [Mx, My, Mz (N·m), Fx, Fy, Fz (N)] per unit actuator command, body FRD.

        Exactly PX4's ActuatorEffectivenessRotors::computeEffectivenessMatrix (in double precision):
        the axis is normalised (a rotor whose axis norm is <= FLT_EPSILON is skipped, its column 0);
        a rotor with |ct| < FLT_EPSILON is skipped; thrust = ct·axis, moment = ct·(position × axis) −
        ct·km·axis."""
        eff = np.zeros((6, self.n))
        for i, r in enumerate(self.rotors):
            axis = np.asarray(r.axis, dtype=float)
            norm = float(np.linalg.norm(axis))
            if not norm > FLT_EPSILON:
                continue
            axis = axis / norm
            ct, km = float(r.ct), float(r.km)
            if abs(ct) < FLT_EPSILON:
                continue
            thrust = ct * axis
            moment = ct * np.cross(np.asarray(r.position, dtype=float), axis) - ct * km * axis
            eff[0:3, i] = moment
            eff[3:6, i] = thrust
        return eff

    def residual(self, rotor_speed: np.ndarray) -> np.ndarray:
        """Σ s_i Ω_i (rad/s) of rotor speeds Ω (rad/s, (..., n)) → (...)."""
        w = np.asarray(rotor_speed, dtype=float)
        return w @ np.asarray(self.spin, dtype=float)

    def residual_scalar(self, rotor_speed: Sequence[float]) -> float:
        """`residual` on floats: Σ s_i Ω_i (rad/s)."""
        total = 0.0
        for s, w in zip(self.spin, rotor_speed, strict=True):
            total += s * float(w)
        return total


def _layout(xy: Sequence[tuple[float, float]], signs: Sequence[float], ct: float, km: float) -> Geometry:
    """Rotors in the body plane at the given (x, y) (m, body FRD), with km = sign·km."""
    return Geometry(tuple(Rotor((float(x), float(y), 0.0), float(ct), s * float(km))
                          for (x, y), s in zip(xy, signs, strict=True)))


def preset(name: str, arm_length: float, ct: float, km: float) -> Geometry:
    """A named layout (see PRESETS) with arm length l (m), every rotor's ct (N) and |km| (m).

    km > 0 is the magnitude; each rotor's sign comes from the layout:

    - ``paper_plus``: the paper's eq. (4) order: rotor 1 aft (−l, 0, 0), 2 left (0, −l, 0), 3 front
      (+l, 0, 0), 4 right (0, +l, 0); km −, +, −, +. Its rows (Mx, My, Mz, −Fz) with ct = 1 are eq. (4)'s
      M = [[1,1,1,1],[0,l,0,−l],[−l,0,l,0],[−b,b,−b,b]] with b = km (`attctl.core.allocation.effectiveness`).
    - ``quad_x``: PX4's quad X (ROMFS/px4fmu_common/init.d/airframes/4001_quad_x, CA_ROTOR0..3_PX/PY/KM):
      0 front-right (+d, +d), 1 rear-left (−d, −d), 2 front-left (+d, −d), 3 rear-right (−d, +d),
      d = l/√2; km +, +, −, −.
    - ``quad_plus``: PX4's quad + (ROMFS/px4fmu_common/init.d/airframes/5001_quad_+): 0 right (0, +l),
      1 left (0, −l), 2 front (+l, 0), 3 rear (−l, 0); km +, +, −, −.
    - ``hexa_x``: PX4's generic hexa X (ROMFS/px4fmu_common/init.d/airframes/6001_hexa_x, radius 0.5 m
      there: CA_ROTOR0 (0, 0.5) KM −0.05, 1 (0, −0.5) KM +0.05 (the default), 2 (0.43, −0.25) −0.05,
      3 (−0.43, 0.25) +0.05, 4 (0.43, 0.25) +0.05, 5 (−0.43, −0.25) −0.05). Here at radius l on the
      exact bearings 90°, −90°, −30°, 150°, 30°, −150° (PX4's 0.43 is 0.5·cos 30° rounded); km −, +, −,
      +, +, −.
    """
    if not (arm_length > 0 and ct > 0 and km >= 0):
        raise ValueError("need arm_length > 0, ct > 0, km >= 0")
    el = float(arm_length)
    if name == "paper_plus":
        return _layout(((-el, 0.0), (0.0, -el), (el, 0.0), (0.0, el)), (-1.0, 1.0, -1.0, 1.0), ct, km)
    if name == "quad_x":
        d = el / math.sqrt(2.0)
        return _layout(((d, d), (-d, -d), (d, -d), (-d, d)), (1.0, 1.0, -1.0, -1.0), ct, km)
    if name == "quad_plus":
        return _layout(((0.0, el), (0.0, -el), (el, 0.0), (-el, 0.0)), (1.0, 1.0, -1.0, -1.0), ct, km)
    if name == "hexa_x":
        c, h = el * math.sqrt(3.0) / 2.0, el / 2.0
        return _layout(((0.0, el), (0.0, -el), (c, -h), (-c, h), (c, h), (-c, -h)),
                       (-1.0, 1.0, -1.0, 1.0, 1.0, -1.0), ct, km)
    raise ValueError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")


#: RotorPy's 0.70710678118 (its literal for 1/√2 in the Hummingbird's rotor positions).
_ROTORPY_SQRT_HALF = 0.70710678118


@dataclass(frozen=True)
class RotorPyQuadParams:
    """A quadrotor's parameters as RotorPy states them (body FLU: x forward, y left, z up).

    Source: RotorPy, rotorpy/vehicles/hummingbird_params.py, `quad_params` (github.com/spencerfolk/rotorpy),
    the AscTec Hummingbird. rotor_positions_flu are RotorPy's r1..r4 (m, FLU); rotor_directions its
    `rotor_directions`: RotorPy's yaw moment of rotor i is rotor_dir_i·k_m·Ω_i² about FLU +z
    (rotorpy/vehicles/multirotor.py, `Multirotor.compute_body_wrench`, M_yaw, and the yaw row k·rotor_dir
    of `f_to_TM` in `Multirotor.__init__`), so rotor_dir = +1 is a clockwise rotor seen from above.
    """

    mass: float  # kg
    Ixx: float  # kg·m²
    Iyy: float  # kg·m²
    Izz: float  # kg·m²
    arm_length: float  # m (RotorPy's d)
    rotor_positions_flu: tuple[Vec3, Vec3, Vec3, Vec3]  # m, FLU, r1..r4
    rotor_directions: tuple[float, float, float, float]  # RotorPy's rotor_dir
    k_eta: float  # N·s² (thrust per (rad/s)²)
    k_m: float  # N·m·s² (yaw moment per (rad/s)²)
    rotor_speed_min: float  # rad/s
    rotor_speed_max: float  # rad/s
    tau_m: float  # s, motor time constant
    source: str


def _rotorpy_hummingbird() -> RotorPyQuadParams:
    d = 0.17
    s = _ROTORPY_SQRT_HALF
    return RotorPyQuadParams(
        mass=0.500, Ixx=3.65e-3, Iyy=3.68e-3, Izz=7.03e-3, arm_length=d,
        rotor_positions_flu=((d * s, d * s, 0.0), (d * s, -d * s, 0.0), (-d * s, -d * s, 0.0), (-d * s, d * s, 0.0)),
        rotor_directions=(1.0, -1.0, 1.0, -1.0),
        k_eta=5.57e-06, k_m=1.36e-07, rotor_speed_min=0.0, rotor_speed_max=1500.0, tau_m=0.005,
        source="RotorPy rotorpy/vehicles/hummingbird_params.py quad_params (github.com/spencerfolk/rotorpy)",
    )


#: The AscTec Hummingbird as RotorPy models it (see RotorPyQuadParams for the source).
HUMMINGBIRD = _rotorpy_hummingbird()

#: PX4 quad-X index i ← RotorPy rotor HUMMINGBIRD_PX4_ORDER[i] (0-based: 1 is RotorPy's r2).
HUMMINGBIRD_PX4_ORDER = (1, 3, 0, 2)
#: RotorPy's own rotor order r1..r4 (what its PX4Multirotor takes `HIL_ACTUATOR_CONTROLS.controls[i]` as).
ROTORPY_ORDER = (0, 1, 2, 3)


def hummingbird_geometry(params: RotorPyQuadParams = HUMMINGBIRD,
                         order: Sequence[int] = HUMMINGBIRD_PX4_ORDER) -> Geometry:
    """RotorPy's Hummingbird as a `Geometry` in PX4's quad-X order (or output i ← RotorPy rotor `order[i]`,
    e.g. ROTORPY_ORDER: r1 front-left, r2 front-right, r3 rear-right, r4 rear-left), body FRD.

    FLU → FRD: (x, y, z) → (x, −y, −z). RotorPy's rotors (FLU) are r1 (+d/√2, +d/√2) front-left,
    r2 (+, −) front-right, r3 (−, −) rear-right, r4 (−, +) rear-left, rotor_dir (1, −1, 1, −1). A yaw
    moment +k·T about FLU +z is −k·T about FRD +z, so PX4's km = −rotor_dir·k with k = k_m/k_eta (m):
    r1, r3 (rotor_dir +1) spin clockwise seen from above (km < 0), r2, r4 counter-clockwise (km > 0).

    PX4 index ← RotorPy rotor:  0 front-right ← r2 (km +k),  1 rear-left ← r4 (km +k),
    2 front-left ← r1 (km −k),  3 rear-right ← r3 (km −k)  — PX4's quad-X order and km signs (+, +, −, −).
    ct = k_eta·Ω_max² (N, thrust at full command); axis (0, 0, −1) (FLU +z is FRD −z).
    """
    k = params.k_m / params.k_eta
    ct = params.k_eta * params.rotor_speed_max**2
    rotors = []
    if sorted(order) != [0, 1, 2, 3]:
        raise ValueError(f"order {tuple(order)}: a permutation of RotorPy's rotors 0..3 expected")
    for j in order:
        x, y, z = params.rotor_positions_flu[j]
        rotors.append(Rotor((x, -y, -z), ct, -params.rotor_directions[j] * k))
    return Geometry(tuple(rotors))
