"""The vehicle state as the tick receives it (pure values, no MAVLink): `VehicleState`, `RejectedState` and
`classify_step`, what a lockstep state's time stamp means."""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU reading (PX4's HIL_SENSOR), body FRD, SI: t_us its stamp (µs, the sim clock), gyro rad/s,
    accel the specific force m/s² ((0, 0, −g) level at rest), mag gauss (None: no magnetometer in it)."""

    t_us: int
    gyro: Vec3
    accel: Vec3
    mag: Vec3 | None = None


@dataclass(slots=True)
class VehicleState:
    """Newest valid vehicle state: t (s, vehicle clock), angles (φ, θ, ψ) rad, body rates (p, q, r)
    rad/s, received (monotonic s), t_us the vehicle time stamp exactly as sent (µs), which every
    HIL_ACTUATOR_CONTROLS answering this state must carry. `imu`: the IMU sample it came with (PX4's simulator
    interface; None on attctl's UDP link); `truth`: with `estimator.kind: ahrs`, the simulator's ground-truth
    attitude (rad) while `angles` is the estimate (attctl.control.estimator)."""

    t: float
    angles: tuple[float, float, float]
    rates: tuple[float, float, float]
    received: float
    t_us: int
    imu: ImuSample | None = None
    truth: Vec3 | None = None


@dataclass(slots=True)
class RejectedState:
    """A state message from the vehicle that was refused (non-finite, out of range, not a unit quaternion):
    its time stamp t_us (µs) as sent and when it was received (monotonic s). In lockstep it is still
    answered — idle rotors stamped t_us — so the vehicle keeps stepping."""

    t_us: int
    received: float


def classify_step(prev_t_us: int | None, t_us: int, period_us: int) -> str:
    """What a lockstep state stamped t_us (µs) means after one stamped prev_t_us: 'first', 'restart' (time
    went backwards: the vehicle restarted), 'repeat' (a resend: answer it again), 'mismatch' (the sim step is
    not our control period) or 'ok'."""
    if prev_t_us is None:
        return "first"
    dt_us = t_us - prev_t_us
    if dt_us < 0:
        return "restart"
    if dt_us == 0:
        return "repeat"
    return "ok" if dt_us == period_us else "mismatch"


#: The longest simulator step a variable-step lockstep link accepts (PX4's simulator interface), µs.
MAX_SIM_STEP_US = 100_000


def classify_variable_step(prev_t_us: int | None, t_us: int, max_step_us: int = MAX_SIM_STEP_US) -> str:
    """What a state stamped t_us (µs) means when the simulator's step IS the control period (PX4's simulator
    interface: the clock follows HIL_SENSOR.time_usec): 'first', 'restart' (time went back by more than a
    step bound: the simulator restarted), 'refused' (a step ≤ 0 or > `max_step_us`: not a sane step) or 'ok'."""
    if prev_t_us is None:
        return "first"
    dt_us = t_us - prev_t_us
    if dt_us < -max_step_us:
        return "restart"
    if dt_us <= 0 or dt_us > max_step_us:
        return "refused"
    return "ok"
