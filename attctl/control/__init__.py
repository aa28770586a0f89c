"""Pure control logic, time passed in: the controller (reference → law → allocation), the commander
(arming, modes, failsafes), setpoints and events. No sockets, no clocks read, no MAVLink.
"""
