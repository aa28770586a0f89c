"""The commander: arming, modes, failsafes and setpoint loss as a pure state machine.

As PX4's commander, it alone decides whether the vehicle is armed and which mode it
flies; the MAVLink receiver only asks. Time and events go in, `Decision`s come out
(MAV_RESULT, STATUSTEXT notices, and what the tick must do: restart the reference
from the current attitude, report the changed status); `status(has_state)` is what the
vehicle reports, as one value. Idle rotors in a failsafe are the tick's one command.
No sockets, no clocks read here: t is the control clock (sim time in lockstep).

    BOOT (no vehicle state yet) → STANDBY (disarmed, rotors 0) ⇄ ACTIVE (armed)
    any → CRITICAL failsafe on vehicle-state loss / sim step mismatch (rotors idle),
    back without a restart when valid state returns.

Modes (custom_mode laid out as PX4 does: main mode in bits 16–23, sub mode in bits
24–31): OFFBOARD = main 6, HOLD = main 4 / sub 3 (PX4 AUTO.LOITER), TRAJECTORY = main 4 /
sub 4 (PX4 AUTO.MISSION). Only these numbers are ours: other PX4 modes (POSCTL, ACRO, …)
are refused, never mapped onto ours. ArduCopter numbers are understood only where they
cannot be mistaken for PX4 ones: a SET_MODE custom_mode below 256 (the PX4 layout is
always ≥ 65536). A request for the mode already flown is ACCEPTED and changes nothing.

OFFBOARD setpoint stream lost for longer than its timeout (as PX4's offboard-loss
failsafe): the mode is replaced by HOLD, the failsafe is reported (`setpoint_lost`,
MAV_STATE_CRITICAL while armed) until the operator requests a mode or disarms, and
OFFBOARD must be requested again. With `auto_resume` (safety.offboard_auto_resume) the
requested mode stays OFFBOARD, HOLD is flown meanwhile and OFFBOARD resumes by itself
when setpoints come back.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

from attctl.control.events import Notice, Result, Severity

#: Our modes as PX4 (main, sub) numbers.
MODES = {"OFFBOARD": (6, 0), "HOLD": (4, 3), "TRAJECTORY": (4, 4)}
MODE_BY_NUMBERS = {v: k for k, v in MODES.items()}
#: ArduCopter mode numbers, understood only as a SET_MODE custom_mode (< 256, never a PX4 layout):
#: GUIDED → OFFBOARD, LOITER/POSHOLD/BRAKE → HOLD, AUTO → TRAJECTORY.
ARDU_MODES = {4: "OFFBOARD", 5: "HOLD", 16: "HOLD", 17: "HOLD", 3: "TRAJECTORY"}
#: PX4's main modes and AUTO sub modes (px4_custom_mode.h), to name a refused request.
PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
            8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 7: "RTGS",
                8: "FOLLOW_TARGET", 9: "PRECLAND", 10: "VTOL_TAKEOFF"}


class Status(NamedTuple):
    """What the vehicle reports, as one value (attctl.control.commander.Commander.status): the mode flown
    and the one requested, armed, the failsafe text (None: none), MAV_STATE, and whether it changed since the
    last status the reporter was given."""

    mode: str = "HOLD"
    requested_mode: str = "HOLD"
    armed: bool = False
    failsafe: str | None = None
    system_state: int = 1
    changed: bool = False


class SystemState(IntEnum):
    """MAV_STATE values the heartbeat reports."""

    BOOT = 1
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5


#: MAV_MODE_FLAG bits of HEARTBEAT.base_mode (the numbers are MAVLink's; control/ imports no MAVLink).
FLAG_CUSTOM_MODE_ENABLED, FLAG_GUIDED_ENABLED, FLAG_AUTO_ENABLED = 1, 8, 4
FLAG_STABILIZE_ENABLED, FLAG_SAFETY_ARMED = 16, 128
#: PX4's `auto_mode_flags` (src/modules/mavlink/mavlink_messages.cpp, get_mavlink_navigation_mode): the flags it
#: sets for NAVIGATION_STATE_OFFBOARD, AUTO_LOITER and AUTO_MISSION alike, so for each of our modes.
AUTO_MODE_FLAGS = FLAG_AUTO_ENABLED | FLAG_STABILIZE_ENABLED | FLAG_GUIDED_ENABLED
MODE_FLAGS = {"OFFBOARD": AUTO_MODE_FLAGS, "HOLD": AUTO_MODE_FLAGS, "TRAJECTORY": AUTO_MODE_FLAGS}


def base_mode_of(mode: str, armed: bool) -> int:
    """HEARTBEAT base_mode as PX4's get_mavlink_navigation_mode sets it: CUSTOM_MODE_ENABLED always, SAFETY_ARMED
    while armed, and the mode's flags (AUTO | GUIDED | STABILIZE for OFFBOARD, AUTO.LOITER and AUTO.MISSION)."""
    return FLAG_CUSTOM_MODE_ENABLED | MODE_FLAGS[mode] | (FLAG_SAFETY_ARMED if armed else 0)


