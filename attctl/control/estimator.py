"""Attitude from the IMU (`estimator.kind: ahrs`): an AHRS on PX4's HIL_SENSOR gyro / accelerometer / magnetometer.

The filter is x-io Technologies' Fusion (`imufusion`, C, MIT; the `ahrs` extra): a revised Madgwick complementary
filter with a start-up gain ramp, acceleration and magnetic rejection and recovery — small, deterministic, used in
products, and well kept (wheels for every CPython). Pure: no I/O; time passed in (each sample's µs stamp).

Frames and units, as the tick sees them: body FRD, world NED (Fusion's `CONVENTION_NED`), the quaternion
[w, x, y, z] of body FRD in NED (what HIL_STATE_QUATERNION carries). The inputs are PX4's HIL_SENSOR values in
SI: gyro rad/s (Fusion takes deg/s), accelerometer the specific force in m/s² — (0, 0, −g) for a level vehicle at
rest — and magnetometer gauss (any unit: Fusion uses its direction only). imufusion 1.3.3's NED convention takes
the accelerometer the other way round, +1 g on z when level (its gravity reference is +z in NED, as its compass
negates "up"), so the specific force goes in negated, in g: −f/g. tests/unit/control/test_estimator.py pins this
down (a 0.3 rad roll reads 0.3; with the sign not flipped the estimate is the tilt mirrored, roll π − 0.3).

Alignment: on the first sample (and after the stamps jump back or by more than `max_step_us`) the filter starts
from the attitude the simulator reported with that sample (HIL_STATE_QUATERNION, `reported`), as a vehicle on the
ground aligns at rest before it flies: a simulator's run starts in the air (RotorPy's mid-air), where the
accelerometer reads the thrust along body z — "level" whatever the tilt — and without a magnetometer (RotorPy
sends none) nothing tells the heading. Without `reported`, the sample itself: roll and pitch from the
accelerometer (right at rest), heading from the tilt-compensated magnetometer (0 without one). From then on only
the IMU counts; Fusion's 3 s start-up ramp (gain 10 down to `gain`) follows the alignment.
Gains (`configure`) change the running filter's settings and keep its state (no reset).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from attctl.control.vehicle import MAX_SIM_STEP_US, ImuSample, Vec3
from attctl.core.angles import euler_to_quat_scalar, quat_to_euler_scalar
from attctl.params.table import LiveSettings

G = 9.80665  # m/s², PX4's CONSTANTS_ONE_G: the accelerometer's unit for Fusion
_DEG = 180.0 / math.pi
EXTRA_HINT = "install the ahrs extra: pip install 'attctl[ahrs]' (imufusion, x-io Technologies' Fusion)"


@dataclass(frozen=True, slots=True)
class AhrsGains:
    """Fusion's settings (`estimator.*`, the ATC_AHRS_* parameters): gain (the complementary filter's, Fusion's
    default 0.5), acceleration_rejection and magnetic_rejection (deg, the error beyond which that sensor is
    ignored; 0 = never), rejection_timeout (s a sensor may be ignored before the filter recovers on it),
    gyroscope_range (deg/s; 0 = no over-range detection), magnetometer (use it: heading; False: yaw from the gyro
    alone)."""

    gain: float = 0.5
    acceleration_rejection: float = 10.0
    magnetic_rejection: float = 10.0
    rejection_timeout: float = 5.0
    gyroscope_range: float = 2000.0
    magnetometer: bool = True


@dataclass(frozen=True, slots=True)
class Estimate:
    """The AHRS output for one sample: q [w, x, y, z] of body FRD in NED, its Euler ZYX angles (φ, θ, ψ) rad."""

    q: tuple[float, float, float, float]
    angles: Vec3


def load_fusion() -> Any:
    """The imufusion module (ImportError saying how to install it when it is missing)."""
    try:
        import imufusion
    except ImportError as exc:
        raise ImportError(f"estimator.kind: ahrs needs imufusion: {EXTRA_HINT}") from exc
    return imufusion


def alignment(accel: Vec3, mag: Vec3 | None, reported: Vec3 | None = None) -> Vec3:
    """Attitude (φ, θ, ψ) rad to start from: `reported` (φ, θ, ψ rad: the simulator's attitude sent with the
    sample) when given; otherwise that of a vehicle at rest from one sample: the specific force `accel` (m/s²,
    body FRD) gives roll and pitch, the tilt-compensated magnetometer `mag` (body FRD) the heading (0 without)."""
    if reported is not None:
        return reported
    fx, fy, fz = accel
    roll = math.atan2(-fy, -fz)
    pitch = math.atan2(fx, math.hypot(fy, fz))
    if mag is None:
        return roll, pitch, 0.0
    mx, my, mz = mag
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    # the field in the level (yaw-only) frame: R_x(roll)·R_y(pitch) undone
    hx = mx * cp + my * sr * sp + mz * cr * sp
    hy = my * cr - mz * sr
    return roll, pitch, math.atan2(-hy, hx)


def attitude_error(a: Vec3, b: Vec3 | None) -> float:
    """The angle (rad, [0, π]) of the rotation between the attitudes of Euler ZYX angles `a` and `b` (rad); NaN
    when `b` is None."""
    if b is None:
        return math.nan
    p, q = euler_to_quat_scalar(*a), euler_to_quat_scalar(*b)
    d = abs(q[0] * p[0] + q[1] * p[1] + q[2] * p[2] + q[3] * p[3])
    return 2.0 * math.acos(min(d, 1.0))


class AttitudeEstimator:
    """Fusion's AHRS on HIL_SENSOR samples (module docstring): `update(sample)` → Estimate, `configure(gains)`."""

    def __init__(self, gains: AhrsGains, fusion: Any = None, max_step_us: int = MAX_SIM_STEP_US) -> None:
        """`fusion`: the imufusion module (load_fusion(); passed in so that building this never imports).
        `max_step_us`: the longest step integrated; a longer one (or time going back) re-aligns."""
        self._f = fusion if fusion is not None else load_fusion()
        self._ahrs = self._f.Ahrs()
        self.gains = gains
        self.max_step_us = max_step_us
        #: the step (µs) Fusion's settings are made for: its sample_rate, which turns rejection_timeout and the
        #: start-up ramp (s) into samples; set again when the simulator's step changes
        self.period_us = 1000
        self._ahrs.set_settings(self._settings(gains))
        self.last_t_us: int | None = None
        self.last: Estimate | None = None
        self.alignments = 0
        self._version: int | None = None  # the LiveSettings version applied by configure_from

    def _settings(self, g: AhrsGains) -> Any:
        return self._f.AhrsSettings(convention=self._f.CONVENTION_NED, gain=g.gain, gyroscope_range=g.gyroscope_range,
                                    acceleration_rejection=g.acceleration_rejection,
                                    magnetic_rejection=g.magnetic_rejection, rejection_timeout=g.rejection_timeout,
                                    sample_rate=1e6 / self.period_us)

    def configure(self, gains: AhrsGains) -> None:
        """New gains into the running filter (its attitude and state kept); a no-op when they are the same."""
        if gains != self.gains:
            self.gains = gains
            self._ahrs.set_settings(self._settings(gains))

    def configure_from(self, live: LiveSettings) -> None:
        """The ATC_AHRS_* parameters of `live` into the running filter (`configure`), once per settings version."""
        if live.version == self._version:
            return
        self._version = live.version
        self.configure(replace(self.gains, gain=live.ahrs_gain, acceleration_rejection=live.ahrs_acc_rej,
                               magnetic_rejection=live.ahrs_mag_rej, rejection_timeout=live.ahrs_rej_timeout))

    def ignored(self) -> tuple[bool, bool]:
        """(accelerometer ignored, magnetometer ignored) by the rejection now."""
        st = self._ahrs.get_internal_states()
        return bool(st.accelerometer_ignored), bool(st.magnetometer_ignored)

    def reset(self) -> None:
        """Forget the attitude: the next sample aligns afresh."""
        self.last_t_us = None
        self.last = None

    def update(self, s: ImuSample, reported: Vec3 | None = None) -> Estimate:
        """The attitude after sample `s`: integrated over the step from the previous sample's stamp (µs); a
        repeated stamp returns the previous estimate unchanged; the first sample, time going back or a step beyond
        `max_step_us` aligns (module docstring), with `reported` (φ, θ, ψ rad, the simulator's attitude sent with
        the sample, or None) for what the sample cannot tell; otherwise `reported` is not used."""
        prev = self.last_t_us
        dt_us = None if prev is None else s.t_us - prev
        if dt_us == 0 and self.last is not None:
            return self.last
        mag = s.mag if self.gains.magnetometer else None
        a = self._ahrs
        self.last_t_us = s.t_us
        if dt_us is None or dt_us < 0 or dt_us > self.max_step_us:
            self.alignments += 1
            a.restart()
            a.set_quaternion(np.array(euler_to_quat_scalar(*alignment(s.accel, mag, reported))))
        else:
            if dt_us != self.period_us:  # a new step: Fusion's sample rate follows it (its timeouts stay in s)
                self.period_us = dt_us
                a.set_settings(self._settings(self.gains))
            a.set_sample_period(dt_us * 1e-6)
            gyro = np.array((s.gyro[0] * _DEG, s.gyro[1] * _DEG, s.gyro[2] * _DEG))
            acc = np.array((-s.accel[0] / G, -s.accel[1] / G, -s.accel[2] / G))  # Fusion's NED: +1 g on z level
            if mag is None:
                a.update_no_magnetometer(gyro, acc)
            else:
                a.update(gyro, acc, np.array(mag))
        w, x, y, z = (float(v) for v in a.get_quaternion())
        n = math.sqrt(w * w + x * x + y * y + z * z)
        q = (w / n, x / n, y / n, z / n)
        self.last = Estimate(q, quat_to_euler_scalar(*q))
        return self.last
