"""The `estimator` section of the daemon's configuration (attctl.config.sections.AttctlConfig.estimator)."""

from __future__ import annotations

from dataclasses import dataclass

from attctl.config.schema import field_


@dataclass(frozen=True)
class EstimatorConfig:
    """Where the tick's attitude comes from (attctl.control.estimator; docs/estimator.md). truth: the vehicle's
    reported attitude (ATTITUDE / HIL_STATE_QUATERNION); ahrs: x-io's Fusion AHRS (the `ahrs` extra, imufusion)
    on PX4's HIL_SENSOR gyro, accelerometer and magnetometer — a tcp sim link only. The gains are the
    ATC_AHRS_* parameters too (changed in flight without resetting the filter)."""

    kind: str = field_("truth", choices=("truth", "ahrs"),
                       doc="truth: fly on the reported attitude; ahrs: on the AHRS estimate from the IMU (needs "
                           "links.sim tcp:HOST:PORT and the ahrs extra)")
    gain: float = field_(0.5, lo=0.0, hi=10.0, doc="AHRS gain (Fusion's; 0 = gyro only)")
    acceleration_rejection: float = field_(10.0, lo=0.0, hi=90.0,
                                           doc="deg: the accelerometer is ignored while it disagrees by more "
                                               "(linear acceleration); 0 = never")
    magnetic_rejection: float = field_(10.0, lo=0.0, hi=90.0,
                                       doc="deg: the magnetometer is ignored while it disagrees by more; 0 = never")
    rejection_timeout: float = field_(5.0, lo=0.0, hi=60.0,
                                      doc="s a sensor may stay ignored before the filter recovers on it")
    gyroscope_range: float = field_(2000.0, lo=0.0, hi=10000.0,
                                    doc="deg/s: the gyro's range (over-range recovery); 0 = no detection")
    magnetometer: bool = field_(True, doc="use the HIL_SENSOR magnetometer for heading (false: yaw from the gyro "
                                          "alone, drifting)")
