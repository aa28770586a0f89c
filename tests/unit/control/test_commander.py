"""attctl.control.commander: arming, modes, setpoint loss and failsafes as a pure state machine (no sockets)."""

from __future__ import annotations

import pytest

from attctl.control.commander import (
    Commander,
    SystemState,
    custom_mode_of,
    decode_custom_mode,
    decode_mode_numbers,
    px4_mode_name,
)
from attctl.control.events import Result, Severity


def test_mode_numbers_round_trip_in_the_px4_layout() -> None:
    for mode, (main, sub) in (("OFFBOARD", (6, 0)), ("HOLD", (4, 3)), ("TRAJECTORY", (4, 4))):
        cm = custom_mode_of(mode)
        assert (cm >> 16) & 0xFF == main and (cm >> 24) & 0xFF == sub
        assert decode_custom_mode(cm) == mode
        assert decode_mode_numbers(main, sub) == mode
    # ArduCopter numbers only as a SET_MODE custom_mode (< 256: never a PX4 layout)
    assert decode_custom_mode(4) == "OFFBOARD" and decode_custom_mode(5) == "HOLD"
    assert decode_custom_mode(3) == "TRAJECTORY"
    assert decode_custom_mode(99) is None and decode_mode_numbers(7, 1) is None


def test_px4_modes_that_are_not_ours_are_never_mapped_onto_ours() -> None:
    """Finding 8: DO_SET_MODE numbers are PX4's; POSCTL (3,0), AUTO (4,0), ACRO (5,0), AUTO.RTL (4,5)... are
    not ours (the old ArduCopter fallback flew POSCTL as TRAJECTORY, ACRO as HOLD, (4,0) as OFFBOARD)."""
    for main, sub in ((3, 0), (4, 0), (5, 0), (1, 0), (2, 0), (7, 0), (4, 5), (4, 2), (16, 0), (17, 0)):
        assert decode_mode_numbers(main, sub) is None, (main, sub)
    assert px4_mode_name(3, 0) == "POSCTL" and px4_mode_name(5, 0) == "ACRO" and px4_mode_name(4, 5) == "AUTO.RTL"
    assert decode_custom_mode(3 << 16) is None and decode_custom_mode(5 << 16) is None


def test_boot_standby_active_critical() -> None:
    c = Commander("HOLD")
    assert c.system_state(has_state=False) is SystemState.BOOT
    assert c.system_state(has_state=True) is SystemState.STANDBY
    d = c.arm(True, "command")
    assert d.result is Result.ACCEPTED and d.reset_reference and d.status_changed
    assert d.notices[0].text == "Armed (command)"
    assert c.armed and c.system_state(True) is SystemState.ACTIVE
    d = c.set_failsafe("state_lost")
    assert d.status_changed and d.notices[0].severity is Severity.CRITICAL
    assert c.system_state(True) is SystemState.CRITICAL
    assert c.set_failsafe("state_lost") == c.set_failsafe("state_lost")  # no change, no notice
    d = c.set_failsafe(None)
    assert d.reset_reference and "Failsafe cleared (state_lost)" in d.notices[0].text
    assert c.system_state(True) is SystemState.ACTIVE


def test_arming_refusals_and_repeats() -> None:
    c = Commander("HOLD")
    assert c.arm_refusal(None, 1.0) == "no vehicle state"
    assert c.arm_refusal(2.0, 1.0) == "vehicle state stale"
    assert c.arm_refusal(0.1, 1.0) is None
    d = c.arm(True, "command", refusal="no vehicle state")
    assert d.result is Result.TEMPORARILY_REJECTED and not c.armed
    assert d.notices[0].text == "Arming refused: no vehicle state"
    c.arm(True, "command")
    again = c.arm(True, "command")
    assert again.result is Result.ACCEPTED and not again.notices and not again.status_changed
    c.set_failsafe("sim_step_mismatch")
    assert c.arm_refusal(0.0, 1.0) == "failsafe sim_step_mismatch"
    d = c.arm(False, "command")
    assert not c.armed and d.notices[0].text == "Disarmed (command)"


def test_auto_arm_once_when_state_is_there() -> None:
    c = Commander("TRAJECTORY", auto_arm=True)
    d = c.on_tick(0.0, state_ok=False)
    assert not c.armed and d.reset_reference and c.mode_entry_t == 0.0  # first tick anchors the mode
    d = c.on_tick(0.001, state_ok=True)
    assert c.armed and d.notices[0].text == "Armed (auto_arm)"
    c.arm(False, "command")
    c.on_tick(0.002, state_ok=True)
    assert not c.armed  # only once


