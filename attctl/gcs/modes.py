"""The MAVLink standard-modes protocol (mavlink.io/en/services/standard_modes.html): AVAILABLE_MODES and
CURRENT_MODE, so a ground station lists exactly the modes we fly, by name (QGC's StandardModes builds its mode
menu from AVAILABLE_MODES, requested one index at a time from 1 until mode_index == number_modes).

Our modes, in attctl.control.commander.MODES order (index 1, 2, 3): OFFBOARD, HOLD, TRAJECTORY, each with its
HEARTBEAT custom_mode (PX4 layout) and MAV_STANDARD_MODE_NON_STANDARD — chosen honestly: HOLD holds a level
attitude, not a position or an altitude (POSITION_HOLD / ALTITUDE_HOLD), TRAJECTORY flies the paper's attitude
references, not mission items (MISSION); OFFBOARD has no standard mode (PX4 reports it non-standard too). No
property bits: every mode is user-selectable and none is "advanced". The list never changes while the daemon
runs, so no AVAILABLE_MODES_MONITOR is sent.
"""

from __future__ import annotations

from attctl.control.commander import MODES, Status, custom_mode_of
from attctl.mavlink import codec as mio

MAV = mio.MAV

#: Our modes by index (1-based, as the protocol numbers them).
MODE_LIST = tuple(MODES)
#: MAV_STANDARD_MODE of each mode (see the module docstring).
STANDARD_MODE = dict.fromkeys(MODE_LIST, int(MAV.MAV_STANDARD_MODE_NON_STANDARD))
#: MAV_MODE_PROPERTY bits of each mode: none.
PROPERTIES = dict.fromkeys(MODE_LIST, 0)


def available_modes(index: int) -> tuple | None:
    """AVAILABLE_MODES arguments (number_modes, mode_index, standard_mode, custom_mode, properties, mode_name) of
    mode `index` (1 … len(MODE_LIST)); None for an index we do not have."""
    if not 1 <= index <= len(MODE_LIST):
        return None
    mode = MODE_LIST[index - 1]
    return (len(MODE_LIST), index, STANDARD_MODE[mode], custom_mode_of(mode), PROPERTIES[mode], mode.encode())


def current_mode(status: Status) -> tuple[int, int, int]:
    """CURRENT_MODE arguments (standard_mode, custom_mode, intended_custom_mode): the mode flown and the one the
    operator last requested (they differ while a setpoint-loss failsafe flies HOLD for a requested OFFBOARD)."""
    return (STANDARD_MODE[status.mode], custom_mode_of(status.mode), custom_mode_of(status.requested_mode))
