"""The MAVLink parameter table: names ≤ 16 chars, all MAV_PARAM_TYPE_REAL32, validated.

Pure: maps parameter names to the daemon's live settings. A set that fails
validation changes nothing and raises `ParamError` with the reason (the
service then answers PARAM_VALUE with the unchanged value and a STATUSTEXT).
Changes take effect on the next control tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from fractions import Fraction
from typing import Any

from attctl.config.sections import STREAMS, AttctlConfig
from attctl.core.geometry import MAX_ROTORS, Geometry
from attctl.core.laws import LawParams, parse_exponent
from attctl.core.reference import FilterParams
from attctl.core.registry import LAW_IDS, LAW_LABELS, LAW_NAMES
from attctl.params.px4_compat import COMPAT_DOCS, compat_params


class ParamError(ValueError):
    """A refused parameter write (the message says why)."""


STREAM_NAMES = tuple(sp.name for sp in STREAMS)


@dataclass
class LiveSettings:
    """What parameters can change while flying (units in the PARAMS table)."""

    law: str
    k1: float
    k2: float
    exp_num: int
    exp_den: int
    smoothing_width: float
    smooth_eps: float
    observer_bw: float
    ref_bandwidth: float
    ref_rate_limit: float
    ref_accel_limit: float
    max_tilt: float
    setpoint_timeout: float
    state_timeout: float
    airmode: int = 0
    failed_mask: int = 0  # bit i: rotor i+1 (output order) left out of the allocation
    ahrs_gain: float = 0.5  # the attitude estimator's (estimator.*, attctl.control.estimator)
    ahrs_acc_rej: float = 10.0
    ahrs_mag_rej: float = 10.0
    ahrs_rej_timeout: float = 5.0
    streams: dict[str, float] = field(default_factory=dict)
    fixed: dict[str, float] = field(default_factory=dict)  # the read-only CA_* values of the airframe
    version: int = 0  # bumped on every accepted change

    @classmethod
    def from_config(cls, cfg: AttctlConfig) -> LiveSettings:
        e = parse_exponent(cfg.controller.exponent)
        s = cfg.streams
        return cls(
            law=cfg.controller.law, k1=cfg.controller.k1, k2=cfg.controller.k2,
            exp_num=e.numerator, exp_den=e.denominator, smoothing_width=cfg.controller.smoothing_width,
            smooth_eps=cfg.controller.smooth_eps, observer_bw=cfg.controller.observer_bandwidth,
            ref_bandwidth=cfg.reference.bandwidth, ref_rate_limit=cfg.reference.rate_limit,
            ref_accel_limit=cfg.reference.accel_limit, max_tilt=cfg.reference.max_tilt,
            setpoint_timeout=cfg.safety.setpoint_timeout, state_timeout=cfg.safety.state_timeout,
            airmode=cfg.controller.airmode, failed_mask=sum(1 << (i - 1) for i in set(cfg.controller.failed_rotors)),
            streams={n: float(getattr(s, n)) for n in STREAM_NAMES}, fixed=fixed_params(cfg.airframe.geometry()),
            ahrs_gain=cfg.estimator.gain, ahrs_acc_rej=cfg.estimator.acceleration_rejection,
            ahrs_mag_rej=cfg.estimator.magnetic_rejection, ahrs_rej_timeout=cfg.estimator.rejection_timeout,
        )

    @property
    def failed_rotors(self) -> tuple[int, ...]:
        """The rotors (0-based, output order) the allocation leaves out (ATC_ROT_FAIL)."""
        return tuple(i for i in range(MAX_ROTORS) if self.failed_mask >> i & 1)

    def law_params(self) -> LawParams:
        return LawParams(self.k1, self.k2, Fraction(self.exp_num, self.exp_den), self.smoothing_width,
                         self.smooth_eps, self.observer_bw)

    def filter_params(self) -> FilterParams:
        return FilterParams(self.ref_bandwidth, self.ref_rate_limit, self.ref_accel_limit)


@dataclass(frozen=True)
class ParamSpec:
    """One parameter. `lo`/`hi` bound a write; `doc` is the long description. The metadata fields feed the
    MAVLink component metadata (attctl.gcs.metadata → parameter.json): `units` (SI, ASCII: "rad", "rad/s",
    "1/s", "s", "Hz", "m", "N"), `short` (a GCS's label; derived from `doc` when empty), `increment` (a UI
    step; 1 for integers when None), `reboot_required`, `values` ((value, label) of an enumeration),
    `bitmask` (label of bit 0, 1, ...)."""

    name: str
    attr: str
    lo: float
    hi: float
    integer: bool = False
    doc: str = ""
    readonly: bool = False
    units: str = ""
    short: str = ""
    increment: float | None = None
    reboot_required: bool = False
    values: tuple[tuple[float, str], ...] = ()
    bitmask: tuple[str, ...] = ()


#: PX4's rotor-geometry parameters (CA_ROTOR_COUNT, CA_ROTORn_PX/PY/PZ/AX/AY/AZ/CT/KM, n = 0..7; unused rotors 0),
#: read-only here: the airframe comes from the configuration (airframe.preset / airframe.rotors), fixed at start.
_ROTOR_FIELDS = (("PX", "position x, m (body FRD)"), ("PY", "position y, m"), ("PZ", "position z, m"),
                 ("AX", "thrust axis x (body FRD)"), ("AY", "thrust axis y"), ("AZ", "thrust axis z"),
                 ("CT", "thrust at full command, N"), ("KM", "moment ratio, m (> 0: counter-clockwise)"))
_ROTOR_UNITS = {"PX": "m", "PY": "m", "PZ": "m", "AX": "", "AY": "", "AZ": "", "CT": "N", "KM": "m"}


def airframe_params(geometry: Geometry) -> dict[str, float]:
    """The CA_* parameter values of `geometry` (PX4's names; rotors beyond its count are 0)."""
    out = {"CA_ROTOR_COUNT": float(geometry.n)}
    for i in range(MAX_ROTORS):
        r = geometry.rotors[i] if i < geometry.n else None
        values = (0.0,) * 8 if r is None else (*r.position, *r.axis, r.ct, r.km)
        for (suffix, _), v in zip(_ROTOR_FIELDS, values, strict=True):
            out[f"CA_ROTOR{i}_{suffix}"] = float(v)
    return out


def fixed_params(geometry: Geometry) -> dict[str, float]:
    """The read-only parameters' values: the airframe's CA_* and the PX4-compatibility ones (px4_compat)."""
    return {**airframe_params(geometry), **compat_params(geometry)}


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("ATC_LAW", "law", 0, max(LAW_IDS.values()), True,
              "control law: 0 = CBSC, 1 = SFTBSC, 2 = NFTBSC (the paper's), 3 = SNFTBSC (attctl's own)",
              short="Control law", values=tuple((float(v), LAW_LABELS[k]) for k, v in LAW_IDS.items())),
    ParamSpec("ATC_K1", "k1", 1e-3, 1000.0, False, "gain k1 of the virtual control α (eq. 11), 1/s",
              units="1/s", short="Gain k1 (virtual control)", increment=0.1),
    ParamSpec("ATC_K2", "k2", 1e-3, 1000.0, False, "gain k2 of the torque law (eq. 14), 1/s",
              units="1/s", short="Gain k2 (torque law)", increment=0.1),
    ParamSpec("ATC_EXP_NUM", "exp_num", 1, 99, True, "exponent 2s-1 = NUM/DEN: numerator (odd)",
              short="Exponent numerator (odd)", increment=2),
    ParamSpec("ATC_EXP_DEN", "exp_den", 1, 99, True, "exponent 2s-1 = NUM/DEN: denominator (odd)",
              short="Exponent denominator (odd)", increment=2),
    ParamSpec("ATC_SMOOTH_L", "smoothing_width", 1e-3, 10.0, False, "smoothing width l of eq. (11), rad",
              units="rad", short="Smoothing width l"),
    ParamSpec("ATC_SMOOTH_EPS", "smooth_eps", 1e-3, 10.0, False,
              "SNFTBSC: width ε of the regularised powers, rad (z1) and rad/s (z2)", units="rad",
              short="SNFTBSC regularisation width"),
    ParamSpec("ATC_ESO_BW", "observer_bw", 0.0, 200.0, False,
              "SNFTBSC: disturbance-observer bandwidth, rad/s, 0 = off", units="rad/s",
              short="SNFTBSC observer bandwidth"),
    ParamSpec("ATC_REF_BW", "ref_bandwidth", 0.1, 100.0, False, "setpoint filter bandwidth, rad/s",
              units="rad/s", short="Setpoint filter bandwidth"),
    ParamSpec("ATC_REF_RATE", "ref_rate_limit", 0.01, 50.0, False, "setpoint filter rate limit, rad/s",
              units="rad/s", short="Setpoint filter rate limit"),
    ParamSpec("ATC_REF_ACC", "ref_accel_limit", 0.1, 1000.0, False, "setpoint filter accel limit, rad/s²",
              units="rad/s^2", short="Setpoint filter accel limit"),
    ParamSpec("ATC_MAX_TILT", "max_tilt", 0.01, math.pi, False, "roll/pitch setpoint limit, rad",
              units="rad", short="Max tilt"),
    ParamSpec("ATC_SP_TIMEOUT", "setpoint_timeout", 0.01, 60.0, False, "setpoint loss → HOLD after, s",
              units="s", short="Setpoint loss timeout"),
    ParamSpec("ATC_ST_TIMEOUT", "state_timeout", 0.005, 10.0, False, "state loss → failsafe after, s (real-time mode)",
              units="s", short="State loss timeout"),
    *(ParamSpec(sp.param, f"streams.{sp.name}", sp.min_hz, sp.max_hz, False, f"{sp.message} rate, Hz",
                units="Hz", short=f"{sp.message} stream rate")
      for sp in STREAMS),
    ParamSpec("MC_AIRMODE", "airmode", 0, 2, True, "thrust during desaturation (PX4's MC_AIRMODE): 0 = only "
              "reduced, 1 = raised for roll/pitch, 2 = raised for roll/pitch/yaw", short="Airmode",
              values=((0.0, "Disabled"), (1.0, "Roll/pitch"), (2.0, "Roll/pitch/yaw"))),
    ParamSpec("ATC_ROT_FAIL", "failed_mask", 0, 2**MAX_ROTORS - 1, True,
              "bitmask of failed rotors (bit 0 = rotor 1, output order) the allocation leaves out",
              short="Failed rotors", bitmask=tuple(f"Rotor {i + 1}" for i in range(MAX_ROTORS))),
    ParamSpec("CA_ROTOR_COUNT", "fixed.CA_ROTOR_COUNT", 0, MAX_ROTORS, True, "number of rotors (read-only)",
              readonly=True, short="Rotor count"),
    *(ParamSpec(f"CA_ROTOR{i}_{suffix}", f"fixed.CA_ROTOR{i}_{suffix}", -1e5, 1e5, False, f"rotor {i}: {doc} "
                "(read-only)", readonly=True, units=_ROTOR_UNITS[suffix], short=f"Rotor {i} {doc.split(',')[0]}")
      for i in range(MAX_ROTORS) for suffix, doc in _ROTOR_FIELDS),
    ParamSpec("ATC_AHRS_GAIN", "ahrs_gain", 0.0, 10.0, False, "estimator.kind ahrs: the AHRS gain (Fusion's; "
              "0 = gyro only)", units="", short="AHRS gain", increment=0.1),
    ParamSpec("ATC_AHRS_ACC_REJ", "ahrs_acc_rej", 0.0, 90.0, False, "AHRS: accelerometer ignored beyond this "
              "error, deg (0 = never)", units="deg", short="AHRS accel rejection"),
    ParamSpec("ATC_AHRS_MAG_REJ", "ahrs_mag_rej", 0.0, 90.0, False, "AHRS: magnetometer ignored beyond this "
              "error, deg (0 = never)", units="deg", short="AHRS mag rejection"),
    ParamSpec("ATC_AHRS_REJ_TO", "ahrs_rej_timeout", 0.0, 60.0, False, "AHRS: a rejected sensor is trusted "
              "again after this long, s (Fusion's rejection_timeout)", units="s", short="AHRS rejection timeout"),
)
#: The PX4-compatibility parameters ground stations read (attctl.params.px4_compat), read-only, after ours.
PARAMS += tuple(ParamSpec(name, f"fixed.{name}", 0.0, 1e7, True, doc, readonly=True)
                for name, doc in COMPAT_DOCS.items())
