# Lockstep demo, daemon side: what `attctl demo` runs, as a file you can edit and run by hand.
#
#   mkdir -p demo-out
#   attctl sitl --set sim.speed=max --set sim.duration=20 &    # plant on udp 127.0.0.1:4560, stops at sim time 20 s
#   attctl run -c configs/demo.yaml --duration 60               # flies the paper's trajectory, records the state
#
# Lockstep: the SITL waits for each actuator message, so the daemon's clock is sim time and
# the run is reproducible; `sim.speed=max` runs it as fast as both processes can (drop it for 1x).
# Only the keys that differ from configs/default.yaml are given; unknown keys are rejected.
mode: TRAJECTORY           # the paper's section IV references from the moment of arming
safety:
  auto_arm: true           # arm on the first valid vehicle state (demos only; normally MAV_CMD_COMPONENT_ARM_DISARM)
controller:
  law: nftbsc              # cbsc | sftbsc | nftbsc
  lockstep: true           # tick on the SITL's state messages (sim time)
record:
  state_file: demo-out/state.csv   # per-tick state (columns: attctl.service.STATE_HEADER); the directory must exist
  tlog: demo-out/demo.tlog         # all MAVLink traffic (mavlogdump.py, MAVExplorer)
