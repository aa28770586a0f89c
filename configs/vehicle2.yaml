# Vehicle 2 of N, daemon side (configs/multi-vehicle.md): its own system id, sim port, local ports
# and Zenoh key prefix; it shares the ground-station port 14550 with vehicle 1 (a GCS tells them
# apart by system id). Vehicle i: sysid i, sim 4559+i, offboard 14539+i / 14579+i, GCS local 18569+i.
#
#   attctl sitl -c configs/vehicle2-sitl.yaml &
#   attctl run -c configs/vehicle2.yaml
links:
  sysid: 2
  sim: udpout:127.0.0.1:4561          # vehicle 2's SITL (configs/vehicle2-sitl.yaml)
  gcs: udpout:127.0.0.1:14550         # the same ground-station port as vehicle 1
  gcs_local_port: 18571               # vehicle 1 uses 18570
  offboard: udpout:127.0.0.1:14541    # MAVSDK: System(port=...) / udpin://0.0.0.0:14541
  offboard_local_port: 14581          # vehicle 1 uses 14580
telemetry:
  listen: []                          # vehicle 1 listens on tcp/127.0.0.1:7447 ...
  connect:
  - tcp/127.0.0.1:7447                # ... and the others connect to it: one endpoint sees every vehicle
  key_prefix: attctl/{sysid}          # → attctl/2/state, attctl/2/loop, ...
