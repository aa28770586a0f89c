"""Configuration: YAML → frozen dataclasses with strict validation.

Every field's default is the embedded default (what runs when no file is
given); `configs/default.yaml` spells the same values out (a test keeps them
equal). The YAML files of configs/ ship as package data (attctl/configs is a
symlink to configs/): `packaged_config(name)` finds them through
importlib.resources in a source checkout, a wheel and the Docker image alike.
Loading is strict: unknown keys, wrong types, non-finite numbers, out-of-range
values and bad exponents raise `ConfigError` naming the dotted key.
`--set dotted.key=value` overrides are parsed as YAML scalars.

The generic machinery (`build`, `load_config`, `field_`) is reused by
`sitl/config.py` for the plant's own configuration.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import types
import typing
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import yaml

from attctl.core.laws import LawParams, parse_exponent
from attctl.core.model import Airframe
from attctl.core.reference import FilterParams
from attctl.core.registry import LAW_NAMES
from attctl.core.tick_kernel import KERNELS
from attctl.loop import TIMING_MODES

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration problem; the message names the offending key."""


def field_(
    default: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    choices: Iterable[Any] | None = None,
    check: Callable[[Any], Any] | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with validation metadata.

    lo/hi bound numbers (inclusive; lo_open makes the lower bound exclusive),
    choices restricts values, check(value) may raise ValueError.
    """
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": tuple(choices) if choices else None,
            "check": check, "doc": doc}
    if isinstance(default, list | dict):
        return field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    if dataclasses.is_dataclass(default):
        return field(default_factory=lambda d=default: d, metadata=meta)
    return field(default=default, metadata=meta)


def _check_exponent(v: str) -> None:
    parse_exponent(v)


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _as_bool(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    return value


def _as_int(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    return value


def _as_float(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{key}: expected a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise ConfigError(f"{key}: must be finite, got {value!r}")
    return float(value)


def _as_str(value: Any, key: str) -> str:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return str(value)
    if not isinstance(value, str):
        raise ConfigError(f"{key}: expected a string, got {value!r}")
    return value


_SCALARS: dict[Any, Callable[[Any, str], Any]] = {bool: _as_bool, int: _as_int, float: _as_float, str: _as_str}


def _coerce_sequence(value: Any, origin: Any, args: tuple, key: str) -> Any:
    if origin is list:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        return [_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value)]
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{key}: expected a list of {len(args)} values, got {value!r}")
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
    return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Convert a YAML value to type `tp` or raise ConfigError naming `key`."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], key)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping, got {type(value).__name__}")
        return build(tp, value, key)
    if tp in _SCALARS:
        return _SCALARS[tp](value, key)
    if origin in (tuple, list):
        return _coerce_sequence(value, origin, args, key)
    raise ConfigError(f"{key}: unsupported type {_type_name(tp)}")


def _validate(value: Any, meta: typing.Mapping[str, Any], key: str) -> None:
    vals = value if isinstance(value, tuple | list) else (value,)
    for v in vals:
        if v is None:
            continue
        if meta.get("choices") and v not in meta["choices"]:
            opts = ", ".join(map(str, meta["choices"]))
            raise ConfigError(f"{key}: {v!r} is not one of {opts}")
        if isinstance(v, int | float) and not isinstance(v, bool):
            lo, hi = meta.get("lo"), meta.get("hi")
            if lo is not None and (v < lo or (meta.get("lo_open") and v == lo)):
                rel = ">" if meta.get("lo_open") else ">="
                raise ConfigError(f"{key}: {v!r} out of range (must be {rel} {lo})")
            if hi is not None and v > hi:
                raise ConfigError(f"{key}: {v!r} out of range (must be <= {hi})")
    check = meta.get("check")
    if check is not None and value is not None:
        try:
            check(value)
        except ValueError as exc:
            raise ConfigError(f"{key}: {exc}") from exc


def build(cls: type[T], data: dict[str, Any] | None, prefix: str = "") -> T:
    """Build dataclass `cls` from a mapping, strictly. Missing keys take defaults."""
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or 'config'}: expected a mapping")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            full = f"{prefix}.{k}" if prefix else str(k)
            raise ConfigError(f"{full}: unknown key (known: {', '.join(sorted(names))})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}" if prefix else f.name
        if f.name in data:
            val = _coerce(data[f.name], hints[f.name], key)
        elif dataclasses.is_dataclass(hints[f.name]):
            val = build(hints[f.name], {}, key)
        else:
            continue
        _validate(val, f.metadata, key)
        kwargs[f.name] = val
    obj = cls(**kwargs)
    post = getattr(obj, "validate", None)
    if callable(post):
        try:
            post()
        except ValueError as exc:
            raise ConfigError(f"{prefix or 'config'}: {exc}") from exc
    return obj


def to_dict(obj: Any) -> Any:
    """A dataclass tree as plain YAML/JSON-able values."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    return obj


def parse_set(items: Iterable[str]) -> dict[str, Any]:
    """`--set a.b=v` strings → nested dict; values parsed as YAML scalars."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key or any(not part for part in key.split(".")):
            raise ConfigError(f"--set {item!r}: bad key")
        try:
            value = yaml_load(raw) if raw.strip() else ""
        except yaml.YAMLError as exc:
            raise ConfigError(f"{key}: cannot parse value {raw!r}: {exc}") from exc
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{key}: conflicts with another --set")
            node = nxt
        node[parts[-1]] = value
    return out


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict merge, `over` winning."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


class _Loader(yaml.SafeLoader):
    """YAML 1.1 safe loader that also reads `1e-3` / `3e0` as floats (YAML 1.2 does; PyYAML
    alone would return the string '1e-3')."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"""),
    list("-+0123456789"),
)


