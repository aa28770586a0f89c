"""The flight: the newest vehicle state and setpoint, the commander's decisions carried out, and the tick.

`Flight` is the part of the daemon a tick runs through (PX4's mc_att_control module
around its AttitudeControl library): it receives the vehicle states the sim link
decoded, asks the commander (first tick, auto-arm, setpoint loss, failsafes), runs
`AttitudeController.update` and sends the controls back through the sim link. It also
answers what the GCS side may ask of the vehicle (`arm`, `set_mode`, `on_setpoint`),
always through the commander. Time comes in: `now` is the monotonic clock (s), `t` the
control clock (sim time in lockstep).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable

from attctl.control.commander import NO_CHANGE, Commander, Decision
from attctl.control.controller import AttitudeController, TickOutput
from attctl.control.events import EventSink, InjectedFault, Result, Severity
from attctl.control.setpoint import Setpoint, SetpointLimits, parse_setpoint
from attctl.core.laws import AttitudeState
from attctl.daemon.loop import FixedRateClock, LoopStats
from attctl.daemon.sim_link import SimLink, VehicleState, classify_step
from attctl.gcs.links import Peer
from attctl.gcs.params import ParamService
from attctl.mavlink import codec as mio


class Flight:
    """Flight state and the control tick (module docstring). In lockstep the state-loss timeout is
    `lockstep_state_timeout` (s, monotonic: only a dead simulator trips it), in real time ATC_ST_TIMEOUT.

    The service connects `on_status(now)`, called whenever the commander changed what the vehicle reports,
    and `on_sample(t, out)`, called after every tick (state record, telemetry); `log(line)` takes log-only lines.
    """

    def __init__(self, commander: Commander, controller: AttitudeController, params: ParamService, sim: SimLink,
                 events: EventSink, stats: LoopStats, *, lockstep: bool, rate_hz: float,
                 lockstep_state_timeout: float, quat_tolerance: float, max_rate: float,
                 log: Callable[[str], None]) -> None:
        self.commander = commander
        self.controller = controller
        self.params = params
        self.sim = sim
        self.events = events
        self.stats = stats
        self.lockstep = lockstep
        self.period = 1.0 / rate_hz
        self.period_us = int(round(1e6 / rate_hz))
        self.lockstep_state_timeout = lockstep_state_timeout
        self.quat_tolerance = quat_tolerance
        self.max_rate = max_rate
        self.on_status: Callable[[float], None] = lambda now: None
        self.on_sample: Callable[[float, TickOutput], None] = lambda t, out: None
        self.log = log
        self.counters: Counter[str] = Counter()
        self.state: VehicleState | None = None
        self.setpoint: Setpoint | None = None
        self.out = TickOutput()
        self.t_last: float | None = None
        self.mismatch_run = 0
        self.seq = 0
        self.fault_at_tick: int | None = None  # test-only fault hook (attctl.daemon.service)

    # -- what the rest of the daemon reads -------------------------------------------------------------

    def state_age(self, now: float) -> float | None:
        """Age (monotonic s) of the newest vehicle state, None before the first."""
        return None if self.state is None else now - self.state.received

    def state_timeout(self) -> float:
        """Monotonic age (s) beyond which the vehicle state counts as lost."""
        return self.lockstep_state_timeout if self.lockstep else self.params.live.state_timeout

    def control_time(self) -> float:
        return self.t_last if self.t_last is not None else 0.0

    def apply(self, d: Decision, now: float) -> Result:
        """Carry out a commander decision: notices, log lines, reference restart, idle rotors, status."""
        for n in d.notices:
            self.events.notice(now, n)
        for line in d.log:
            self.log(line)
        if d.reset_reference and self.state is not None:
            self.controller.reset(self.state.angles, self.state.rates)
        if d.idle_now:
            self.out = self.controller.idle(self.out, self.commander.armed)
            self.sim.send_controls(now, self._t_us(), self.out.controls, self.commander.armed)
        if d.status_changed:
            self.on_status(now)
        return d.result

    def _t_us(self) -> int:
        return self.state.t_us if self.state is not None else 0

    # -- what the GCS side may ask (gcs.commands.VehiclePort) ----------------------------------------------

    def arm(self, now: float, arm: bool, forced: bool = False) -> Result:
        refusal = self.commander.arm_refusal(self.state_age(now), self.state_timeout()) if arm else None
        return self.apply(self.commander.arm(arm, "command", refusal, forced), now)

    def set_mode(self, now: float, mode: str, why: str) -> Result:
        sp, t = self.setpoint, self.control_time()
        fresh = sp is not None and (t - sp.t) <= self.params.live.setpoint_timeout
        return self.apply(self.commander.request_mode(mode, t, why, fresh), now)

    def on_setpoint(self, now: float, peer: Peer, m: mio.MAVLinkMessage) -> None:
        """A SET_ATTITUDE_TARGET for us: validated, kept as the newest setpoint or refused and counted."""
        live = self.params.live
        limits = SetpointLimits(self.quat_tolerance, live.max_tilt, self.max_rate, live.ref_rate_limit)
        sp, reason = parse_setpoint(m.type_mask, m.q, (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate),
                                    m.thrust, limits, self.control_time(), getattr(m, "thrust_body", (0.0, 0.0, 0.0)))
        if sp is None:
            self.counters["setpoint_rejected"] += 1
            self.events.emit(now, f"Setpoint rejected: {reason}", Severity.WARNING, key="sp_rej", min_interval=1.0)
            return
        if sp.tilt_clamped:
            self.counters["setpoint_tilt_clamped"] += 1
            self.events.emit(now, f"Setpoint tilt clamped to ATC_MAX_TILT {live.max_tilt:.2f} rad", Severity.WARNING,
                             key="sp_tilt", min_interval=1.0)
        self.setpoint = sp
        self.counters["setpoints"] += 1

    # -- the control tick ---------------------------------------------------------------------------------

    def tick(self, now: float, t: float, t_us: int) -> None:
        """One control step at control-clock time t (s); sends HIL_ACTUATOR_CONTROLS stamped t_us (µs)."""
        if self.fault_at_tick is not None and self.stats.ticks + 1 >= self.fault_at_tick:
            raise InjectedFault(f"test fault injected at tick {self.stats.ticks + 1}")
        st, c = self.state, self.commander
        dt = self.period if self.t_last is None else min(max(t - self.t_last, 0.0), 0.1)
        self.t_last = t
        live = self.params.live
        self.controller.configure(live)
        d = c.on_tick(t, st is not None)
        if d is not NO_CHANGE:
            self.apply(d, now)
        sp = self.setpoint
        d = c.check_setpoint(t, None if sp is None else sp.t, live.setpoint_timeout)
        if d is not NO_CHANGE:
            self.apply(d, now)
        if st is not None and c.failsafe is None:
            assert c.mode_entry_t is not None
            out = self.controller.update(t, dt, AttitudeState(st.angles, st.rates), c.effective_mode,
                                         c.mode_entry_t, sp, c.armed)
            self.sim.send_controls(now, t_us, out.controls, c.armed)
            out = self.controller.certify(t, out)  # after the send: the certificate does not change the commands
        else:
            out = self.controller.idle(self.out, c.armed)
            self.sim.send_controls(now, t_us, out.controls, c.armed)
        self.out = out
        if out.lyapunov is not None and out.lyapunov.left:
            axes = ", ".join(("roll", "pitch", "yaw")[i] for i in out.lyapunov.left)
            self.events.emit(now, f"Lyapunov: {axes} left V<={out.lyapunov.V_region:.3g}", Severity.WARNING)
        self.stats.ticks += 1
        self.seq += 1
        self.on_sample(t, out)

    def on_state(self, st: VehicleState, now: float) -> None:
        """A valid vehicle state: in lockstep, check its time step and tick on it; in real time, keep it."""
        if not self.lockstep:
            self.state = st
            return
        prev, self.state = self.state, st
        kind = classify_step(None if prev is None else prev.t_us, st.t_us, self.period_us)
        if kind == "restart":
            self.events.emit(now, "Sim time went backwards: vehicle restarted; references re-anchored",
                             Severity.NOTICE)
            self.t_last = None
            self.commander.restart_mode(st.t)
            self.controller.reset(st.angles, st.rates)
        elif kind == "repeat":
            self.counters["state_repeats"] += 1  # a resend: answer it again
        elif kind == "mismatch":
            self.mismatch_run += 1
            self.counters["step_mismatch"] += 1
            if self.mismatch_run >= 3:
                self.apply(self.commander.set_failsafe("sim_step_mismatch"), now)
                assert prev is not None
                self.events.emit(now, f"Sim step {st.t_us - prev.t_us} us != control period {self.period_us} us",
                                 Severity.CRITICAL, key="mismatch", min_interval=5.0)
        elif kind == "ok":
            self.mismatch_run = 0
            if self.commander.failsafe == "sim_step_mismatch":
                self.apply(self.commander.set_failsafe(None), now)
        if self.commander.failsafe == "state_lost":
            self.apply(self.commander.set_failsafe(None), now)
        p0 = time.perf_counter()
        self.tick(now, st.t, st.t_us)
        self.stats.compute.add((time.perf_counter() - p0) * 1e6)

    def on_deadline(self, now: float, clock: FixedRateClock) -> None:
        """Real time: the tick due at the clock's next deadline, started at `now` (monotonic s)."""
        late = clock.advance(now)
        self.stats.lateness.add(max(0.0, late) * 1e6)
        self.stats.overruns = clock.overruns
        t = clock.start + clock.k * clock.period
        self.check_state_age(now)  # clear (or raise) the state-loss failsafe before this tick
        p0 = time.perf_counter()
        self.tick(now, t, int(t * 1e6))
        self.stats.compute.add((time.perf_counter() - p0) * 1e6)

    def check_state_age(self, now: float) -> None:
        """State-loss failsafe: raised when the newest state is too old, cleared (real time) when it is fresh."""
        age = self.state_age(now)
        if age is None:
            return
        stale = age > self.state_timeout()
        fs = self.commander.failsafe
        if stale and fs is None:
            self.apply(self.commander.set_failsafe("state_lost"), now)
        elif not stale and fs == "state_lost" and not self.lockstep:
            self.apply(self.commander.set_failsafe(None), now)

    def stop_rotors(self, now: float, repeats: int = 1) -> None:
        """Disarm and command zero rotor speed to the vehicle (shutdown, fatal errors). In lockstep the zero
        command answers both the newest state we have and the one after it (we may have answered the newest
        already, and the vehicle then waits for an answer to the next): the vehicle ignores the other."""
        self.commander.armed = False
        if self.sim.link is None:
            return
        stamps = [self._t_us()]
        if self.lockstep and self.state is not None:
            stamps.append(self.state.t_us + self.period_us)
        for _ in range(repeats):
            for tus in stamps:
                self.sim.send_controls(now, tus, (0.0, 0.0, 0.0, 0.0), False)
