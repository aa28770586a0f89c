"""The SITL plant emulator's configuration: YAML → frozen dataclasses, strict.

Built with attctl.config.sections's generic `build` / `load_config` / `field_`, so the
same rules hold as for the daemon: unknown keys, wrong types, non-finite or
out-of-range values raise `ConfigError` naming the dotted key. Every field's
default is the embedded default; `configs/sitl.yaml` spells them out.

The `airframe` section is the controller's `attctl.config.sections.AirframeConfig`
(same keys, same defaults), so by default the plant flies exactly the
parameters the controller assumes; `faults.mismatch` scales them on purpose.

The initial state is at rest (zero angles and rates) unless `initial.preset: paper` (the paper's
x(0), section IV: `attctl demo` asks for it) or explicit `initial.attitude` / `initial.rates` say
otherwise. `sim.client` / `sim.client_timeout` choose whom the server serves and `signing.*` its
MAVLink 2 signing (sitl/admission.py).

Units: rad, rad/s, N·m, kg·m², s, Hz; frames body FRD w.r.t. NED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from attctl.config.schema import ConfigError, field_, load_config
from attctl.config.sections import AirframeConfig
from sitl.plant import PAPER_X0

__all__ = ["SitlConfig", "ConfigError", "load_sitl_config", "parse_client", "parse_speed"]

_X0 = tuple(float(v) for v in PAPER_X0)
_LOOPBACK = ("127.0.0.1", "localhost", "::1")


def parse_speed(text: str) -> float:
    """`sim.speed` → factor of the wall clock; `max` → inf (as fast as possible)."""
    s = str(text).strip().lower()
    if s == "max":
        return math.inf
    try:
        v = float(s)
    except ValueError as exc:
        raise ValueError(f"expected a positive number or 'max', got {text!r}") from exc
    if not math.isfinite(v) or not (0.01 <= v <= 1000.0):
        raise ValueError(f"{text!r} out of range (0.01..1000, or 'max')")
    return v


def _check_speed(v: str) -> None:
    parse_speed(v)


def _check_host(v: str) -> None:
    if v not in _LOOPBACK:
        raise ValueError(f"{v!r}: the SITL listens on loopback only (127.0.0.1, localhost or ::1)")


def parse_client(text: str) -> tuple[str, int]:
    """`sim.client` → (host, port): `HOST:PORT` or `[::1]:PORT`, HOST on loopback (localhost → 127.0.0.1)."""
    s = str(text).strip()
    host, sep, port_s = s.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or host not in _LOOPBACK:
        raise ValueError(f"{text!r}: expected HOST:PORT with HOST 127.0.0.1, localhost or [::1]")
    try:
        port = int(port_s)
    except ValueError as exc:
        raise ValueError(f"{text!r}: port {port_s!r} is not a number") from exc
    if not 0 < port < 65536:
        raise ValueError(f"{text!r}: port {port} out of range 1..65535")
    return ("127.0.0.1" if host == "localhost" else host), port


def _check_client(v: str | None) -> None:
    if v is not None:
        parse_client(v)


def _check_truth_file(v: str | None) -> None:
    if v is not None and Path(v).suffix.lower() not in (".csv", ".npz"):
        raise ValueError(f"{v!r}: the truth record must end in .csv or .npz")


@dataclass(frozen=True)
class SimConfig:
    """The UDP endpoint, the stepping mode and pacing."""

    host: str = field_("127.0.0.1", check=_check_host, doc="address to bind (loopback)")
    port: int = field_(4560, lo=0, hi=65535, doc="UDP port to bind (0 = any free port, printed)")
    sysid: int = field_(1, lo=1, hi=255, doc="our MAVLink system id")
    compid: int = field_(51, lo=1, hi=255, doc="our MAVLink component id")
    mode: str = field_("lockstep", choices=("lockstep", "realtime"))
    dt: float = field_(0.001, lo=1e-5, hi=0.05, doc="integration step = lockstep period, s (whole µs)")
    speed: str = field_("1.0", check=_check_speed, doc="sim time / wall time, or 'max'")
    resend_timeout: float = field_(0.5, lo=0.001, hi=60.0, doc="lockstep: resend the state after, wall s")
    spin_us: float = field_(500.0, lo=0.0, hi=20000.0,
                            doc="lockstep: busy-poll for the controller's answer this long before blocking (a "
                                "blocking receive's wake-up costs ~80 us); only while answers come that fast")
    command_timeout: float = field_(0.5, lo=0.001, hi=60.0, doc="realtime: rotors to 0 after, wall s")
    state_rate_hz: float = field_(1000.0, lo=1.0, hi=100000.0, doc="realtime: state stream rate, sim Hz")
    heartbeat_hz: float = field_(1.0, lo=0.0, hi=50.0, doc="HEARTBEAT rate, wall Hz (0 = off)")
    status_period: float = field_(10.0, lo=0.0, hi=3600.0, doc="status line period, wall s (0 = off)")
    duration: float = field_(0.0, lo=0.0, hi=1e7, doc="stop (exit 0) at this sim time, s; 0 = never")
    client: str | None = field_(None, check=_check_client,
                                doc="serve only this sender, HOST:PORT on loopback; null = the first valid sender")
    client_timeout: float = field_(3.0, lo=0.1, hi=3600.0,
                                   doc="a client silent this long (wall s) gives way to the next valid sender")
    protocol: str = field_("udp", choices=("udp", "px4"),
                           doc="udp: our datagram protocol (ATTITUDE + HIL_STATE_QUATERNION); px4: PX4's simulator "
                               "interface, a TCP server on sim.port (HIL_SENSOR + HIL_STATE_QUATERNION, lockstep)")
    state_rates_frame: str = field_("frd", choices=("frd", "flu"),
                                    doc="px4: the frame of HIL_STATE_QUATERNION's body rates (flu: as RotorPy sends "
                                        "them, pitch and yaw rate negated; the HIL_SENSOR gyro stays FRD)")
    accel_frame: str = field_("frd", choices=("frd", "flu"),
                              doc="px4: the frame of HIL_SENSOR's accelerometer (flu: y and z negated, a frame bug "
                                  "a simulator can have; the AHRS tests check that it is caught)")

    def validate(self) -> None:
        us = self.dt * 1e6
        if abs(us - round(us)) > 1e-6:
            raise ValueError(f"sim.dt: {self.dt} s is not a whole number of microseconds")
        if self.protocol == "px4" and self.mode != "lockstep":
            raise ValueError("sim.protocol: px4 is served in lockstep only (sim.mode: lockstep)")

    @property
    def dt_us(self) -> int:
        return int(round(self.dt * 1e6))

    @property
    def speed_factor(self) -> float:
        return parse_speed(self.speed)


@dataclass(frozen=True)
class PlantConfig:
    """Which model and how it is integrated."""

    model: str = field_("paper", choices=("paper", "rigid_body"),
                        doc="paper: eqs. (1)-(3) as printed; rigid_body: quaternion + body rates")
    residual: str = field_("constant", choices=("constant", "rotors"),
                           doc="Ω_r: airframe.residual_rotor_speed, or Ω1−Ω2+Ω3−Ω4 from the rotors")
    signed_drag: bool | None = field_(None, doc="drag k·ω|ω| (true) or k·ω² (false); null = model "
                                                "default (paper: false, rigid_body: true)")
    substeps: int = field_(1, lo=1, hi=100, doc="RK4 steps per sim.dt")
    backend: str = field_("scalar", choices=("scalar", "numpy"),
                          doc="scalar: float steppers (fast); numpy: paper_step / rigid_body_step")


@dataclass(frozen=True)
class RotorConfig:
    time_constant: float = field_(0.0, lo=0.0, hi=10.0, doc="command → speed first-order lag, s (0 = ideal)")


#: The initial [φ, θ, ψ, p, q, r] of each `initial.preset`.
INITIAL_PRESETS: dict[str, tuple[float, ...]] = {"rest": (0.0,) * 6, "paper": _X0}


@dataclass(frozen=True)
class InitialConfig:
    """Initial state: `preset` (rest by default: zero angles and rates; paper: the paper's x(0)),
    its attitude or rates replaced by `attitude` / `rates` when they are given."""

    preset: str = field_("rest", choices=tuple(INITIAL_PRESETS),
                         doc="rest: zero angles and rates | paper: the paper's x(0) (section IV)")
    attitude: tuple[float, float, float] | None = field_(None, lo=-10.0, hi=10.0,
                                                        doc="[φ, θ, ψ] rad; null = the preset's")
    rates: tuple[float, float, float] | None = field_(None, lo=-100.0, hi=100.0,
                                                     doc="[p, q, r] rad/s; null = the preset's")
    rotor_speed: float = field_(0.0, lo=0.0, hi=1e5, doc="initial speed of every rotor, rad/s")

    @property
    def angles0(self) -> tuple[float, float, float]:
        """The initial [φ, θ, ψ], rad."""
        a = INITIAL_PRESETS[self.preset][:3] if self.attitude is None else self.attitude
        return (float(a[0]), float(a[1]), float(a[2]))

    @property
    def rates0(self) -> tuple[float, float, float]:
        """The initial [p, q, r], rad/s."""
        r = INITIAL_PRESETS[self.preset][3:] if self.rates is None else self.rates
        return (float(r[0]), float(r[1]), float(r[2]))


@dataclass(frozen=True)
class NoiseConfig:
    """Sensor errors on the reported state (the truth record stays clean)."""

    angle_std: tuple[float, float, float] = field_((0.0, 0.0, 0.0), lo=0.0, hi=1.0, doc="rad")
    rate_std: tuple[float, float, float] = field_((0.0, 0.0, 0.0), lo=0.0, hi=10.0, doc="rad/s")
    angle_bias: tuple[float, float, float] = field_((0.0, 0.0, 0.0), lo=-1.0, hi=1.0, doc="rad")
    rate_bias: tuple[float, float, float] = field_((0.0, 0.0, 0.0), lo=-10.0, hi=10.0, doc="rad/s")
    accel_std: float = field_(0.0, lo=0.0, hi=50.0, doc="m/s², white noise on each HIL_SENSOR accelerometer axis "
                                                         "(sim.protocol px4)")
    mag_std: float = field_(0.0, lo=0.0, hi=5.0, doc="gauss, white noise on each HIL_SENSOR magnetometer axis "
                                                      "(sim.protocol px4)")


@dataclass(frozen=True)
class LossConfig:
    state: float = field_(0.0, lo=0.0, hi=0.99, doc="probability a state datagram is dropped")
    actuator: float = field_(0.0, lo=0.0, hi=0.99, doc="probability an incoming datagram is dropped")


@dataclass(frozen=True)
class TorqueFaultConfig:
    """External torque disturbance τ_ext (N·m, body axes), held over each step."""

    kind: str = field_("none", choices=("none", "constant", "step", "sine"))
    magnitude: tuple[float, float, float] = field_((0.0, 0.0, 0.0), lo=-10.0, hi=10.0, doc="N·m")
    start: float = field_(0.0, lo=0.0, hi=1e7, doc="step/sine: active from this sim time, s")
    frequency: float = field_(1.0, lo=0.0, hi=1000.0, doc="sine: Hz")
    phase: float = field_(0.0, lo=-10.0, hi=10.0, doc="sine: rad")


@dataclass(frozen=True)
class MismatchConfig:
    """Plant parameters differing from the airframe the controller assumes."""

    inertia_scale: tuple[float, float, float] = field_((1.0, 1.0, 1.0), lo=0.01, hi=100.0)
    drag_scale: tuple[float, float, float] = field_((1.0, 1.0, 1.0), lo=0.0, hi=100.0)


@dataclass(frozen=True)
class RotorFaultConfig:
    """A weakened (0 < efficiency < 1) or failed (0: thrust 0, rotor stopped) rotor."""

    index: int = field_(0, lo=0, hi=8, doc="rotor 1..n in the airframe's output order (paper_plus: eq. (4)'s 1 aft, "
                                          "2 left, 3 front, 4 right; PX4's order for the others); 0 = none")
    efficiency: float = field_(1.0, lo=0.0, hi=1.0, doc="thrust and reaction torque factor")
    start: float = field_(0.0, lo=0.0, hi=1e7, doc="sim time the fault begins, s")


@dataclass(frozen=True)
class FaultsConfig:
    seed: int = field_(0, lo=0, hi=2**63 - 1, doc="seeds noise and loss (reproducible)")
    noise: NoiseConfig = field_(NoiseConfig())
    delay_steps: int = field_(0, lo=0, hi=10000, doc="reported state lags the truth by this many steps")
    loss: LossConfig = field_(LossConfig())
    torque: TorqueFaultConfig = field_(TorqueFaultConfig())
    mismatch: MismatchConfig = field_(MismatchConfig())
    rotor: RotorFaultConfig = field_(RotorFaultConfig())


@dataclass(frozen=True)
class TruthConfig:
    file: str | None = field_(None, check=_check_truth_file, doc="truth record, .csv or .npz; null = off")
    decimation: int = field_(1, lo=1, hi=100000, doc="record every n-th step")
    zenoh: bool = field_(False, doc="publish the truth on Zenoh key sitl/<sysid>/truth")
    zenoh_hz: float = field_(50.0, lo=0.1, hi=2000.0, doc="truth publication rate, Hz of sim time")
    zenoh_connect: list[str] = field_(["tcp/127.0.0.1:7447"], doc="Zenoh endpoints to connect to (peer mode)")


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing of the sim link (the daemon's `signing` keys): with a key, everything we send is
    signed and only validly signed controls and heartbeats are taken."""

    key_file: str | None = field_(None, doc="file holding the 32-byte key (raw, hex or passphrase), readable by "
                                            "its owner only; null = signing off")
    link_id: int = field_(0, lo=0, hi=255, doc="signing link id of what we send")


@dataclass(frozen=True)
class SitlConfig:
    """The SITL's whole configuration (configs/sitl.yaml)."""

    sim: SimConfig = field_(SimConfig())
    airframe: AirframeConfig = field_(AirframeConfig())
    plant: PlantConfig = field_(PlantConfig())
    rotor: RotorConfig = field_(RotorConfig())
    initial: InitialConfig = field_(InitialConfig())
    faults: FaultsConfig = field_(FaultsConfig())
    truth: TruthConfig = field_(TruthConfig())
    signing: SigningConfig = field_(SigningConfig())

    def validate(self) -> None:
        n = self.airframe.geometry().n
        if self.faults.rotor.index > n:
            raise ValueError(f"faults.rotor.index: {self.faults.rotor.index} but the airframe has {n} rotors")


def load_sitl_config(path: str | Path | None = None, sets: tuple[str, ...] | list[str] = ()) -> SitlConfig:
    """Load the SITL configuration from an optional YAML file plus `--set` overrides."""
    return load_config(SitlConfig, path, sets)