def test_offboard_needs_setpoints_and_setpoint_loss_replaces_the_mode_with_hold() -> None:
    """Finding 10 (default, as PX4): on setpoint loss the mode becomes HOLD and the failsafe is reported
    (CRITICAL while armed) until the operator requests a mode; setpoints coming back change nothing."""
    c = Commander("HOLD")
    c.arm(True, "command")
    d = c.request_mode("OFFBOARD", 1.0, "command", setpoint_fresh=False)
    assert d.result is Result.TEMPORARILY_REJECTED and c.mode == "HOLD"
    d = c.request_mode("OFFBOARD", 1.0, "command", setpoint_fresh=True)
    assert d.result is Result.ACCEPTED and c.effective_mode == "OFFBOARD" and c.mode_entry_t == 1.0
    assert c.check_setpoint(1.2, setpoint_t=1.0, timeout=0.5).notices == ()
    d = c.check_setpoint(1.6, setpoint_t=1.0, timeout=0.5)
    assert c.setpoint_lost and c.effective_mode == "HOLD" and c.mode == "HOLD"
    assert d.reset_reference and d.status_changed and c.failsafe_text() == "setpoint_lost"
    assert "request OFFBOARD again" in d.notices[0].text
    assert c.system_state(True) is SystemState.CRITICAL
    assert "setpoint loss detected at t=1.6000 s (last setpoint t=1.0000 s, timeout 0.5 s)" in d.log[0]
    assert all(len(n.text.encode()) <= 50 for n in d.notices)
    assert c.check_setpoint(1.7, setpoint_t=1.65, timeout=0.5) == c.check_setpoint(1.7, 1.65, 0.5)
    assert c.mode == "HOLD" and c.effective_mode == "HOLD"  # no resume by itself
    d = c.request_mode("OFFBOARD", 1.8, "command", setpoint_fresh=True)
    assert d.result is Result.ACCEPTED and c.effective_mode == "OFFBOARD" and not c.setpoint_lost
    assert c.system_state(True) is SystemState.ACTIVE
    c.check_setpoint(2.5, setpoint_t=1.8, timeout=0.5)
    d = c.request_mode("HOLD", 2.6, "command", setpoint_fresh=False)  # HOLD again: acknowledges the failsafe
    assert d.result is Result.ACCEPTED and not c.setpoint_lost and not d.reset_reference
    c.request_mode("OFFBOARD", 2.7, "command", setpoint_fresh=True)
    c.check_setpoint(3.5, setpoint_t=2.7, timeout=0.5)
    c.arm(False, "command")  # disarming ends it too
    assert not c.setpoint_lost and c.system_state(True) is SystemState.STANDBY


def test_offboard_auto_resume_is_an_explicit_option() -> None:
    c = Commander("HOLD", auto_resume=True)
    c.arm(True, "command")
    c.request_mode("OFFBOARD", 1.0, "command", setpoint_fresh=True)
    d = c.check_setpoint(1.6, setpoint_t=1.0, timeout=0.5)
    assert c.setpoint_lost and c.effective_mode == "HOLD" and c.mode == "OFFBOARD"
    assert c.system_state(True) is SystemState.CRITICAL and "until they resume" in d.notices[0].text
    d = c.check_setpoint(1.7, setpoint_t=1.65, timeout=0.5)
    assert not c.setpoint_lost and c.effective_mode == "OFFBOARD"
    assert d.notices[0].text == "Offboard setpoints resumed: following them"
    assert c.system_state(True) is SystemState.ACTIVE


def test_requesting_the_current_mode_changes_nothing() -> None:
    """Finding 9: a repeated TRAJECTORY request is ACCEPTED and does not restart the trajectory."""
    c = Commander("HOLD")
    d = c.request_mode("TRAJECTORY", 2.0, "command", setpoint_fresh=False)
    assert d.reset_reference and c.mode_entry_t == 2.0
    d = c.request_mode("TRAJECTORY", 5.0, "command", setpoint_fresh=False)
    assert d.result is Result.ACCEPTED and not d.reset_reference and not d.notices and c.mode_entry_t == 2.0
    d = c.request_mode("HOLD", 6.0, "command", setpoint_fresh=False)
    assert d.reset_reference and c.mode_entry_t == 6.0
    assert not c.request_mode("HOLD", 7.0, "command", False).reset_reference and c.mode_entry_t == 6.0


def test_force_arm_is_named_but_overrides_no_refusal() -> None:
    """Finding 12: force-arm (param2 = 21196) is told apart; our refusals are what the loop needs to fly."""
    c = Commander("HOLD")
    d = c.arm(True, "command", refusal="no vehicle state", forced=True)
    assert d.result is Result.TEMPORARILY_REJECTED and d.notices[0].text == "Force-arm refused: no vehicle state"
    assert "force-arm (param2 21196) does not override" in d.log[0]  # the explanation: the daemon's log
    d = c.arm(True, "command", forced=True)
    assert c.armed and d.notices[0].text == "Armed by force (command)"


def test_mode_change_notices_only_on_change() -> None:
    c = Commander("HOLD")
    d = c.request_mode("TRAJECTORY", 2.0, "command", setpoint_fresh=False)
    assert d.status_changed and d.notices[0].text == "Mode TRAJECTORY (command)"
    assert c.request_mode("TRAJECTORY", 3.0, "command", setpoint_fresh=False).notices == ()
    assert c.check_setpoint(9.0, None, 0.5) == c.check_setpoint(9.0, None, 0.5)  # not OFFBOARD: nothing
    with pytest.raises(ValueError, match="unknown mode"):
        Commander("ACRO")
