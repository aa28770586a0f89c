"""Configuration of the Monte Carlo study (`attctl montecarlo`, configs/montecarlo.yaml).

Strict YAML → frozen dataclasses through attctl.config.sections's generic `build` /
`load_config` / `field_`: unknown keys, wrong types, non-finite numbers and
out-of-range values raise `ConfigError` naming the dotted key.

Every uncertain quantity is a `Dist` (one scalar distribution, drawn
independently per run, and per axis for the 3-vector ones):
    const    value
    uniform  U[low, high]
    normal   N(mean, std²) clipped to [low, high]
    choice   one of `values`, with probabilities `weights` (normalised; empty = equal)
The support of each distribution is checked against the physical range of its
parameter (e.g. inertia scale in [0.05, 20], control period in [1e-4, 0.02] s).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from attctl.config.schema import field_, packaged_config
from attctl.config.sections import AirframeConfig
from attctl.core.laws import PAPER_LAWS, LawParams, parse_exponent
from attctl.core.model import GRAVITY
from attctl.core.registry import LAW_NAMES

#: The embedded defaults spelled out as YAML (`attctl montecarlo -c`; tests keep it equal to
#: MonteCarloConfig()): configs/montecarlo.yaml, shipped as package data (attctl.config.sections.packaged_config).
DEFAULT_CONFIG = packaged_config("montecarlo.yaml")
DIST_KINDS = ("const", "uniform", "normal", "choice")


@dataclass(frozen=True)
class Dist:
    """One scalar distribution (see the module docstring); units are those of its parameter."""

    kind: str = field_("const", choices=DIST_KINDS, doc="const | uniform | normal | choice")
    value: float = field_(0.0, doc="const: the value")
    low: float = field_(0.0, doc="uniform: lower bound; normal: lower clip bound")
    high: float = field_(0.0, doc="uniform: upper bound; normal: upper clip bound")
    mean: float = field_(0.0, doc="normal: mean")
    std: float = field_(0.0, lo=0.0, doc="normal: standard deviation")
    values: list[float] = field_([], doc="choice: the values")
    weights: list[float] = field_([], doc="choice: probabilities (normalised); empty = equal")

    def validate(self) -> None:
        """Parameter consistency per kind (attctl.config.sections.build calls this)."""
        if self.kind == "uniform" and not self.low <= self.high:
            raise ValueError(f"uniform needs low <= high, got low={self.low}, high={self.high}")
        if self.kind == "normal":
            if not self.low < self.high:
                raise ValueError(f"normal needs clip bounds low < high, got low={self.low}, high={self.high}")
            if not self.low <= self.mean <= self.high:
                raise ValueError(f"normal mean {self.mean} outside its clip bounds [{self.low}, {self.high}]")
        if self.kind == "choice":
            if not self.values:
                raise ValueError("choice needs a non-empty list of values")
            if self.weights:
                if len(self.weights) != len(self.values):
                    raise ValueError(f"weights has {len(self.weights)} entries, values {len(self.values)}")
                if any(w < 0 for w in self.weights) or sum(self.weights) <= 0:
                    raise ValueError("weights must be >= 0 with a positive sum")

    def support(self) -> tuple[float, float]:
        """(min, max) of the values this distribution can produce."""
        if self.kind == "const":
            return self.value, self.value
        if self.kind in ("uniform", "normal"):
            return self.low, self.high
        vals = [v for v, w in zip(self.values, self.weights or [1.0] * len(self.values), strict=True) if w > 0]
        return min(vals), max(vals)

    def support_values(self) -> list[float]:
        """The values a `choice` can produce (positive weight); [value] for const."""
        if self.kind == "const":
            return [self.value]
        if self.kind == "choice":
            ws = self.weights or [1.0] * len(self.values)
            return sorted({v for v, w in zip(self.values, ws, strict=True) if w > 0})
        raise ValueError(f"{self.kind} has a continuous support")

    @property
    def varies(self) -> bool:
        """True when the distribution can produce more than one value."""
        lo, hi = self.support()
        return hi > lo

    def sample(self, rng: np.random.Generator, size: tuple[int, ...]) -> np.ndarray:
        """`size` independent draws (float64). Const draws consume no randomness."""
        if self.kind == "const":
            return np.full(size, self.value)
        if self.kind == "uniform":
            return rng.uniform(self.low, self.high, size)
        if self.kind == "normal":
            return np.clip(rng.normal(self.mean, self.std, size), self.low, self.high)
        vals = np.asarray(self.values, dtype=float)
        ws = np.asarray(self.weights or [1.0] * len(vals), dtype=float)
        return vals[rng.choice(len(vals), size=size, p=ws / ws.sum())]


def _dist_class(name: str, **defaults) -> type[Dist]:
    """A `Dist` subclass whose field defaults are a parameter's default distribution.

    (attctl.config.sections.build fills a missing nested section from its class defaults, so each
    parameter gets its own class; keys left out of a file or --set keep these defaults.)
    """
    base = {f.name: f for f in dataclasses.fields(Dist)}
    spec = []
    for key, v in defaults.items():
        f = base[key]
        if isinstance(v, list):
            fld = dataclasses.field(default_factory=lambda v=v: list(v), metadata=f.metadata)
        else:
            fld = dataclasses.field(default=v, metadata=f.metadata)
        spec.append((key, f.type, fld))
    cls = dataclasses.make_dataclass(name, spec, bases=(Dist,), frozen=True)
    cls.__module__ = __name__  # picklable by name (spawned workers)
    return cls


InertiaScaleDist = _dist_class("InertiaScaleDist", kind="uniform", low=0.8, high=1.2)
DragScaleDist = _dist_class("DragScaleDist", kind="uniform", low=0.5, high=1.5)
RotorInertiaDist = _dist_class("RotorInertiaDist", kind="uniform", low=4.0e-5, high=8.0e-5)
ResidualRotorSpeedDist = _dist_class("ResidualRotorSpeedDist", kind="uniform", low=0.0, high=20.0)
X0AngleDist = _dist_class("X0AngleDist", kind="normal", mean=0.0, std=0.1, low=-0.3, high=0.3)
X0RateDist = _dist_class("X0RateDist", kind="normal", mean=0.0, std=0.3, low=-1.0, high=1.0)
AngleNoiseDist = _dist_class("AngleNoiseDist", kind="uniform", low=0.0, high=0.003)
RateNoiseDist = _dist_class("RateNoiseDist", kind="uniform", low=0.0, high=0.01)
DelayDist = _dist_class("DelayDist", kind="choice", values=[0.0, 1.0, 2.0], weights=[0.5, 0.3, 0.2])
PeriodDist = _dist_class("PeriodDist", kind="choice", values=[0.001, 0.002, 0.004], weights=[0.6, 0.25, 0.15])
RotorLagDist = _dist_class("RotorLagDist", kind="uniform", low=0.005, high=0.05)
RotorSpeedMinDist = _dist_class("RotorSpeedMinDist", kind="const", value=0.0)
RotorSpeedMaxDist = _dist_class("RotorSpeedMaxDist", kind="uniform", low=340.0, high=460.0)


#: name → (physical range of the support, unit, what it is). Order = draw-stream index.
DRAW_SPECS: dict[str, tuple[float, float, str, str]] = {
    "inertia_scale": (0.05, 20.0, "-", "true/nominal Jxx, Jyy, Jzz, per axis (the controller keeps the nominal)"),
    "drag_scale": (0.0, 100.0, "-", "true/nominal k4, k5, k6, per axis"),
    "rotor_inertia": (0.0, 1e-2, "kg·m²", "Jr of the plant"),
    "residual_rotor_speed": (-1e4, 1e4, "rad/s", "Ω_r of the plant (constant per run)"),
    "x0_angle_offset": (-1.0, 1.0, "rad", "added to the paper's x(0) angles, per axis"),
    "x0_rate_offset": (-10.0, 10.0, "rad/s", "added to the paper's x(0) rates, per axis"),
    "angle_noise_std": (0.0, 0.1, "rad", "σ of white Gaussian noise on the measured angles"),
    "rate_noise_std": (0.0, 1.0, "rad/s", "σ of white Gaussian noise on the measured rates"),
    "delay_periods": (0, 50, "periods", "output delay: torque applied this many control periods late"),
    "control_period": (1e-4, 0.02, "s", "control period = RK4 step (a discrete set: batched by period)"),
    "rotor_lag_tau": (0.0, 1.0, "s", "first-order rotor lag time constant, τ Ω̇ = Ω_cmd − Ω"),
    "rotor_speed_min": (0.0, 1e5, "rad/s", "lower rotor-speed limit of the allocation"),
    "rotor_speed_max": (1.0, 1e5, "rad/s", "upper rotor-speed limit of the allocation"),
}
VECTOR_DRAWS = ("inertia_scale", "drag_scale", "x0_angle_offset", "x0_rate_offset")


@dataclass(frozen=True)
class DrawsConfig:
    """The distributions of the uncertain quantities (see DRAW_SPECS for units and meaning)."""

    inertia_scale: InertiaScaleDist = field_(InertiaScaleDist())
    drag_scale: DragScaleDist = field_(DragScaleDist())
    rotor_inertia: RotorInertiaDist = field_(RotorInertiaDist())
    residual_rotor_speed: ResidualRotorSpeedDist = field_(ResidualRotorSpeedDist())
    x0_angle_offset: X0AngleDist = field_(X0AngleDist())
    x0_rate_offset: X0RateDist = field_(X0RateDist())
    angle_noise_std: AngleNoiseDist = field_(AngleNoiseDist())
    rate_noise_std: RateNoiseDist = field_(RateNoiseDist())
    delay_periods: DelayDist = field_(DelayDist())
    control_period: PeriodDist = field_(PeriodDist())
    rotor_lag_tau: RotorLagDist = field_(RotorLagDist())
    rotor_speed_min: RotorSpeedMinDist = field_(RotorSpeedMinDist())
    rotor_speed_max: RotorSpeedMaxDist = field_(RotorSpeedMaxDist())

    def validate(self) -> None:
        """Each support within its parameter's physical range (DRAW_SPECS); discrete sets where needed."""
        for name, (lo, hi, unit, _) in DRAW_SPECS.items():
            d: Dist = getattr(self, name)
            s_lo, s_hi = d.support()
            if s_lo < lo or s_hi > hi:
                raise ValueError(f"{name}: support [{s_lo:g}, {s_hi:g}] outside the allowed "
                                 f"[{lo:g}, {hi:g}] {unit}")
        for name in ("delay_periods", "control_period"):
            d = getattr(self, name)
            if d.kind not in ("const", "choice"):
                raise ValueError(f"{name}: must be const or choice (a discrete set), got {d.kind}")
        for v in self.delay_periods.support_values():
            if not float(v).is_integer():
                raise ValueError(f"delay_periods: {v} is not a whole number of control periods")
        if self.rotor_speed_min.support()[1] >= self.rotor_speed_max.support()[0]:
            raise ValueError("rotor_speed_min: its support must lie below that of rotor_speed_max")