PARAM_INDEX = {p.name: i for i, p in enumerate(PARAMS)}
ID_TO_LAW = {v: k for k, v in LAW_IDS.items()}


def get_param(live: LiveSettings, name: str) -> float:
    """Current value of parameter `name` as a float."""
    spec = PARAMS[PARAM_INDEX[name]]
    if spec.attr == "law":
        return float(LAW_IDS[live.law])
    if spec.attr.startswith("streams."):
        return float(live.streams[spec.attr.split(".", 1)[1]])
    if spec.readonly:
        return float(live.fixed.get(spec.name, 0.0))
    return float(getattr(live, spec.attr))


def _checked_value(spec: ParamSpec, value: float) -> float | int:
    """`value` for `spec` (an int for integer parameters), or ParamError naming the parameter."""
    name = spec.name
    if spec.readonly and name in COMPAT_DOCS:
        raise ParamError(f"{name} is read-only: it tells ground stations what attctl is in PX4's terms")
    if spec.readonly:
        raise ParamError(f"{name} is read-only: the airframe comes from the configuration (airframe.preset, "
                         "airframe.rotors); change it there and restart")
    if not math.isfinite(value):
        raise ParamError(f"{name}: value must be finite, got {value}")
    if not (spec.lo <= value <= spec.hi):
        raise ParamError(f"{name}: {value:g} out of range [{spec.lo:g}, {spec.hi:g}]")
    if spec.integer:
        if abs(value - round(value)) > 1e-6:
            raise ParamError(f"{name}: must be an integer, got {value:g}")
        return int(round(value))
    return value