def custom_mode_of(mode: str) -> int:
    """HEARTBEAT custom_mode of one of our modes (PX4 layout)."""
    main, sub = MODES[mode]
    return (main << 16) | (sub << 24)


def decode_mode_numbers(main: int, sub: int) -> str | None:
    """PX4 main/sub mode numbers (MAV_CMD_DO_SET_MODE param2/param3) → our mode, None if not ours.
    PX4 ignores the sub mode of OFFBOARD; so do we."""
    if main == 6:
        return "OFFBOARD"
    return MODE_BY_NUMBERS.get((main, sub))


def decode_custom_mode(custom_mode: int) -> str | None:
    """A SET_MODE custom_mode (PX4 layout, or an ArduCopter number below 256) → our mode."""
    if custom_mode < 256:
        return ARDU_MODES.get(custom_mode)
    return decode_mode_numbers((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


def px4_mode_name(main: int, sub: int) -> str:
    """PX4's name of main/sub mode numbers (e.g. 'POSCTL', 'AUTO.RTL'), or the numbers."""
    name = PX4_MAIN.get(main)
    if name is None:
        return f"{main}/{sub}"
    if main == 4:
        return f"AUTO.{PX4_AUTO_SUB.get(sub, sub)}"
    return name


def custom_mode_name(custom_mode: int) -> str:
    """PX4's name of a SET_MODE custom_mode (PX4 layout: 'POSCTL', 'AUTO.RTL'), or, below 256, the ArduCopter
    number it is read as ('ArduCopter 7')."""
    if custom_mode < 256:
        return f"ArduCopter {custom_mode}"
    return px4_mode_name((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


class Decision(NamedTuple):
    """What the commander decided: the command result, notices to publish, and the service's chores."""

    result: Result = Result.ACCEPTED
    notices: tuple[Notice, ...] = ()
    reset_reference: bool = False
    status_changed: bool = False
    log: tuple[str, ...] = ()  # lines for the daemon's log only (not STATUSTEXT)


NO_CHANGE = Decision()
RESET_REFERENCE = Decision(reset_reference=True)


class Commander:
    """Arm / mode / failsafe / setpoint-loss state (see the module docstring).

    Attributes read by the service: `armed`, `mode` (requested), `effective_mode` (what is flown),
    `failsafe` (None or reason), `setpoint_lost`, `mode_entry_t` (control-clock s, None before the first tick).
    """

    def __init__(self, mode: str, auto_arm: bool = False, auto_resume: bool = False) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; choose one of {', '.join(MODES)}")
        self.auto_resume = auto_resume
        self.armed = False
        self.mode = mode
        self.setpoint_lost = False
        self.failsafe: str | None = None
        self.mode_entry_t: float | None = None
        self.auto_arm_pending = auto_arm
        self.effective_mode = mode

    def _update(self) -> None:
        self.effective_mode = "HOLD" if (self.mode == "OFFBOARD" and self.setpoint_lost) else self.mode

    # -- what the vehicle says ---------------------------------------------------------------------

    def system_state(self, has_state: bool) -> SystemState:
        """MAV_STATE: CRITICAL in a failsafe (vehicle state lost, or, while armed, setpoint loss, as PX4's
        heartbeat reports an active failsafe), BOOT before the first state, else ACTIVE / STANDBY."""
        if self.failsafe or (self.armed and self.setpoint_lost):
            return SystemState.CRITICAL
        if not has_state:
            return SystemState.BOOT
        return SystemState.ACTIVE if self.armed else SystemState.STANDBY

    def status(self, has_state: bool, changed: bool = False) -> Status:
        """What the vehicle reports now, as a value (`changed`: the caller's flag, passed through)."""
        return Status(self.effective_mode, self.mode, self.armed, self.failsafe_text(),
                      int(self.system_state(has_state)), changed)

    def failsafe_text(self) -> str | None:
        """The failsafe reason as the status reports it (state failsafe first, then setpoint loss)."""
        return self.failsafe or ("setpoint_lost" if self.setpoint_lost else None)

    def arm_refusal(self, state_age: float | None, state_timeout: float) -> str | None:
        """Why arming is refused now (None: allowed): state_age (s) of the newest vehicle state."""
        if self.failsafe:
            return f"failsafe {self.failsafe}"
        if state_age is None:
            return "no vehicle state"
        if state_age > state_timeout:
            return "vehicle state stale"
        return None

    # -- requests ------------------------------------------------------------------------------------

    def arm(self, arm: bool, why: str, refusal: str | None = None, forced: bool = False) -> Decision:
        """Arm (refused with TEMPORARILY_REJECTED when `refusal` is given) or disarm. `forced`: PX4's
        force-arm (param2 = 21196). It is named in the notices, but it overrides none of our refusals: they
        are not pre-flight checks but what the loop needs to fly at all (fresh vehicle state, no failsafe)."""
        if arm and refusal:
            text = f"{'Force-arm' if forced else 'Arming'} refused: {refusal}"
            log = (f"arming refused: {refusal}; force-arm (param2 21196) does not override this: attctl's refusals "
                   "are not pre-flight checks but what the loop needs to fly",) if forced else ()
            return Decision(Result.TEMPORARILY_REJECTED, (Notice(text, Severity.WARNING, "arm_refused", 1.0),),
                            log=log)
        if arm == self.armed:
            return NO_CHANGE
        self.armed = arm
        lost = self.setpoint_lost and not arm and not self.auto_resume
        if lost:
            self.setpoint_lost = False  # disarming ends the setpoint-loss failsafe
        word = ("Armed" if arm else "Disarmed") + (" by force" if forced else "")
        return Decision(Result.ACCEPTED, (Notice(f"{word} ({why})"),), reset_reference=arm, status_changed=True)

    def request_mode(self, mode: str, t: float, why: str, setpoint_fresh: bool) -> Decision:
        """Switch to `mode` at control time t (s); OFFBOARD needs a live setpoint stream. The mode already
        requested: ACCEPTED, nothing changes (no reference restart), as PX4 answers a repeated request;
        it does end a setpoint-loss failsafe (the operator has taken over)."""
        if mode == self.mode:
            if self.setpoint_lost and not self.auto_resume:
                self.setpoint_lost = False
                self._update()
                return Decision(Result.ACCEPTED, (Notice(f"Mode {mode} ({why}): failsafe cleared"),),
                                status_changed=True, log=(f"mode {mode} requested again ({why}): the setpoint-loss "
                                                          "failsafe is cleared, the operator has taken over",))
            return NO_CHANGE
        if mode == "OFFBOARD" and not setpoint_fresh:
            return Decision(Result.TEMPORARILY_REJECTED,
                            (Notice("OFFBOARD refused: no setpoint stream", Severity.WARNING, "mode_refused:OFFBOARD",
                                    1.0),))
        self.mode = mode
        self.setpoint_lost = False
        self.mode_entry_t = t
        self._update()
        return Decision(Result.ACCEPTED, (Notice(f"Mode {mode} ({why})"),), reset_reference=True,
                        status_changed=True)

    def restart_mode(self, t: float) -> None:
        """Re-anchor the mode's time origin at t (s): the vehicle's clock restarted."""
        self.mode_entry_t = t

    # -- what the loop observes ------------------------------------------------------------------------

    def on_tick(self, t: float, state_ok: bool) -> Decision:
        """Start of a tick at control time t (s): anchor the first mode entry; auto-arm once when allowed."""
        reset = False
        if self.mode_entry_t is None:
            self.mode_entry_t = t
            reset = True
        if self.auto_arm_pending and state_ok and self.failsafe is None:
            self.auto_arm_pending = False
            d = self.arm(True, "auto_arm")
            return d._replace(reset_reference=True)
        return RESET_REFERENCE if reset else NO_CHANGE

    def check_setpoint(self, t: float, setpoint_t: float | None, timeout: float) -> Decision:
        """OFFBOARD setpoint stream lost (last setpoint older than `timeout` s at t) or back."""
        if self.mode != "OFFBOARD":
            return NO_CHANGE
        lost = setpoint_t is None or (t - setpoint_t) > timeout or t < setpoint_t - 1.0
        if lost and not self.setpoint_lost:
            self.setpoint_lost = True
            if self.auto_resume:
                text = "Offboard lost: level HOLD until they resume"
                why = "holding level attitude until they resume (safety.offboard_auto_resume)"
            else:  # PX4: the failsafe replaces the mode; OFFBOARD must be requested again
                self.mode = "HOLD"
                self.mode_entry_t = t
                text = "Offboard lost: HOLD; request OFFBOARD again"
                why = "mode HOLD; OFFBOARD must be requested again to resume"
            self._update()
            last = "none" if setpoint_t is None else f"{setpoint_t:.4f}"
            return Decision(notices=(Notice(text, Severity.WARNING),),
                            reset_reference=True, status_changed=True,
                            log=(f"setpoint loss detected at t={t:.4f} s (last setpoint t={last} s, "
                                 f"timeout {timeout:g} s): {why}",))
        if not lost and self.setpoint_lost:
            self.setpoint_lost = False
            self._update()
            return Decision(notices=(Notice("Offboard setpoints resumed: following them"),),
                            reset_reference=True, status_changed=True)
        return NO_CHANGE

    def set_failsafe(self, reason: str | None) -> Decision:
        """Enter (reason) or clear (None) the vehicle-state failsafe."""
        if reason == self.failsafe:
            return NO_CHANGE
        prev = self.failsafe
        self.failsafe = reason
        if reason is None:
            return Decision(notices=(Notice(f"Failsafe cleared ({prev}): state OK", Severity.NOTICE),),
                            reset_reference=True, status_changed=True)
        return Decision(notices=(Notice(f"FAILSAFE {reason}: rotors idle", Severity.CRITICAL),),
                        status_changed=True)
