# attctl controller configuration: the embedded defaults, spelled out.
# (tests/unit/test_config.py keeps this file equal to the built-in defaults.)
# Units: rad, rad/s, N·m, kg·m², s, Hz. Unknown keys are rejected.
#
# airframe: inertia, drag (k4,k5,k6), rotor_inertia (Jr) and residual_rotor_speed (Ω_r)
#   are the paper's section IV values plus the NOTES.md choices for what the paper
#   leaves out (k4 = k5 = 5.567e-4, k6 = 6.354e-4 N·m·s², Jr = 6e-5 kg·m²).
#   mass, arm_length, thrust_coeff (c) and yaw_ratio (b = d/c) are those quoted for the
#   EPFL OS4 quadrotor (Bouabdallah, "Design and control of quadrotors with application
#   to autonomous flying", EPFL thesis 3727, 2007: m 0.52 kg, l 0.232 m,
#   thrust factor 3.13e-5 N·s², drag factor 7.5e-7 N·m·s²); rotor_speed_max = 400 rad/s
#   is our choice (about 2× the hover speed of 202 rad/s: thrust/weight ≈ 3.9).
#   preset: the rotor layout (paper_plus = eq. (4) as printed; quad_x, quad_plus, hexa_x in PX4's rotor
#   order; hummingbird = RotorPy's vehicle; custom = the rotors list, PX4's CA_ROTORn_*): docs/airframes.md.
# controller: the paper's k1 = k2 = 2, 2s-1 = 1/7, l = 0.1 (smoothing_width), 1 kHz; airmode as PX4's
#   MC_AIRMODE (0: thrust only ever reduced to make room); failed_rotors: rotors the allocation leaves out.
airframe:
  inertia:
  - 0.00383
  - 0.00367
  - 0.00732
  drag:
  - 0.0005567
  - 0.0005567
  - 0.0006354
  rotor_inertia: 6.0e-05
  residual_rotor_speed: 10.0
  mass: 0.52
  arm_length: 0.232
  thrust_coeff: 3.13e-05
  yaw_ratio: 0.023961661341853034
  rotor_speed_min: 0.0
  rotor_speed_max: 400.0
  preset: paper_plus
  rotors: []
controller:
  law: nftbsc
  k1: 2.0
  k2: 2.0
  exponent: 1/7
  smoothing_width: 0.1
  smooth_eps: 0.1
  observer_bandwidth: 12.0
  signed_drag: null
  kinematics: auto
  rate_hz: 1000.0
  lockstep: true
  realtime_priority: 0
  timing: hybrid
  spin_us: 300.0
  lockstep_spin_us: 500.0
  cpu_affinity: []
  airmode: 0
  failed_rotors: []
  kernel: python
reference:
  bandwidth: 8.0
  rate_limit: 6.0
  accel_limit: 60.0
  max_tilt: 1.0
mode: HOLD
safety:
  auto_arm: false
  setpoint_timeout: 1.0
  state_timeout: 0.2
  lockstep_state_timeout: 1.0
  quat_tolerance: 0.05
  max_rate: 50.0
  idle_rotor_speed: 0.0
  offboard_auto_resume: false
links:
  sysid: 1
  compid: 1
  sim: udpout:127.0.0.1:4560
  sim_rates: sensor
  gcs: udpout:127.0.0.1:14550
  gcs_local_port: 18570
  offboard: udpout:127.0.0.1:14540
  offboard_local_port: 14580
  bind: 127.0.0.1
  max_peers: 4
  peer_timeout: 10.0
  data_rate: 100000.0
streams:
  heartbeat: 1.0
  sys_status: 1.0
  attitude: 50.0
  attitude_target: 50.0
  servo_output_raw: 10.0
  actuator_output_status: 10.0
  debug_vect: 50.0
  lyapunov: 5.0
  attitude_quaternion: 50.0
  extended_sys_state: 1.0
  system_time: 1.0
mavlink:
  autopilot: px4
signing:
  key_file: null
  link_id: 1
telemetry:
  enabled: true
  mode: peer
  listen:
  - tcp/127.0.0.1:7447
  connect: []
  multicast_scouting: false
  gossip: true
  key_prefix: attctl/{sysid}
  state_hz: 100.0
  user: null
  password_file: null
  users_file: null
  zenoh_config: null
record:
  tlog: null
  state_file: null
  ulog: null
  flight_logs: true
  ulog_hz: 100.0
  log_dir: null
params:
  store: true
  file: null
estimator:
  kind: truth
  gain: 0.5
  acceleration_rejection: 10.0
  magnetic_rejection: 10.0
  rejection_timeout: 5.0
  gyroscope_range: 2000.0
  magnetometer: true
