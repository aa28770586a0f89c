"""The MAVLink ground-station side of the daemon (PX4's mavlink module, reduced to attctl's needs).

links      the two GCS UDP links (14550 ground stations, 14540 offboard apps), codecs, bounded peers,
           strangers' reply credit, per-link byte budgets and stream schedules
receiver   one handler per message type, signing and target checks, time-budgeted backlogs
commands   COMMAND_LONG / COMMAND_INT handlers (arming and modes go to the commander via the service)
params     the parameter protocol
services   FTP NAK, TIMESYNC, mission and AUTOPILOT_VERSION answers
setpoints  SET_ATTITUDE_TARGET decoded and validated into a Setpoint
streams    one builder per telemetry stream and their scheduler (per link once attached)
notices    rate limits for what clients can make the daemon say
"""
