"""attctl.control.estimator: x-io's Fusion AHRS (the real imufusion) on ideal and noisy PX4 HIL_SENSOR samples.

Frames: body FRD, world NED; the accelerometer is PX4's specific force ((0, 0, −g) level at rest). The IMU samples
are made with the SITL's own helpers (sitl.px4_server.specific_force / body_from_ned: what HIL_SENSOR carries), so
a frame convention that differs between the two sides fails here. And the estimate inside the tick: the state
flown on is the estimate, the truth beside it in the sample and the record."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from attctl.config.schema import load_config
from attctl.config.sections import AttctlConfig
from attctl.control.commander import Commander
from attctl.control.controller import AttitudeController
from attctl.control.estimator import AhrsGains, AttitudeEstimator, alignment, attitude_error
from attctl.control.sample import RecordLayout, state_doc
from attctl.control.vehicle import ImuSample, RejectedState, VehicleState
from attctl.core.angles import euler_to_quat_scalar, quat_to_euler_scalar
from attctl.daemon.loop import LoopStats
from attctl.daemon.tick import Tick
from attctl.params.table import LiveSettings, set_param
from sitl.px4_server import MAG_NED, body_from_ned, specific_force

pytest.importorskip("imufusion")  # the ahrs extra (in the test extra)

G = 9.80665


def _imu(t_us: int, angles, gyro=(0.0, 0.0, 0.0), accel_sign: float = 1.0) -> ImuSample:
    """The HIL_SENSOR of a vehicle at rest with Euler attitude `angles` (rad) turning at body rates `gyro`."""
    q = euler_to_quat_scalar(*angles)
    f = specific_force(q)
    return ImuSample(t_us, tuple(gyro), (accel_sign * f[0], accel_sign * f[1], accel_sign * f[2]),
                     body_from_ned(q, MAG_NED))


def _hold(est: AttitudeEstimator, angles, n: int = 2000, t0_us: int = 0, accel_sign: float = 1.0):
    e = None
    for k in range(n):
        e = est.update(_imu(t0_us + k * 1000, angles, accel_sign=accel_sign))
    return e


def test_level_vehicle_reading_minus_g_is_the_identity() -> None:
    est = AttitudeEstimator(AhrsGains())
    assert _imu(0, (0.0, 0.0, 0.0)).accel == pytest.approx((0.0, 0.0, -G))  # PX4's level, at rest
    e = _hold(est, (0.0, 0.0, 0.0))
    assert e.q == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-6)
    assert e.angles == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)


@pytest.mark.parametrize("angles", [(0.3, 0.0, 0.0), (0.0, 0.3, 0.0), (0.0, 0.0, 0.3), (0.2, -0.25, 2.5),
                                    (-0.4, 0.3, -1.0)])
def test_a_tilted_vehicle_reads_its_attitude(angles) -> None:
    """A 0.3 rad roll gives roll 0.3 (not −0.3, not π − 0.3): FRD and NED as the simulator means them."""
    e = _hold(AttitudeEstimator(AhrsGains()), angles)
    assert e.angles == pytest.approx(angles, abs=1e-4)
    assert alignment(_imu(0, angles).accel, _imu(0, angles).mag) == pytest.approx(angles, abs=1e-9)


def test_the_accelerometer_sign_bug_is_caught() -> None:
    """The frame bug of feeding the accelerometer the other way round (+g on z when level) mirrors the tilt: a
    0.3 rad roll reads about π − 0.3 — the attitude tests above fail on it."""
    e = _hold(AttitudeEstimator(AhrsGains()), (0.3, 0.0, 0.0), accel_sign=-1.0)
    assert attitude_error(e.angles, (0.3, 0.0, 0.0)) > 2.0


def _rotation_sequence():
    """(t_us, true angles, body rates) at 1 kHz: 1 rad/s roll for 0.3 s, then pitch −1 rad/s for 0.2 s, then yaw
    2 rad/s for 0.5 s (body rates integrated exactly: one axis turns at a time about a body axis)."""
    q = np.array(euler_to_quat_scalar(0.0, 0.0, 0.0))
    out = []
    k = 0
    for axis, rate, dur in ((0, 1.0, 0.3), (1, -1.0, 0.2), (2, 2.0, 0.5)):
        w = [0.0, 0.0, 0.0]
        w[axis] = rate
        half = 0.5 * rate * 1e-3
        dq = np.zeros(4)
        dq[0], dq[1 + axis] = math.cos(half), math.sin(half)
        for _ in range(int(round(dur * 1000))):
            out.append((k * 1000, quat_to_euler_scalar(*q), tuple(w)))
            a, b = q, dq  # q ⊗ dq: a body-axis turn
            q = np.array([a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                          a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                          a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                          a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]])
            k += 1
    return out


def test_a_known_rotation_sequence_is_tracked() -> None:
    """Roll, pitch, yaw turns on an ideal IMU: the estimate follows within 2 mrad all along (the gyro in deg/s,
    FRD; a sign or unit slip on any axis puts it off by the whole turn)."""
    est = AttitudeEstimator(AhrsGains())
    t0 = 3_500_000
    _hold(est, (0.0, 0.0, 0.0), n=t0 // 1000)  # past Fusion's 3 s start-up ramp
    worst = 0.0
    seq = _rotation_sequence()
    for i, (t_us, ang, _w) in enumerate(seq):
        # the gyro of step i turns the attitude from step i-1 to i (PX4: the rate over the last period)
        gyro = seq[i - 1][2] if i else (0.0, 0.0, 0.0)
        e = est.update(_imu(t0 + t_us, ang, gyro))
        worst = max(worst, attitude_error(e.angles, ang))
    assert worst < 2e-3
    assert attitude_error(seq[-1][1], (0.0, 0.0, 0.0)) > 1.0  # the sequence did turn the vehicle


def test_gyro_alone_integrates_body_rates_in_frd() -> None:
    est = AttitudeEstimator(AhrsGains(gain=0.0, magnetometer=False))
    _hold(est, (0.0, 0.0, 0.0), n=3500)  # aligned level, past the start-up ramp (gain 10 → 0)
    for k in range(3500, 3800):  # 0.3 s at p = 1 rad/s, a level accelerometer the zero gain ignores
        e = est.update(ImuSample(k * 1000, (1.0, 0.0, 0.0), (0.0, 0.0, -G), None))
    assert e.angles == pytest.approx((0.3, 0.0, 0.0), abs=1e-4)


def test_noisy_imu_stays_close_and_is_deterministic() -> None:
    """Gyro 0.02 rad/s, accelerometer 0.3 m/s², magnetometer 0.01 gauss white noise: within 10 mrad after 0.5 s
    (the single-sample alignment's error pulled out by the start-up ramp), the same bits on a second run."""
    runs = []
    for _ in range(2):
        est = AttitudeEstimator(AhrsGains())
        rng = np.random.default_rng(3)
        errs = []
        for k in range(3000):
            s = _imu(k * 1000, (0.1, -0.2, 0.5))
            n = rng.standard_normal(9)
            s = ImuSample(s.t_us, tuple(np.add(s.gyro, 0.02 * n[:3])), tuple(np.add(s.accel, 0.3 * n[3:6])),
                          tuple(np.add(s.mag, 0.01 * n[6:])))
            errs.append(attitude_error(est.update(s).angles, (0.1, -0.2, 0.5)))
        runs.append(errs)
    assert runs[0] == runs[1]
    assert max(runs[0][500:]) < 0.01


def test_gain_change_keeps_the_attitude_and_repeats_and_restarts() -> None:
    est = AttitudeEstimator(AhrsGains())
    before = _hold(est, (0.3, 0.0, 0.0), n=100)
    live = LiveSettings.from_config(load_config(AttctlConfig, None, []))
    est.configure_from(live)
    assert est.gains == AhrsGains()  # the configured values, nothing reset
    new = set_param(live, "ATC_AHRS_GAIN", 2.0)
    est.configure_from(new)
    assert est.gains.gain == 2.0 and est.alignments == 1  # set, not re-aligned
    assert est.update(_imu(99_000, (0.3, 0.0, 0.0))) is est.last  # the same stamp again: unchanged
    assert est.last.q == before.q
    est.update(_imu(50_000, (0.0, 0.3, 0.0)))  # time went back: the simulator restarted → aligned afresh
    assert est.alignments == 2 and est.last.angles == pytest.approx((0.0, 0.3, 0.0), abs=1e-6)


def test_live_parameters_are_bounded() -> None:
    live = LiveSettings.from_config(load_config(AttctlConfig, None, ["estimator.gain=0.7"]))
    assert live.ahrs_gain == 0.7
    for name, bad in (("ATC_AHRS_GAIN", -0.1), ("ATC_AHRS_ACC_REJ", 91.0), ("ATC_AHRS_REJ_TO", math.nan)):
        with pytest.raises(ValueError, match=name):
            set_param(live, name, bad)


class _Sink:
    def __init__(self) -> None:
        self.sent: list = []

    def send_controls(self, now, t_us, controls, armed) -> None:
        self.sent.append((t_us, controls, armed))


class _Settings:
    def __init__(self, live: LiveSettings) -> None:
        self.live = live


def _tick() -> tuple[Tick, _Sink]:
    cfg = load_config(AttctlConfig, None, ["links.sim=tcp:127.0.0.1:4560", "estimator.kind=ahrs"])
    live = LiveSettings.from_config(cfg)
    sink = _Sink()
    tick = Tick(Commander("HOLD", auto_arm=True), AttitudeController(cfg.airframe.model(), live), sink, LoopStats(),
                _Settings(live), lockstep=True, rate_hz=1000.0, lockstep_state_timeout=0.5, max_step_us=100_000,
                estimator=AttitudeEstimator(AhrsGains()))
    return tick, sink


def test_the_tick_flies_on_the_estimate_with_the_truth_beside_it() -> None:
    tick, sink = _tick()
    true = (0.3, 0.0, 0.1)
    imu = _imu(0, (0.28, 0.0, 0.1), gyro=(0.01, 0.02, 0.03))  # what a tilted vehicle's accelerometer reads in flight
    st = VehicleState(0.0, true, (9.0, 9.0, 9.0), 1.0, 0, imu)
    sample = tick.on_state(st, 1.0)
    assert sample.attitude == pytest.approx(true, abs=1e-6)  # aligned on the simulator's attitude, not the sample
    assert sample.rates == (0.01, 0.02, 0.03)  # the gyro's, not the reported ones
    assert sample.truth == true
    # from then on the IMU alone: the simulator reporting another attitude does not move the estimate
    said = (0.32, 0.0, 0.1)
    st = VehicleState(1e-3, said, (9.0, 9.0, 9.0), 1.001, 1000, _imu(1000, true))
    sample = tick.on_state(st, 1.001)
    assert sample.attitude == pytest.approx(true, abs=1e-3) and sample.truth == said
    doc = state_doc(sample)
    assert doc["attitude_truth"] == list(said) and doc["estimate_error"] == pytest.approx(0.02, abs=1e-3)
    layout = RecordLayout(4, estimator=True)
    assert layout.columns[-4:] == ("roll_truth", "pitch_truth", "yaw_truth", "estimate_error")
    row = layout.row(sample).strip().split(",")
    assert len(row) == len(layout.columns) and float(row[-1]) == pytest.approx(0.02, abs=1e-3)
    assert "roll_truth" not in RecordLayout(4).columns  # the default record: unchanged
    assert "attitude_truth" not in state_doc(replace_truth(sample))
    # a state without an IMU sample is refused (answered idle, the state_rejected failsafe)
    out = tick.on_state(VehicleState(2e-3, true, (0.0, 0.0, 0.0), 1.002, 2000), 1.002)
    assert out is not None and tick.commander.failsafe == "state_rejected"
    assert tick.counters["estimator_rejected"] == 1 and [t for t, _, _ in sink.sent] == [0, 1000, 2000]
    assert isinstance(RejectedState(0, 0.0), RejectedState)


def replace_truth(sample):
    return sample._replace(truth=None)


def test_ahrs_over_the_udp_link_is_refused_naming_the_key() -> None:
    with pytest.raises(ValueError, match=r"estimator\.kind: ahrs .*links\.sim"):
        load_config(AttctlConfig, None, ["estimator.kind=ahrs"])
    cfg = load_config(AttctlConfig, None, ["estimator.kind=ahrs", "links.sim=tcp:127.0.0.1:4560"])
    assert replace(cfg.estimator, kind="truth") == load_config(AttctlConfig, None, []).estimator


def test_the_sim_link_hands_over_hil_sensor_imu_values_in_frd_si() -> None:
    """attctl.daemon.px4_link.imu_sample on HIL_SENSOR values in wire order (time_usec, xacc.., xgyro.., xmag..,
    baro.., fields_updated, id): the accelerometer and gyro are required, the magnetometer optional, non-finite
    values refused."""
    from attctl.daemon.px4_link import imu_sample

    def wire(acc=(0.1, 0.2, -9.8), gyro=(0.01, 0.02, 0.03), mag=(0.21, 0.0, 0.42), fields=7 | 56 | 448):
        return (123, *acc, *gyro, *mag, 1013.0, 0.0, 0.0, 20.0, fields, 0)

    s = imu_sample(wire())
    assert s == ImuSample(123, (0.01, 0.02, 0.03), (0.1, 0.2, -9.8), (0.21, 0.0, 0.42))
    assert imu_sample(wire(fields=7 | 56)).mag is None  # no magnetometer in this message
    assert imu_sample(wire(mag=(math.nan, 0.0, 0.4))).mag is None
    assert imu_sample(wire(fields=56)) is None  # no accelerometer: nothing to estimate from
    assert imu_sample(wire(acc=(0.0, math.inf, -9.8))) is None


@pytest.mark.parametrize("step_us", [1000, 4000])
def test_rejection_timeout_is_in_seconds_whatever_the_step(step_us: int) -> None:
    """An accelerometer 30° off (a sustained linear acceleration) is ignored (acceleration_rejection 10°) until
    rejection_timeout = 0.5 s has passed — 500 samples at 1 kHz, 125 at a 250 Hz simulator's step."""
    est = AttitudeEstimator(AhrsGains(rejection_timeout=0.5, magnetometer=False))
    _hold(est, (0.0, 0.0, 0.0), n=1)
    k = 0
    t = 0
    while k < 4000:  # past the start-up ramp (3 s), level
        k += 1
        t = k * step_us
        est.update(ImuSample(t, (0.0, 0.0, 0.0), (0.0, 0.0, -G)))
        if t > 3_500_000:
            break
    off = _imu(0, (0.5, 0.0, 0.0)).accel  # the accelerometer of a 0.5 rad roll: the vehicle is level
    flips = []
    for i in range(1, 3_000_000 // step_us):
        est.update(ImuSample(t + i * step_us, (0.0, 0.0, 0.0), off))
        if not est.ignored()[0]:
            flips.append(i * step_us)
            break
    assert flips and flips[0] == pytest.approx(500_000, abs=2 * step_us)
