"""The tick: one pass from the newest inputs to exactly one actuator command and one sample.

`Tick` is the part of the daemon a control step runs through (PX4's mc_att_control module around its
AttitudeControl library). One pass (`step`) reads its inputs at the top — the newest `VehicleState`, the
newest `Setpoint`, the live settings, the time — asks the commander (first tick, auto-arm, setpoint
loss; failsafes were decided as the state arrived), runs `AttitudeController.update` (reference, law,
eq. (4) allocation, Lyapunov certificate), sends one HIL_ACTUATOR_CONTROLS through the controls sink and
returns one `TickSample` value. Nothing calls back into the caller: notices and log lines the pass
produces are queued, and the daemon publishes them (`drain`) after the send, with the status when it
changed. Between passes the GCS side asks through `arm`, `set_mode` and `on_setpoint` (decoded
`Setpoint` values, not MAVLink messages), always through the commander.

Time comes in: `now` is the monotonic clock (s), `t` the control clock (sim time in lockstep), `t_us`
the µs stamp the command answers. Exactly one actuator message per vehicle state, failsafes included:
in a failsafe the pass commands idle rotors instead of the law's; a refused lockstep state is still
answered (idle, stamped with its own time) so that the vehicle keeps stepping.
"""

from __future__ import annotations

import time
from collections import Counter
from typing import Protocol

from attctl.control.commander import NO_CHANGE, Commander, Decision, Status
from attctl.control.controller import AttitudeController, TickOutput
from attctl.control.estimator import AttitudeEstimator
from attctl.control.events import EventSink, InjectedFault, Notice, Result, Severity
from attctl.control.sample import TickSample
from attctl.control.setpoint import Setpoint
from attctl.control.vehicle import RejectedState, VehicleState, classify_step, classify_variable_step
from attctl.core.laws import AttitudeState
from attctl.daemon.loop import FixedRateClock, LoopStats
from attctl.params.table import LiveSettings

_ZERO3 = (0.0, 0.0, 0.0)
_new = tuple.__new__


class SettingsSource(Protocol):
    """Where the live settings are read from (attctl.gcs.params.ParamService: `live`, replaced on every change)."""

    live: LiveSettings


class ControlsSink(Protocol):
    """Where the pass's one actuator command goes (attctl.daemon.sim_link.SimLink)."""

    def send_controls(self, now: float, t_us: int, controls: tuple[float, ...], armed: bool) -> None: ...