@dataclass(frozen=True)
class GainsConfig:
    """Gains shared by the laws (the paper's section IV values); smooth_eps and observer_bandwidth are
    attctl's own SNFTBSC's (attctl.core.snftbsc), the paper's laws ignore them."""

    k1: float = field_(2.0, lo=0.0, hi=1000.0, lo_open=True, doc="1/s")
    k2: float = field_(2.0, lo=0.0, hi=1000.0, lo_open=True, doc="1/s")
    exponent: str = field_("1/7", check=parse_exponent, doc="a = 2s-1, ratio of odd integers in (0,1)")
    smoothing_width: float = field_(0.1, lo=0.0, hi=10.0, lo_open=True, doc="l of eq. (11), rad")
    smooth_eps: float = field_(0.1, lo=1e-3, hi=10.0, doc="SNFTBSC: ε of the regularised powers, rad / rad/s")
    observer_bandwidth: float = field_(12.0, lo=0.0, hi=200.0, doc="SNFTBSC: observer bandwidth, rad/s")

    def law_params(self) -> LawParams:
        """The laws' parameters (attctl.core.laws.LawParams)."""
        return LawParams(self.k1, self.k2, parse_exponent(self.exponent), self.smoothing_width, self.smooth_eps,
                         self.observer_bandwidth)


