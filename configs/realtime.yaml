# Real-time SITL, daemon side: the daemon runs its own fixed-rate 1 kHz loop on the monotonic
# clock and uses the newest vehicle state (checking its age), as it would on a vehicle.
#
#   attctl sitl --set sim.mode=realtime &          # plant integrates on the wall clock, streams the state
#   attctl run -c configs/realtime.yaml --duration 30
#
# Then attach a ground station on udp 14550 (MAVProxy, QGroundControl): the vehicle starts in
# HOLD, disarmed; arm it and pick TRAJECTORY or OFFBOARD from there.
mode: HOLD
controller:
  lockstep: false          # fixed-rate loop on the wall clock instead of ticking on sim messages
  rate_hz: 1000.0          # control rate, Hz (250..2000)
  realtime_priority: 0     # SCHED_FIFO priority (needs CAP_SYS_NICE); 0 = normal scheduling
  cpu_affinity: []         # e.g. [1] to pin the loop to CPU 1
  spin_us: 300.0           # busy-wait the last 300 µs before each deadline: lateness p50 ~14 µs instead of ~120 µs
                           # (measured at 1 kHz on a 2-core machine) for ~30 % more CPU; 0 = always sleep
safety:
  state_timeout: 0.2       # vehicle state older than this (s) → failsafe: rotors idle, MAV_STATE_CRITICAL
  setpoint_timeout: 0.5    # OFFBOARD setpoints older than this (s) → level HOLD until they resume
