"""The read-only PX4 parameters a ground station needs to find, with PX4's meaning and values true to attctl.

QGroundControl's PX4 plugin reads these on every connect (its vehicle-setup components' `setupComplete`); a
parameter it reads and does not find raises "Parameters are missing from firmware", a component whose setup
looks incomplete raises "One or more vehicle components require setup prior to flight" (QGC 4.x then opens
Vehicle Setup). From qgroundcontrol's sources (src/AutoPilotPlugins/PX4/):
- AirframeComponent::setupComplete: SYS_AUTOSTART ≠ 0.
- SensorsComponent::setupComplete: CAL_GYRO0_ID ≠ 0, CAL_ACC0_ID ≠ 0; CAL_MAG0_ID ≠ 0 unless SYS_HAS_MAG
  exists and is 0.
- PX4RadioComponent::requiresSetup / setupComplete and FlightModesComponent::setupComplete: COM_RC_IN_MODE; at 1
  (MAVLink only, no RC receiver) neither reads the RC_MAP_* parameters.
- PowerComponent::setupComplete: complete when no BAT1_* parameter exists (attctl has no battery).
And SYS_AUTOCONFIG, which QGC's AirframeComponentController writes with a new airframe (PX4: 0 = keep).

Values: attctl flies on the vehicle state it is sent (no RC, no magnetometer of its own), so COM_RC_IN_MODE = 1
and SYS_HAS_MAG = 0; the IMU ids are the device id PX4's SITL gives its simulated IMU (DRV_IMU_DEVTYPE_SIM on
the simulation bus, 1310988); SYS_AUTOSTART is the PX4 generic airframe with the same rotor count and layout
(4001 quad X, 5001 quad +, 6001 hexa X, 7001 hexa +, 8001 octo X, 9001 octo +; PX4's ROMFS airframes).
"""

from __future__ import annotations

from attctl.core.geometry import Geometry

#: PX4's simulated IMU device id (accelerometer and gyroscope of PX4 SITL).
SIM_IMU_DEVICE_ID = 1310988.0

#: (rotor count, '+' layout) → PX4's generic airframe (SYS_AUTOSTART).
_AUTOSTART = {(4, False): 4001, (4, True): 5001, (6, False): 6001, (6, True): 7001, (8, False): 8001,
              (8, True): 9001}

#: name → what it means here (the parameter's description).
COMPAT_DOCS: dict[str, str] = {
    "SYS_AUTOSTART": "PX4 airframe id of the configured airframe (read-only; airframe.preset)",
    "SYS_AUTOCONFIG": "PX4 airframe auto-configuration: 0 = keep (read-only)",
    "COM_RC_IN_MODE": "RC input: 1 = MAVLink only, attctl has no RC receiver (read-only)",
    "CAL_GYRO0_ID": "gyroscope device id: PX4 SITL's simulated IMU (read-only)",
    "CAL_ACC0_ID": "accelerometer device id: PX4 SITL's simulated IMU (read-only)",
    "CAL_MAG0_ID": "magnetometer device id: 0 = none (read-only)",
    "SYS_HAS_MAG": "magnetometers: 0 = none, attitude comes from the vehicle state (read-only)",
}
COMPAT_NAMES = tuple(COMPAT_DOCS)


def is_plus(geometry: Geometry) -> bool:
    """True when a rotor sits on the body x axis (a '+' layout), within 1 mm."""
    return any(abs(r.position[1]) < 1e-3 and abs(r.position[0]) >= 1e-3 for r in geometry.rotors)


def autostart(geometry: Geometry) -> int:
    """PX4's generic airframe id for `geometry` (4001, quad X, for a rotor count PX4 has no generic one of)."""
    return _AUTOSTART.get((geometry.n, is_plus(geometry)), 4001)


def compat_params(geometry: Geometry) -> dict[str, float]:
    """{name: value} of the PX4-compatibility parameters for `geometry` (every name of COMPAT_NAMES)."""
    return {"SYS_AUTOSTART": float(autostart(geometry)), "SYS_AUTOCONFIG": 0.0, "COM_RC_IN_MODE": 1.0,
            "CAL_GYRO0_ID": SIM_IMU_DEVICE_ID, "CAL_ACC0_ID": SIM_IMU_DEVICE_ID, "CAL_MAG0_ID": 0.0,
            "SYS_HAS_MAG": 0.0}
