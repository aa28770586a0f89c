"""The daemon's configuration: its sections as frozen dataclasses, with their embedded defaults.

Every field's default is the embedded default (what runs when no file is
given); `configs/default.yaml` spells the same values out (a test keeps them
equal). Loading is strict (attctl.config.schema: unknown keys, wrong types, non-finite
numbers, out-of-range values and bad exponents raise `ConfigError` naming the
dotted key; `--set dotted.key=value` overrides are parsed as YAML scalars).
The machinery lives in attctl.config.schema; `sitl/config.py` reuses it for the plant.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass

from attctl.config.estimator import EstimatorConfig
from attctl.config.files import check_private, check_trusted
from attctl.config.schema import (
    field_,
)
from attctl.core.compiled.tick_kernel import KERNELS
from attctl.core.geometry import (
    HUMMINGBIRD,
    MAX_ROTORS,
    ROTORPY_ORDER,
    Geometry,
    Rotor,
    hummingbird_geometry,
    preset,
)
from attctl.core.geometry import PRESETS as GEOMETRY_PRESETS
from attctl.core.laws import LawParams, parse_exponent
from attctl.core.model import Airframe
from attctl.core.registry import LAW_NAMES

#: Real-time waiting policies (controller.timing, attctl.daemon.loop.Waiter): sleep — block until the deadline;
#: hybrid — block, then busy-wait the last controller.spin_us before it; spin — busy-wait the whole period (a
#: dedicated core).
TIMING_MODES = ("sleep", "hybrid", "spin")


def _check_exponent(v: str) -> None:
    parse_exponent(v)


# ---------------------------------------------------------------------------
# The controller's configuration
# ---------------------------------------------------------------------------


#: The `hummingbird` preset's airframe keys: RotorPy's AscTec Hummingbird (attctl.core.geometry.HUMMINGBIRD, from
#: rotorpy/vehicles/hummingbird_params.py): its mass, inertia, thrust and yaw-moment coefficients (c = k_eta,
#: b = k_m/k_eta) and rotor speed range; RotorPy models no rotational drag and no rotor inertia (k4..k6 = Jr = 0).
#: Its motor time constant (tau_m = 0.005 s) is the SITL's `rotor.time_constant`, not an airframe key.
HUMMINGBIRD_AIRFRAME = {
    "inertia": [HUMMINGBIRD.Ixx, HUMMINGBIRD.Iyy, HUMMINGBIRD.Izz], "drag": [0.0, 0.0, 0.0], "rotor_inertia": 0.0,
    "residual_rotor_speed": 0.0, "mass": HUMMINGBIRD.mass, "arm_length": HUMMINGBIRD.arm_length,
    "thrust_coeff": HUMMINGBIRD.k_eta, "yaw_ratio": HUMMINGBIRD.k_m / HUMMINGBIRD.k_eta,
    "rotor_speed_min": HUMMINGBIRD.rotor_speed_min, "rotor_speed_max": HUMMINGBIRD.rotor_speed_max,
}

#: `airframe.preset` values: the rotor layouts of attctl.core.geometry (scaled by arm_length, thrust_coeff·Ω_max²
#: and yaw_ratio), a real vehicle's whole airframe, or `custom` (the `rotors` list).
#: `rotorpy_hummingbird` is the same vehicle with its rotors in RotorPy's own order (r1 front-left, r2 front-right,
#: r3 rear-right, r4 rear-left): what RotorPy's PX4Multirotor takes HIL_ACTUATOR_CONTROLS.controls[i] as.
AIRFRAME_PRESETS = (*GEOMETRY_PRESETS, "hummingbird", "rotorpy_hummingbird", "custom")


@dataclass(frozen=True)
class RotorConfig:
    """One rotor as PX4 describes it (CA_ROTORn_PX/PY/PZ, AX/AY/AZ, CT, KM)."""

    position: tuple[float, float, float] = field_((0.0, 0.0, 0.0), lo=-10.0, hi=10.0,
                                                  doc="m, body FRD (CA_ROTORn_PX/PY/PZ)")
    axis: tuple[float, float, float] = field_((0.0, 0.0, -1.0), lo=-1.0, hi=1.0,
                                              doc="thrust direction, body FRD (CA_ROTORn_AX/AY/AZ); normalised")
    ct: float | None = field_(None, lo=0.0, hi=1e5, lo_open=True,
                              doc="thrust at full command (Ω_max), N (CA_ROTORn_CT); null: thrust_coeff·Ω_max²")
    km: float = field_(0.0, lo=-1.0, hi=1.0, doc="moment ratio, m (CA_ROTORn_KM): > 0 spins counter-clockwise "
                                                 "seen from above (its reaction yaws the body +z, FRD)")

    def validate(self) -> None:
        if math.hypot(*self.axis) < 1e-3:
            raise ValueError("axis must not be zero")


@dataclass(frozen=True)
class AirframeConfig:
    """Airframe. Inertia, k4..k6, Jr, Ω_r: section IV / NOTES.md. Mass, arm, c, b:
    the EPFL OS4 quadrotor (Bouabdallah, "Design and control of quadrotors with
    application to autonomous flying", EPFL thesis 3727, 2007: m ≈ 0.52 kg,
    l ≈ 0.232 m, thrust factor 3.13e-5 N·s², drag factor 7.5e-7 N·m·s², so
    b = 7.5e-7 / 3.13e-5 m). Ω_max = 400 rad/s is our choice (≈ 2× hover speed, thrust/weight ≈ 3.9).

    `preset` picks the rotor layout (attctl.core.geometry; docs/airframes.md): `paper_plus` (eq. (4) as
    printed, rotor 1 aft, 2 left, 3 front, 4 right: the default), `quad_x`, `quad_plus`, `hexa_x` (PX4's rotor
    orders and spin directions, at radius arm_length, ct = thrust_coeff·Ω_max², km = ±yaw_ratio), `hummingbird`
    (RotorPy's quadrotor: its geometry and its mass, inertia, coefficients and rotor limits fill every key the
    configuration does not set) or `custom` (the `rotors` list, PX4's CA_ROTORn_* per rotor)."""

    inertia: tuple[float, float, float] = field_((3.83e-3, 3.67e-3, 7.32e-3), lo=1e-6, hi=10.0,
                                                 lo_open=True, doc="Jxx, Jyy, Jzz kg·m²")
    drag: tuple[float, float, float] = field_((5.567e-4, 5.567e-4, 6.354e-4), lo=0.0, hi=1.0,
                                              doc="k4, k5, k6 N·m·s²")
    rotor_inertia: float = field_(6.0e-5, lo=0.0, hi=1.0, doc="Jr kg·m²")
    residual_rotor_speed: float = field_(10.0, lo=-1e4, hi=1e4, doc="Ω_r rad/s (constant)")
    mass: float = field_(0.52, lo=0.01, hi=100.0, doc="kg")
    arm_length: float = field_(0.232, lo=0.01, hi=5.0, doc="m, eq. (4) l; the presets' rotor radius")
    thrust_coeff: float = field_(3.13e-5, lo=1e-9, hi=1.0, doc="c of eq. (4), N·s²")
    yaw_ratio: float = field_(7.5e-7 / 3.13e-5, lo=1e-6, hi=1.0, doc="b of eq. (4), m; the presets' |km|")
    rotor_speed_min: float = field_(0.0, lo=0.0, hi=1e5, doc="rad/s")
    rotor_speed_max: float = field_(400.0, lo=1.0, hi=1e5, doc="rad/s")
    preset: str = field_("paper_plus", choices=AIRFRAME_PRESETS,
                         doc="rotor layout: paper_plus | quad_x | quad_plus | hexa_x (PX4 rotor order) | "
                             "hummingbird (RotorPy's vehicle) | rotorpy_hummingbird (the same, RotorPy's rotor "
                             "order: its PX4Multirotor) | custom (rotors)")
    rotors: tuple[RotorConfig, ...] = field_((), doc="preset custom: 1..8 rotors in output order (PX4 CA_ROTORn_*)")

    def validate(self) -> None:
        if self.rotor_speed_min >= self.rotor_speed_max:
            raise ValueError("rotor_speed_min must be below rotor_speed_max")
        if (self.preset == "custom") != bool(self.rotors):
            raise ValueError("rotors: a rotor list goes with preset: custom (and preset custom needs one)")
        if len(self.rotors) > MAX_ROTORS:
            raise ValueError(f"rotors: at most {MAX_ROTORS} rotors, got {len(self.rotors)}")

    @staticmethod
    def preset_defaults(data: dict) -> dict:
        """Values a whole-vehicle preset gives the keys `data` does not set (schema.build calls it)."""
        if data.get("preset") in ("hummingbird", "rotorpy_hummingbird"):
            return dict(HUMMINGBIRD_AIRFRAME)
        return {}

    def geometry(self) -> Geometry:
        """The rotor geometry (attctl.core.geometry) of this airframe."""
        ct_full = self.thrust_coeff * self.rotor_speed_max ** 2
        if self.preset == "hummingbird":
            return hummingbird_geometry()
        if self.preset == "rotorpy_hummingbird":
            return hummingbird_geometry(order=ROTORPY_ORDER)
        if self.preset == "custom":
            return Geometry(tuple(Rotor(r.position, ct_full if r.ct is None else r.ct, r.km, r.axis)
                                  for r in self.rotors))
        return preset(self.preset, self.arm_length, ct_full, self.yaw_ratio)

    def model(self) -> Airframe:
        """The pure-core Airframe, its rotor geometry included."""
        return Airframe(self.inertia, self.drag, self.rotor_inertia, self.residual_rotor_speed, self.mass,
                        self.arm_length, self.thrust_coeff, self.yaw_ratio, self.rotor_speed_min,
                        self.rotor_speed_max, geometry=self.geometry())


#: controller.kinematics values (AttctlConfig.kinematics() resolves `auto`).
KINEMATICS = ("auto", "paper", "euler")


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
    kinematics: str = field_("auto", choices=KINEMATICS,
                             doc="paper: body rates taken as Euler rates (p = φ̇, as the paper does) | "
                                 "euler: η̇ = W(η) ω and the torque mapped through the rigid-body kinematics | "
                                 "auto: paper over attctl's UDP sim link (our SITL's paper plant), euler over "
                                 "PX4's simulator interface (links.sim: tcp:..., a rigid-body plant)")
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
    airmode: int = field_(0, lo=0, hi=2, doc="MC_AIRMODE as PX4: thrust during desaturation: 0 = only ever "
                                            "reduced (PX4's default), 1 = raised for roll/pitch, 2 = for yaw too")
    failed_rotors: list[int] = field_([], lo=1, hi=MAX_ROTORS, doc="rotors (1-based, output order) the allocation "
                                                                   "leaves out (ATC_ROT_FAIL): a known failure")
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


@dataclass(frozen=True)
class SafetyConfig:
    auto_arm: bool = field_(False, doc="arm at start-up (demos)")
    setpoint_timeout: float = field_(1.0, lo=0.01, hi=60.0,
                                      doc="OFFBOARD setpoint loss → HOLD, s (PX4's COM_OF_LOSS_T, default 1 s)")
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
    sim: str = field_("udpout:127.0.0.1:4560", doc="sim link: udpout:/udpin:HOST:PORT (our SITL's UDP protocol) or "
                                                 "tcp:HOST:PORT (PX4's simulator interface: we connect, port 4560 "
                                                 "by default)")
    sim_rates: str = field_("sensor", choices=("sensor", "state"),
                            doc="tcp sim link: body rates from the HIL_SENSOR gyro (sensor, body FRD) or from "
                                "HIL_STATE_QUATERNION (state)")
    gcs: str = field_("udpout:127.0.0.1:14550", doc="ground-station link")
    gcs_local_port: int = field_(18570, lo=0, hi=65535, doc="our UDP port for the GCS link, 0 = any")
    offboard: str = field_("udpout:127.0.0.1:14540", doc="offboard-app link")
    offboard_local_port: int = field_(14580, lo=0, hi=65535, doc="our UDP port for the offboard link")
    bind: str = field_("127.0.0.1", doc="local address of the GCS and offboard links' ports; 0.0.0.0 = every "
                                        "interface (needed for a ground station on another host: anyone on "
                                        "those networks can then reach the daemon, see docs/security.md)")
    max_peers: int = field_(4, lo=0, hi=64, doc="senders admitted per GCS link besides its configured remote "
                                                "(by a ground-station or onboard HEARTBEAT; signed, with signing "
                                                "on); they get its telemetry")
    peer_timeout: float = field_(10.0, lo=1.0, hi=600.0, doc="s of silence after which an admitted peer gives "
                                                             "up its place")
    data_rate: float = field_(100000.0, lo=1000.0, hi=1e8, doc="bytes/s each GCS link sends at most, all its "
                                                               "targets together; streams slow down together "
                                                               "to fit (as PX4's mavlink -r)")

    def validate(self) -> None:
        sim = self.sim.strip()
        if sim.startswith("tcp:") and not _TCP_SIM.fullmatch(sim):
            raise ValueError(f"sim: {sim!r}: expected tcp:HOST:PORT (PORT 1-65535, 4560 when left out)")
        for key in ("gcs", "offboard"):
            kind, _, rest = getattr(self, key).strip().partition(":")
            host = rest.rpartition(":")[0].strip("[]")
            if kind == "udpout" and host and not _loopback(host) and _loopback(self.bind):
                raise ValueError(f"{key}: remote {host} is not on loopback while bind is {self.bind}: set "
                                 "links.bind to the local address that reaches it (0.0.0.0: every interface)")


_TCP_SIM = re.compile(r"tcp:(\[[0-9A-Fa-f:.]+\]|[^:\[\]]+)(:(6553[0-5]|655[0-2]\d|65[0-4]\d\d|6[0-4]\d{3}|[1-5]\d{4}"
                      r"|[1-9]\d{0,3}))?")


def _loopback(host: str) -> bool:
    return host in ("localhost", "::1") or host.startswith("127.")


class StreamSpec(typing.NamedTuple):
    """One GCS telemetry stream: config key, MAVLink message, default and highest rate (Hz), the
    parameter that sets its rate, its lowest rate (0 = may be switched off). The one list of streams:
    `StreamsConfig`, the ATC_SR_* parameters (attctl.params.table) and the stream builders (attctl.gcs.streams)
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
    # as PX4 streams them to a ground station (mavlink_main.cpp, MAVLINK_MODE_NORMAL / ONBOARD): 1 Hz
    StreamSpec("extended_sys_state", "EXTENDED_SYS_STATE", 1.0, 50.0, "ATC_SR_EXT_STAT"),
    StreamSpec("system_time", "SYSTEM_TIME", 1.0, 50.0, "ATC_SR_SYS_TIME"),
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
    """Zenoh telemetry (docs/telemetry.md). user / password_file / users_file / zenoh_config: zenoh's own
    authentication and access control, from files only; a file holding a secret that group or others may
    access is refused here (ConfigError naming the key and the chmod), the rest when telemetry opens."""

    enabled: bool = field_(True)
    mode: str = field_("peer", choices=("peer", "client"))
    listen: list[str] = field_(["tcp/127.0.0.1:7447"], doc="endpoints to listen on (peer)")
    connect: list[str] = field_([], doc="endpoints to connect to")
    multicast_scouting: bool = field_(False)
    gossip: bool = field_(True)
    key_prefix: str = field_("attctl/{sysid}", doc="key prefix; {sysid} is substituted")
    state_hz: float = field_(100.0, lo=0.0, hi=2000.0, doc="state publication rate, 0 = every tick")
    user: str | None = field_(None, doc="zenoh user this daemon authenticates as (transport.auth.usrpwd.user); "
                                        "needs password_file")
    password_file: str | None = field_(None, check=check_private,
                                       doc="file whose first line is that user's password; refused when group "
                                           "or others may access it (chmod 600)")
    users_file: str | None = field_(None, check=check_private,
                                    doc="'user:password' lines: the peers allowed to connect to this one (zenoh's "
                                        "dictionary_file; others are refused); private like password_file")
    zenoh_config: str | None = field_(None, check=check_trusted,
                                      doc="zenoh JSON5 configuration merged under these keys (access_control, "
                                          "transport.link.tls, ...); no inline password or private key")

    def validate(self) -> None:
        if bool(self.user) != bool(self.password_file):
            raise ValueError("user and password_file go together (zenoh authenticates a "
                             "user with its password)")


@dataclass(frozen=True)
class RecordConfig:
    tlog: str | None = field_(None, doc="record all MAVLink traffic to this .tlog")
    state_file: str | None = field_(None, doc="per-tick state record (.csv)")
    ulog: str | None = field_(None, doc="ULog flight log of the whole run (.ulg; docs/logs.md)")
    flight_logs: bool = field_(True, doc="a ULog per flight (arming to disarming) in log_dir, as PX4 logs")
    ulog_hz: float = field_(100.0, lo=0.0, hi=10000.0, doc="ULog data rate, Hz of control time; 0 = every tick "
                                                           "(PX4's logger writes attitude topics at 50-100 Hz)")
    log_dir: str | None = field_(None, doc="the per-flight logs' directory, served over MAVLink (LOG_REQUEST_*); "
                                      "null: $XDG_STATE_HOME/attctl/log-<sysid>")


@dataclass(frozen=True)
class ParamsConfig:
    """Parameter storage: PARAM_SET values persist in a per-vehicle file (attctl.params.store)."""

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
    estimator: EstimatorConfig = field_(EstimatorConfig())

    def kinematics(self) -> str:
        """controller.kinematics resolved: `auto` is `euler` over PX4's simulator interface (links.sim tcp:...: an
        outside simulator models a rigid body, whose p, q, r are body rates) and `paper` over attctl's UDP link
        (our SITL, whose default plant is the paper's model: p, q, r as Euler rates)."""
        k = self.controller.kinematics
        if k != "auto":
            return k
        return "euler" if self.links.sim.strip().startswith("tcp:") else "paper"

    def validate(self) -> None:
        if self.estimator.kind == "ahrs" and not self.links.sim.strip().startswith("tcp:"):
            raise ValueError(f"estimator.kind: ahrs needs the IMU of PX4's simulator interface (links.sim: "
                             f"tcp:HOST:PORT); links.sim {self.links.sim!r} is attctl's UDP link, which carries "
                             "no IMU")
        n = self.airframe.geometry().n
        failed = set(self.controller.failed_rotors)
        if any(i > n for i in failed):
            raise ValueError(f"controller.failed_rotors: {sorted(failed)} names a rotor beyond {n}, the airframe's "
                             "last")
        if len(failed) >= n:
            raise ValueError("controller.failed_rotors: leaves no rotor")