@dataclass(frozen=True)
class SpecConfig:
    """The success specification a run is judged against."""

    settle_tol: float = field_(0.02, lo=0.0, hi=1.0, lo_open=True, doc="|z1| band, rad")
    settle_within: float = field_(3.0, lo=0.0, hi=600.0, lo_open=True,
                                  doc="every axis inside the band from this time (s) to the end")
    max_saturation: float = field_(0.2, lo=0.0, hi=600.0,
                                   doc="longest allowed stretch of allocation saturation, s")


@dataclass(frozen=True)
class MonteCarloConfig:
    """`attctl montecarlo` (configs/montecarlo.yaml)."""

    runs: int = field_(1000, lo=1, hi=10_000_000, doc="runs per law")
    laws: list[str] = field_(list(PAPER_LAWS), choices=LAW_NAMES, doc="laws to compare (the paper's three by "
                                                                      "default; snftbsc is attctl's own)")
    seed: int = field_(20260101, lo=0, hi=2**63 - 1, doc="root seed")
    batch_size: int = field_(2500, lo=1, hi=200_000, doc="runs per batch (part of the study's identity)")
    duration: float = field_(10.0, lo=0.1, hi=600.0, doc="horizon, s")
    plant_substeps: int = field_(1, lo=1, hi=100, doc="RK4 steps per control period")
    allocation: str = field_("eq4", choices=("eq4", "ideal"),
                             doc="eq4: bounded allocation (eq. (4) on airframe preset paper_plus, PX4's sequential "
                                 "desaturation on the others); ideal: torques applied as commanded")
    airmode: int = field_(0, lo=0, hi=2, doc="PX4's MC_AIRMODE of the allocation on airframes other than "
                                             "paper_plus: 0 disabled (PX4's default), 1 roll/pitch, 2 roll/pitch/yaw")
    max_rate: float = field_(100.0, lo=1.0, hi=1e6, doc="|body rate| beyond which a run is diverged, rad/s")
    gains: GainsConfig = field_(GainsConfig())
    airframe: AirframeConfig = field_(AirframeConfig())
    draws: DrawsConfig = field_(DrawsConfig())
    spec: SpecConfig = field_(SpecConfig())

    def validate(self) -> None:
        """Cross-field checks (attctl.config.sections.build calls this); ValueError names the key."""
        if not self.laws:
            raise ValueError("laws: choose at least one of " + ", ".join(LAW_NAMES))
        if len(set(self.laws)) != len(self.laws):
            raise ValueError(f"laws: duplicates in {self.laws}")
        for dt in self.draws.control_period.support_values():
            n = round(self.duration / dt)
            if n < 2 or abs(n * dt - self.duration) > 1e-9 * max(1.0, self.duration):
                raise ValueError(f"draws.control_period: duration {self.duration:g} s is not a whole "
                                 f"number (>= 2) of periods of {dt:g} s")
        if self.spec.settle_within > self.duration:
            raise ValueError(f"spec.settle_within: {self.spec.settle_within:g} s exceeds the duration")
        if self.airmode != 0 and (self.allocation != "eq4" or self.airframe.model().is_paper_plus):
            raise ValueError("airmode: PX4's MC_AIRMODE applies to the allocation of airframes other than "
                             "paper_plus (eq. (4) has its own desaturation) with allocation: eq4")
        hover = self.hover_rotor_speed
        if self.draws.rotor_speed_max.support()[0] <= hover:
            raise ValueError(f"draws.rotor_speed_max: must exceed the hover speed {hover:.1f} rad/s")
        if self.draws.rotor_speed_min.support()[1] >= hover:
            raise ValueError(f"draws.rotor_speed_min: must stay below the hover speed {hover:.1f} rad/s")

    @property
    def hover_rotor_speed(self) -> float:
        """Ω at which four rotors carry m·g, rad/s (paper_plus); on another airframe the fastest rotor's speed
        at hover thrust and zero torque (the pseudo-inverse of its effectiveness)."""
        a = self.airframe
        af = a.model()
        if af.is_paper_plus:
            return math.sqrt(a.mass * GRAVITY / (4.0 * a.thrust_coeff))
        demand = np.zeros(6)
        demand[5] = -af.hover_thrust  # Fz = −thrust (FRD)
        share = np.linalg.pinv(af.rotors.effectiveness()) @ demand  # a_i = (Ω_i/Ω_max)²
        return float(a.rotor_speed_max * math.sqrt(max(float(share.max()), 0.0)))
