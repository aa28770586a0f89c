"""Issue 27, the pure pieces: PX4's heartbeat flags, the landed state, the version encoding, the standard modes
and every notice fitting one STATUSTEXT (the wire behaviour: tests/integration/test_qgc_mavros.py)."""

from __future__ import annotations

from attctl.config.schema import load_config
from attctl.config.sections import AttctlConfig
from attctl.control.commander import MODES, Commander, Status, base_mode_of, custom_mode_name, px4_mode_name
from attctl.gcs import modes, services
from attctl.gcs.commands import mode_refusal
from attctl.gcs.notices import fits, shorten
from attctl.gcs.streams import landed_state
from attctl.mavlink import codec as mio

MAV = mio.MAV


def test_setpoint_timeout_default_is_px4s_com_of_loss_t() -> None:
    """PX4's COM_OF_LOSS_T defaults to 1.0 s; so do safety.setpoint_timeout and ATC_SP_TIMEOUT."""
    assert load_config(AttctlConfig, None, []).safety.setpoint_timeout == 1.0


def test_base_mode_as_px4_get_mavlink_navigation_mode() -> None:
    """PX4 src/modules/mavlink/mavlink_messages.cpp get_mavlink_navigation_mode: auto_mode_flags for OFFBOARD,
    AUTO_LOITER, AUTO_MISSION; SAFETY_ARMED while armed; CUSTOM_MODE_ENABLED always."""
    auto = MAV.MAV_MODE_FLAG_AUTO_ENABLED | MAV.MAV_MODE_FLAG_GUIDED_ENABLED | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED
    for mode in MODES:
        assert base_mode_of(mode, False) == MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | auto
        assert base_mode_of(mode, True) == MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | auto | MAV.MAV_MODE_FLAG_SAFETY_ARMED


def test_landed_state_from_arming_and_thrust() -> None:
    assert landed_state(False, 0.6) == MAV.MAV_LANDED_STATE_ON_GROUND
    assert landed_state(True, 0.05) == MAV.MAV_LANDED_STATE_ON_GROUND
    assert landed_state(True, 0.5) == MAV.MAV_LANDED_STATE_IN_AIR


def test_version_encoding_as_qgc_decodes_it() -> None:
    """QGC PX4FirmwarePlugin::_handleAutopilotVersion: >> 24, >> 16, >> 8; low byte the version type."""
    assert services.FLIGHT_SW_VERSION == 0x010F04FF
    assert services.encode_version(0, 1, 0) == services.MIDDLEWARE_SW_VERSION == 0x000100FF


def test_available_and_current_modes() -> None:
    assert [modes.available_modes(i)[5] for i in (1, 2, 3)] == [b"OFFBOARD", b"HOLD", b"TRAJECTORY"]
    assert modes.available_modes(0) is None and modes.available_modes(4) is None
    assert modes.available_modes(2)[:5] == (3, 2, MAV.MAV_STANDARD_MODE_NON_STANDARD, (4 << 16) | (3 << 24), 0)
    failsafe = Status("HOLD", "OFFBOARD", True, "setpoint_lost", 5)
    assert modes.current_mode(failsafe) == (0, (4 << 16) | (3 << 24), 6 << 16)  # intended: OFFBOARD


def test_every_commander_notice_fits_one_statustext() -> None:
    texts = []
    for auto_resume in (False, True):
        c = Commander("HOLD", auto_resume=auto_resume)
        texts += [n.text for n in c.arm(True, "command", refusal="failsafe sim_step_mismatch", forced=True).notices]
        texts += [n.text for n in c.arm(True, "command", forced=True).notices]
        texts += [n.text for n in c.request_mode("OFFBOARD", 1.0, "command", setpoint_fresh=False).notices]
        texts += [n.text for n in c.request_mode("OFFBOARD", 1.0, "command", setpoint_fresh=True).notices]
        texts += [n.text for n in c.check_setpoint(3.0, 1.0, 1.0).notices]
        texts += [n.text for n in c.check_setpoint(3.1, 3.05, 1.0).notices]
        texts += [n.text for n in c.request_mode("TRAJECTORY", 4.0, "command", True).notices]
        for reason in ("state_lost", "state_rejected", "sim_step_mismatch", "sim_step_refused"):
            texts += [n.text for n in c.set_failsafe(reason).notices]
            texts += [n.text for n in c.set_failsafe(None).notices]
    assert texts and all(fits(t) for t in texts), [t for t in texts if not fits(t)]


def test_mode_refusals_fit_and_name_the_mode() -> None:
    names = [px4_mode_name(main, sub) for main in range(0, 12) for sub in range(0, 12)]
    names += [custom_mode_name(cm) for cm in (0, 99, 255, 3 << 16, (4 << 16) | (8 << 24))]
    for name in names:
        text = mode_refusal(name)
        assert fits(text) and name in text, text
    assert mode_refusal("POSCTL") == "Mode POSCTL unsupported: OFFBOARD/HOLD/TRAJECTORY"
    assert custom_mode_name(3 << 16) == "POSCTL" and custom_mode_name(65536) == "MANUAL"


def test_shorten_cuts_at_a_clause() -> None:
    assert shorten("short") == "short"
    long = "CA_ROTOR0_PX is read-only: the airframe comes from the configuration (airframe.preset, airframe.rotors)"
    out = shorten(long)
    assert fits(out) and out.startswith("CA_ROTOR0_PX is read-only")
    assert fits(shorten("é" * 60)) and shorten("é" * 60).endswith("…")