def _check_together(spec: ParamSpec, live: LiveSettings, new: LiveSettings) -> None:
    """ParamError when the new value does not fit with the others (exponent, the airframe's rotors)."""
    name = spec.name
    if spec.attr in ("exp_num", "exp_den"):
        try:
            parse_exponent(Fraction(new.exp_num, new.exp_den))
        except ValueError as exc:
            raise ParamError(f"{name}: exponent {new.exp_num}/{new.exp_den}: {exc}") from exc
        if Fraction(new.exp_num, new.exp_den) != Fraction(new.exp_num, new.exp_den).limit_denominator(99) or \
                math.gcd(new.exp_num, new.exp_den) != 1:
            raise ParamError(f"{name}: exponent {new.exp_num}/{new.exp_den} must be in lowest terms")
    if spec.attr == "failed_mask":
        n = int(live.fixed.get("CA_ROTOR_COUNT", MAX_ROTORS))
        if new.failed_mask >> n:
            raise ParamError(f"{name}: {new.failed_mask} names a rotor beyond rotor {n}, the airframe's last")
        if n and new.failed_mask == (1 << n) - 1:
            raise ParamError(f"{name}: {new.failed_mask} leaves no rotor")


def set_param(live: LiveSettings, name: str, value: float) -> LiveSettings:
    """A copy of `live` with `name` = `value`, or ParamError saying why not."""
    if name not in PARAM_INDEX:
        raise ParamError(f"unknown parameter {name!r}")
    spec = PARAMS[PARAM_INDEX[name]]
    value = _checked_value(spec, value)
    if spec.attr == "law":
        new = replace(live, law=ID_TO_LAW[int(value)])
    elif spec.attr.startswith("streams."):
        streams = dict(live.streams)
        streams[spec.attr.split(".", 1)[1]] = float(value)
        new = replace(live, streams=streams)
    else:
        changes: dict[str, Any] = {spec.attr: value}  # an int or a float, as the field's spec says
        new = replace(live, **changes)
    _check_together(spec, live, new)
    new.version = live.version + 1
    return new


def all_params(live: LiveSettings) -> list[tuple[str, float]]:
    """[(name, value)] in index order."""
    return [(p.name, get_param(live, p.name)) for p in PARAMS]


assert set(LAW_NAMES) == set(LAW_IDS)