def yaml_load(text: str) -> Any:
    """Parse YAML with the project's loader (safe, with exponent floats)."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 — a SafeLoader subclass


def packaged_configs() -> Traversable:
    """The directory of the configuration files shipped with attctl (package data `attctl/configs/`, the
    repository's configs/): a `pathlib.Path` for an installed or checked-out package."""
    return files("attctl") / "configs"


def packaged_config(name: str) -> Traversable:
    """One shipped configuration file, e.g. `packaged_config("montecarlo.yaml")` (see `packaged_configs`);
    `load_config` and `read_yaml` take it as they take a path."""
    return packaged_configs() / name


def read_yaml(path: str | Path | Traversable) -> dict[str, Any]:
    """Read a YAML mapping, raising ConfigError for unreadable or malformed files."""
    p = Path(path) if isinstance(path, str | os.PathLike) else path
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"config file {p}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    try:
        data = yaml_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {p}: not valid YAML: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {p}: top level must be a mapping")
    return data


def load_config(cls: type[T], path: str | Path | Traversable | None = None, sets: Iterable[str] = ()) -> T:
    """Load `cls` from an optional YAML file plus `--set` overrides."""
    data = read_yaml(path) if path else {}
    data = merge(data, parse_set(sets))
    return build(cls, data)


# ---------------------------------------------------------------------------
# The controller's configuration
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class AirframeConfig:
    """Airframe. Inertia, k4..k6, Jr, Ω_r: section IV / NOTES.md. Mass, arm, c, b:
    the EPFL OS4 quadrotor (Bouabdallah, "Design and control of quadrotors with
    application to autonomous flying", EPFL thesis 3727, 2007: m ≈ 0.52 kg,
    l ≈ 0.232 m, thrust factor 3.13e-5 N·s², drag factor 7.5e-7 N·m·s², so
    b = 7.5e-7 / 3.13e-5 m). Ω_max = 400 rad/s is our choice (≈ 2× hover speed, thrust/weight ≈ 3.9)."""

    inertia: tuple[float, float, float] = field_((3.83e-3, 3.67e-3, 7.32e-3), lo=1e-6, hi=10.0,
                                                 lo_open=True, doc="Jxx, Jyy, Jzz kg·m²")
    drag: tuple[float, float, float] = field_((5.567e-4, 5.567e-4, 6.354e-4), lo=0.0, hi=1.0,
                                              doc="k4, k5, k6 N·m·s²")
    rotor_inertia: float = field_(6.0e-5, lo=0.0, hi=1.0, doc="Jr kg·m²")
    residual_rotor_speed: float = field_(10.0, lo=-1e4, hi=1e4, doc="Ω_r rad/s (constant)")
    mass: float = field_(0.52, lo=0.01, hi=100.0, doc="kg")
    arm_length: float = field_(0.232, lo=0.01, hi=5.0, doc="m, eq. (4) l")
    thrust_coeff: float = field_(3.13e-5, lo=1e-9, hi=1.0, doc="c of eq. (4), N·s²")
    yaw_ratio: float = field_(7.5e-7 / 3.13e-5, lo=1e-6, hi=1.0, doc="b of eq. (4), m")
    rotor_speed_min: float = field_(0.0, lo=0.0, hi=1e5, doc="rad/s")
    rotor_speed_max: float = field_(400.0, lo=1.0, hi=1e5, doc="rad/s")

    def validate(self) -> None:
        if self.rotor_speed_min >= self.rotor_speed_max:
            raise ValueError("rotor_speed_min must be below rotor_speed_max")

    def model(self) -> Airframe:
        """The pure-core Airframe."""
        return Airframe(**dataclasses.asdict(self))


@dataclass(frozen=True)
class ControllerConfig:
    law: str = field_("nftbsc", choices=LAW_NAMES, doc="cbsc | sftbsc | nftbsc (the paper's) | snftbsc (attctl's own)")
    k1: float = field_(2.0, lo=0.0, hi=1000.0, lo_open=True, doc="gain k1, 1/s")
    k2: float = field_(2.0, lo=0.0, hi=1000.0, lo_open=True, doc="gain k2, 1/s")
    exponent: str = field_("1/7", check=_check_exponent, doc="a = 2s-1, ratio of odd integers in (0,1)")
    smoothing_width: float = field_(0.1, lo=0.0, hi=10.0, lo_open=True, doc="l of eq. (11), rad")
    smooth_eps: float = field_(0.1, lo=1e-3, hi=10.0, doc="SNFTBSC: ε of the regularised powers, rad / rad/s")
    observer_bandwidth: float = field_(12.0, lo=0.0, hi=200.0,
                                       doc="SNFTBSC: ω_o of the disturbance observer, rad/s (0 = off)")
    signed_drag: bool | None = field_(None, doc="drag model in f_ξ: k·ω|ω| (true) or k·ω² as printed (false); "
                                                "null: printed with paper kinematics, signed with euler")
    kinematics: str = field_("paper", choices=("paper", "euler"),
                             doc="paper: body rates taken as Euler rates (p = φ̇, as the paper does) | "
                                 "euler: η̇ = W(η) ω and the torque mapped through the rigid-body kinematics")
    rate_hz: float = field_(1000.0, lo=250.0, hi=2000.0, doc="control rate, Hz")
    lockstep: bool = field_(True, doc="tick on the SITL's state messages (sim time)")
    realtime_priority: int = field_(0, lo=0, hi=99, doc="SCHED_FIFO priority, 0 = off")
    timing: str = field_("hybrid", choices=TIMING_MODES,
                         doc="real time: sleep (block until the deadline) | hybrid (block, then busy-wait the last "
                             "spin_us) | spin (busy-wait the whole period: a dedicated core, with cpu_affinity)")
    spin_us: float = field_(300.0, lo=0.0, hi=2000.0,
                            doc="real time, hybrid: busy-wait this long before each deadline instead of sleeping "
                                "(lower lateness for more CPU)")
    lockstep_spin_us: float = field_(500.0, lo=0.0, hi=20000.0,
                                     doc="lockstep: busy-poll the sim link this long for the vehicle's answer before "
                                         "blocking (its wake-up costs ~80 us); only while answers come that fast")
    cpu_affinity: list[int] = field_([], doc="CPUs to pin the loop to; empty = any")
    kernel: str = field_("python", choices=KERNELS,
                         doc="the tick's arithmetic: python (the reference) | numba (compiled, the same bits, ~4x "
                             "less time per tick; pip install 'attctl[fast]'; the paper laws with paper kinematics, "
                             "other laws stay python)")

    def law_params(self) -> LawParams:
        return LawParams(self.k1, self.k2, parse_exponent(self.exponent), self.smoothing_width, self.smooth_eps,
                         self.observer_bandwidth)


@dataclass(frozen=True)
class ReferenceConfig:
    bandwidth: float = field_(8.0, lo=0.1, hi=100.0, doc="setpoint filter ω_n, rad/s")
    rate_limit: float = field_(6.0, lo=0.01, hi=50.0, doc="|ξ̇_d| limit, rad/s")
    accel_limit: float = field_(60.0, lo=0.1, hi=1000.0, doc="|ξ̈_d| limit, rad/s²")
    max_tilt: float = field_(1.0, lo=0.0, hi=math.pi, lo_open=True, doc="|roll|,|pitch| setpoint limit, rad")

    def filter_params(self) -> FilterParams:
        return FilterParams(self.bandwidth, self.rate_limit, self.accel_limit)


@dataclass(frozen=True)
class SafetyConfig:
    auto_arm: bool = field_(False, doc="arm at start-up (demos)")
    setpoint_timeout: float = field_(0.5, lo=0.01, hi=60.0, doc="OFFBOARD setpoint loss → HOLD, s")
    state_timeout: float = field_(0.2, lo=0.005, hi=10.0, doc="vehicle state loss → failsafe, s (real time)")
    lockstep_state_timeout: float = field_(1.0, lo=0.05, hi=60.0,
                                           doc="lockstep: no state for this long (wall s) → failsafe; the "
                                               "simulated vehicle is frozen meanwhile, so this only detects a "
                                               "dead or stalled simulator")
    quat_tolerance: float = field_(0.05, lo=1e-6, hi=0.5, doc="| |q| - 1 | accepted")
    max_rate: float = field_(50.0, lo=1.0, hi=1000.0, doc="|body rate| accepted from the vehicle, rad/s")
    idle_rotor_speed: float = field_(0.0, lo=0.0, hi=1e5, doc="rotor speed in state-loss failsafe, rad/s")
    offboard_auto_resume: bool = field_(False, doc="after an OFFBOARD setpoint loss, resume OFFBOARD by itself "
                                                   "when setpoints return (false: as PX4, the mode becomes "
                                                   "HOLD and OFFBOARD must be requested again)")


@dataclass(frozen=True)
class LinksConfig:
    sysid: int = field_(1, lo=1, hi=255, doc="MAVLink system id")
    compid: int = field_(1, lo=1, hi=255, doc="MAVLink component id")
    sim: str = field_("udpout:127.0.0.1:4560", doc="sim link (pymavlink connection string)")
    gcs: str = field_("udpout:127.0.0.1:14550", doc="ground-station link")
    gcs_local_port: int = field_(18570, lo=0, hi=65535, doc="our UDP port for the GCS link, 0 = any")
    offboard: str = field_("udpout:127.0.0.1:14540", doc="offboard-app link")
    offboard_local_port: int = field_(14580, lo=0, hi=65535, doc="our UDP port for the offboard link")


class StreamSpec(typing.NamedTuple):
    """One GCS telemetry stream: config key, MAVLink message, default and highest rate (Hz), the
    parameter that sets its rate, its lowest rate (0 = may be switched off). The one list of streams:
    `StreamsConfig`, the ATC_SR_* parameters (attctl.params) and the stream builders (attctl.gcs.streams)
    all derive from it."""

    name: str
    message: str
    default_hz: float
    max_hz: float
    param: str
    min_hz: float = 0.0


STREAMS: tuple[StreamSpec, ...] = (
    # HEARTBEAT is the link's liveness: never off (ground stations call a vehicle lost after a few
    # seconds without one), at most 10 Hz; MAV_CMD_SET_MESSAGE_INTERVAL cannot change it (as PX4).
    StreamSpec("heartbeat", "HEARTBEAT", 1.0, 10.0, "ATC_SR_HBEAT", 1.0),
    StreamSpec("sys_status", "SYS_STATUS", 1.0, 50.0, "ATC_SR_SYS"),
    StreamSpec("attitude", "ATTITUDE", 50.0, 1000.0, "ATC_SR_ATT"),
    StreamSpec("attitude_target", "ATTITUDE_TARGET", 50.0, 1000.0, "ATC_SR_ATT_TGT"),
    StreamSpec("servo_output_raw", "SERVO_OUTPUT_RAW", 10.0, 1000.0, "ATC_SR_SERVO"),
    StreamSpec("actuator_output_status", "ACTUATOR_OUTPUT_STATUS", 10.0, 1000.0, "ATC_SR_ACT"),
    StreamSpec("debug_vect", "DEBUG_VECT", 50.0, 1000.0, "ATC_SR_DEBUG"),
    StreamSpec("lyapunov", "NAMED_VALUE_FLOAT", 5.0, 50.0, "ATC_SR_LYAP"),
    StreamSpec("attitude_quaternion", "ATTITUDE_QUATERNION", 50.0, 1000.0, "ATC_SR_ATT_Q"),
)

#: GCS stream rates in Hz (0 = off), one field per STREAMS entry; MAV_CMD_SET_MESSAGE_INTERVAL and the
#: ATC_SR_* parameters change them live.
StreamsConfig = dataclasses.make_dataclass(
    "StreamsConfig", [(sp.name, float, field_(sp.default_hz, lo=sp.min_hz, hi=sp.max_hz,
                                              doc=f"{sp.message} rate, Hz"))
                      for sp in STREAMS], frozen=True, namespace={"__doc__": "GCS stream rates in Hz (0 = off)."})


@dataclass(frozen=True)
class MavlinkConfig:
    autopilot: str = field_("px4", choices=("px4", "generic"),
                            doc="HEARTBEAT autopilot: px4 (MAV_AUTOPILOT_PX4: QGroundControl, mavros and MAVProxy "
                                "name and switch the PX4-numbered modes) | generic (MAV_AUTOPILOT_GENERIC)")


@dataclass(frozen=True)
class SigningConfig:
    key_file: str | None = field_(None, doc="file holding the 32-byte key (raw, hex or passphrase)")
    link_id: int = field_(1, lo=0, hi=255, doc="signing link id of the GCS link; the offboard link uses the next one")


@dataclass(frozen=True)
class TelemetryConfig:
    enabled: bool = field_(True)
    mode: str = field_("peer", choices=("peer", "client"))
    listen: list[str] = field_(["tcp/127.0.0.1:7447"], doc="endpoints to listen on (peer)")
    connect: list[str] = field_([], doc="endpoints to connect to")
    multicast_scouting: bool = field_(False)
    gossip: bool = field_(True)
    key_prefix: str = field_("attctl/{sysid}", doc="key prefix; {sysid} is substituted")
    state_hz: float = field_(100.0, lo=0.0, hi=2000.0, doc="state publication rate, 0 = every tick")


@dataclass(frozen=True)
class RecordConfig:
    tlog: str | None = field_(None, doc="record all MAVLink traffic to this .tlog")
    state_file: str | None = field_(None, doc="per-tick state record (.csv)")


@dataclass(frozen=True)
class ParamsConfig:
    """Parameter storage: PARAM_SET values persist in a per-vehicle file (attctl.param_store)."""

    store: bool = field_(True, doc="keep parameters changed over MAVLink across restarts")
    file: str | None = field_(None, doc="the parameter file; null: $XDG_STATE_HOME/attctl/params-<sysid>.yaml "
                                        "(~/.local/state/attctl/...)")


@dataclass(frozen=True)
class AttctlConfig:
    """The daemon's whole configuration (configs/default.yaml)."""

    airframe: AirframeConfig = field_(AirframeConfig())
    controller: ControllerConfig = field_(ControllerConfig())
    reference: ReferenceConfig = field_(ReferenceConfig())
    mode: str = field_("HOLD", choices=("HOLD", "TRAJECTORY", "OFFBOARD"), doc="mode at start")
    safety: SafetyConfig = field_(SafetyConfig())
    links: LinksConfig = field_(LinksConfig())
    streams: StreamsConfig = field_(StreamsConfig())
    mavlink: MavlinkConfig = field_(MavlinkConfig())
    signing: SigningConfig = field_(SigningConfig())
    telemetry: TelemetryConfig = field_(TelemetryConfig())
    record: RecordConfig = field_(RecordConfig())
    params: ParamsConfig = field_(ParamsConfig())
