# Vehicle 2 of N, SITL side (configs/multi-vehicle.md): the plant on udp 127.0.0.1:4561.
#
#   attctl sitl -c configs/vehicle2-sitl.yaml
sim:
  port: 4561               # vehicle i: 4559 + i
  sysid: 2                 # the SITL's own MAVLink system id (matches the daemon's links.sysid)