class Tick:
    """Flight state and the control pass (module docstring). In lockstep the state-loss timeout is
    `lockstep_state_timeout` (s, monotonic: only a dead simulator trips it), in real time ATC_ST_TIMEOUT.
    `source.live` is the live settings (read once at the top of every pass and request)."""

    def __init__(self, commander: Commander, controller: AttitudeController, sink: ControlsSink,
                 stats: LoopStats, source: SettingsSource, *, lockstep: bool, rate_hz: float,
                 lockstep_state_timeout: float, max_step_us: int | None = None,
                 estimator: AttitudeEstimator | None = None) -> None:
        """`max_step_us`: lockstep on the simulator's own step (PX4's simulator interface: one pass per
        HIL_SENSOR, the control period measured from its time stamps, a step ≤ 0 or > max_step_us refused);
        None: the step must be the control period (our SITL's UDP protocol). `estimator` (`estimator.kind:
        ahrs`): every state's attitude is estimated from its IMU sample (rates: the gyro), the truth kept beside
        it for the record; None: the attitude as the vehicle reports it."""
        self.commander = commander
        self.controller = controller
        self.sink = sink
        self.stats = stats
        self.source = source
        self.lockstep = lockstep
        self.period = 1.0 / rate_hz
        self.period_us = int(round(1e6 / rate_hz))
        self.lockstep_state_timeout = lockstep_state_timeout
        self.max_step_us = max_step_us
        self.estimator = estimator
        self.counters: Counter[str] = Counter()
        self.state: VehicleState | None = None
        self.setpoint: Setpoint | None = None
        self.out: TickOutput = controller.zero_output()
        self.t_last: float | None = None
        self.last_t_us: int | None = None  # stamp of the newest state answered, refused ones included
        self.mismatch_run = 0
        self.seq = 0
        self.fault_at_tick: int | None = None  # test-only fault hook (attctl.daemon.service)
        self._notices: list[Notice] = []
        self._logs: list[str] = []
        self._status_changed = False
        #: something is queued for `drain` (the daemon asks only then)
        self.pending = False
        self._status: Status | None = None  # what `status()` returns until a decision changes it
        #: rate-limited notices of the pass, queued for `drain`
        self.events = EventSink(self._queue)

    def _queue(self, text: str, severity: Severity) -> None:
        self._notices.append(Notice(text, severity))  # rate-limited by self.events already
        self.pending = True

    # -- what the daemon reads ---------------------------------------------------------------------------

    def state_age(self, now: float) -> float | None:
        """Age (monotonic s) of the newest vehicle state, None before the first."""
        return None if self.state is None else now - self.state.received

    def state_timeout(self, live: LiveSettings | None = None) -> float:
        """Monotonic age (s) beyond which the vehicle state counts as lost."""
        if self.lockstep:
            return self.lockstep_state_timeout
        return (live or self.source.live).state_timeout

    def control_time(self) -> float:
        return self.t_last if self.t_last is not None else 0.0

    def status(self) -> Status:
        """What the vehicle reports now (kept between the decisions that change it)."""
        st = self._status
        if st is None:
            st = self._status = self.commander.status(self.state is not None)
        return st

    def drain(self) -> tuple[list[Notice], list[str], Status | None]:
        """What the passes and requests since the last call produced: notices to publish (their keys and
        minimum intervals rate-limit what a client can trigger), log lines, and the status when it changed
        (else None)."""
        notices, logs = self._notices, self._logs
        self._notices, self._logs = [], []
        self.pending = False
        status = None
        if self._status_changed:
            self._status_changed = False
            status = self.commander.status(self.state is not None, changed=True)
        return notices, logs, status

    def _apply(self, d: Decision) -> Result:
        """A commander decision: its notices and log lines queued, the reference restarted, the status marked."""
        if d is NO_CHANGE:
            return d.result
        self._status = None
        self._notices.extend(d.notices)
        self._logs.extend(d.log)
        if d.reset_reference and self.state is not None:
            self.controller.reset(self.state.angles, self.state.rates)
        if d.status_changed:
            self._status_changed = True
        self.pending = True
        return d.result

    # -- what the GCS side may ask (gcs.commands.VehiclePort) ----------------------------------------------

    def arm(self, now: float, arm: bool, forced: bool = False) -> Result:
        refusal = self.commander.arm_refusal(self.state_age(now), self.state_timeout()) if arm else None
        return self._apply(self.commander.arm(arm, "command", refusal, forced))

    def set_mode(self, now: float, mode: str, why: str) -> Result:
        sp, t = self.setpoint, self.control_time()
        fresh = sp is not None and (t - sp.t) <= self.source.live.setpoint_timeout
        return self._apply(self.commander.request_mode(mode, t, why, fresh))

    def on_setpoint(self, now: float, sp: Setpoint | None, reason: str | None) -> None:
        """A decoded SET_ATTITUDE_TARGET for us (attctl.gcs.setpoints): kept as the newest setpoint, or, when
        `sp` is None, refused and counted with `reason`."""
        if sp is None:
            self.counters["setpoint_rejected"] += 1
            self.events.emit(now, f"Setpoint rejected: {reason}", Severity.WARNING, key="sp_rej", min_interval=1.0)
            return
        if sp.tilt_clamped:
            self.counters["setpoint_tilt_clamped"] += 1
            self.events.emit(now, f"Setpoint tilt clamped to ATC_MAX_TILT {self.source.live.max_tilt:.2f} rad",
                             Severity.WARNING, key="sp_tilt", min_interval=1.0)
        self.setpoint = sp
        self.counters["setpoints"] += 1

    # -- the pass -----------------------------------------------------------------------------------------

    def step(self, now: float, t: float, t_us: int) -> TickSample:
        """One control pass at control-clock time t (s): sends one HIL_ACTUATOR_CONTROLS stamped t_us (µs)."""
        if self.fault_at_tick is not None and self.stats.ticks + 1 >= self.fault_at_tick:
            raise InjectedFault(f"test fault injected at tick {self.stats.ticks + 1}")
        st, sp, c, live = self.state, self.setpoint, self.commander, self.source.live
        dt = self.period if self.t_last is None else min(max(t - self.t_last, 0.0), 0.1)
        self.t_last = t
        self.controller.configure(live)
        d = c.on_tick(t, st is not None)
        if d is not NO_CHANGE:
            self._apply(d)
        d = c.check_setpoint(t, None if sp is None else sp.t, live.setpoint_timeout)
        if d is not NO_CHANGE:
            self._apply(d)
        if st is not None and c.failsafe is None:
            assert c.mode_entry_t is not None
            out = self.controller.update(t, dt, AttitudeState(st.angles, st.rates), c.effective_mode,
                                         c.mode_entry_t, self.setpoint, c.armed)
        else:
            out = self.controller.idle(self.out, c.armed)
        self.sink.send_controls(now, t_us, out.controls, c.armed)
        self.out = out
        if out.lyapunov is not None and out.lyapunov.left:
            axes = ", ".join(("roll", "pitch", "yaw")[i] for i in out.lyapunov.left)
            self.events.emit(now, f"Lyapunov: {axes} left V<={out.lyapunov.V_region:.3g}", Severity.WARNING)
        self.stats.ticks += 1
        self.seq += 1
        status = self._status if self._status is not None else self.status()
        # tuple.__new__: the sample without NamedTuple's Python-level __new__ (one call less per tick)
        if st is None:
            return _new(TickSample, (t, self.seq, live.law, status, _ZERO3, _ZERO3, out, None, None))
        return _new(TickSample, (t, self.seq, live.law, status, st.angles, st.rates, out, st.received, st.truth))

    def _timed(self, now: float, t: float, t_us: int) -> TickSample:
        """`step`, its compute time (µs) into the loop statistics."""
        p0 = time.perf_counter()
        sample = self.step(now, t, t_us)
        self.stats.compute.add((time.perf_counter() - p0) * 1e6)
        return sample

    def on_state(self, st: VehicleState | RejectedState, now: float) -> TickSample | None:
        """A state from the vehicle. Real time: a valid one is kept for the next deadline (None returned).
        Lockstep: its time step is checked and a pass runs on it; a refused one raises the `state_rejected`
        failsafe and is answered with idle rotors stamped with its own time, so the vehicle keeps stepping;
        the next valid state clears the failsafe. A resent state (its stamp again) gets the same answer again
        and no pass (None). With an estimator the state's attitude is first replaced by the estimate."""
        st = self._estimated(st, now)
        if isinstance(st, RejectedState):
            if not self.lockstep:
                return None
            self._apply(self.commander.set_failsafe("state_rejected"))
            self.last_t_us = st.t_us
            return self._timed(now, st.t_us * 1e-6, st.t_us)
        if self.state is None:
            self._status = None  # BOOT → STANDBY / ACTIVE
        if not self.lockstep:
            self.state = st
            return None
        prev_us, self.state = self.last_t_us, st
        self.last_t_us = st.t_us
        kind = classify_step(prev_us, st.t_us, self.period_us) if self.max_step_us is None else \
            self._variable_step(prev_us, st.t_us)  # None: the step must be our period; else the simulator's
        if kind == "restart":
            self.events.emit(now, "Sim time went backwards: vehicle restarted; references re-anchored",
                             Severity.NOTICE)
            self.t_last = None
            self.commander.restart_mode(st.t)
            self.controller.reset(st.angles, st.rates)
        elif kind == "repeat":  # a resend (the vehicle lost our answer): the same answer again, no second pass,
            self.counters["state_repeats"] += 1  # so a record does not depend on when resends happen
            self.sink.send_controls(now, st.t_us, self.out.controls, self.commander.armed)
            return None
        elif kind == "mismatch":
            self._mismatch(now, st.t_us - (prev_us or 0))
        elif kind == "refused":
            return self._refused_step(st, now, st.t_us - (prev_us or 0))
        elif kind == "ok":
            self.mismatch_run = 0
            if self.commander.failsafe == "sim_step_mismatch":
                self._apply(self.commander.set_failsafe(None))
        if self.commander.failsafe in ("state_lost", "state_rejected"):
            self._apply(self.commander.set_failsafe(None))
        p0 = time.perf_counter()
        sample = self.step(now, st.t, st.t_us)
        self.stats.compute.add((time.perf_counter() - p0) * 1e6)
        return sample

    def _estimated(self, st: VehicleState | RejectedState, now: float) -> VehicleState | RejectedState:
        """With an estimator: `st` flown on the AHRS estimate from its IMU sample (rates from the gyro, body FRD),
        `truth` = the attitude reported; a RejectedState (counted, said) when it has no usable IMU sample or the
        estimate is not finite. Without one (or for a refused state): `st` as it is."""
        est = self.estimator
        if est is None or isinstance(st, RejectedState):
            return st
        imu = st.imu
        if imu is not None:
            est.configure_from(self.source.live)
            e = est.update(imu, st.angles).angles  # the simulator's attitude: used only to align (estimator)
            if all(-4.0 < v < 4.0 for v in e):  # finite (NaN fails); Euler angles are within ±π
                return VehicleState(st.t, e, imu.gyro, st.received, st.t_us, imu, st.angles)
            est.reset()
        self.counters["estimator_rejected"] += 1
        self.events.emit(now, "estimator.kind ahrs: state refused (no finite HIL_SENSOR gyro + accelerometer, or a "
                              "non-finite estimate): answered idle", Severity.WARNING, key="est_rej", min_interval=2.0)
        return RejectedState(st.t_us, st.received)

    def _mismatch(self, now: float, dt_us: int) -> None:
        """A lockstep step that is not the control period: the `sim_step_mismatch` failsafe after three in a row."""
        self.mismatch_run += 1
        self.counters["step_mismatch"] += 1
        if self.mismatch_run >= 3:
            self._apply(self.commander.set_failsafe("sim_step_mismatch"))
            self.events.emit(now, f"Sim step {dt_us} us != control period {self.period_us} us",
                             Severity.CRITICAL, key="mismatch", min_interval=5.0)

    def _variable_step(self, prev_us: int | None, t_us: int) -> str:
        """classify_variable_step; a sane step becomes the control period and clears `sim_step_refused`."""
        assert self.max_step_us is not None
        kind = classify_variable_step(prev_us, t_us, self.max_step_us)
        if kind == "ok":
            assert prev_us is not None
            self.period_us = t_us - prev_us
            self.period = self.period_us * 1e-6
            if self.commander.failsafe == "sim_step_refused":
                self._apply(self.commander.set_failsafe(None))
        return kind

    def _refused_step(self, st: VehicleState, now: float, dt_us: int) -> TickSample:
        """A lockstep state whose step (dt_us) is not sane: refused with a notice and the `sim_step_refused`
        failsafe, answered idle stamped with its own time (as every refused state is); the next sane step
        clears the failsafe."""
        self.counters["step_refused"] += 1
        self.events.emit(now, f"Sim step {dt_us} us refused (outside (0, {self.max_step_us}] us): answered idle",
                         Severity.WARNING, key="step_refused", min_interval=1.0)
        self._apply(self.commander.set_failsafe("sim_step_refused"))
        return self._timed(now, st.t, st.t_us)

    def on_deadline(self, now: float, clock: FixedRateClock) -> TickSample:
        """Real time: the pass due at the clock's next deadline, started at `now` (monotonic s)."""
        late = clock.advance(now)
        self.stats.lateness.add(max(0.0, late) * 1e6)
        self.stats.overruns = clock.overruns
        t = clock.start + clock.k * clock.period
        self.check_state_age(now)  # clear (or raise) the state-loss failsafe before this pass
        return self._timed(now, t, int(t * 1e6))

    def check_state_age(self, now: float) -> None:
        """State-loss failsafe: raised when the newest state is too old, cleared (real time) when it is fresh.
        Nothing is sent here: in real time the next pass commands idle rotors; in lockstep the vehicle has
        stopped stepping and its last state was answered already."""
        age = self.state_age(now)
        if age is None:
            return
        stale = age > self.state_timeout()
        fs = self.commander.failsafe
        if stale and fs is None:
            self._apply(self.commander.set_failsafe("state_lost"))
        elif not stale and fs in ("state_lost", "state_rejected") and not self.lockstep:
            self._apply(self.commander.set_failsafe(None))

    def stop_rotors(self, now: float, repeats: int = 1) -> None:
        """Disarm and command zero rotor speed to the vehicle (shutdown, fatal errors: not a pass). In lockstep
        the zero command answers both the newest state answered and the one after it (the vehicle may wait
        for an answer to the next): the vehicle ignores the other."""
        self.commander.armed = False
        self._status = None
        stamps = [self.last_t_us if self.last_t_us is not None else 0]
        if self.lockstep and self.last_t_us is not None:
            stamps.append(self.last_t_us + self.period_us)
        for _ in range(repeats):
            for tus in stamps:
                self.sink.send_controls(now, tus, (0.0,) * self.controller.n_rotors, False)
