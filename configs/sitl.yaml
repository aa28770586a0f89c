# attctl SITL plant emulator configuration (`attctl sitl -c configs/sitl.yaml`, `python -m sitl`):
# the embedded defaults, spelled out (tests/integration/test_sitl.py keeps this file equal to them).
# Units: rad, rad/s, N·m, kg·m², s, Hz; frames body FRD w.r.t. NED. Unknown keys are rejected;
# override any key with --set, e.g. --set sim.speed=max --set plant.model=rigid_body.

sim:
  host: 127.0.0.1          # UDP address we bind (loopback only: 127.0.0.1, localhost or ::1)
  port: 4560               # UDP port (0 = any free port; the bound port is printed)
  sysid: 1                 # our MAVLink system id
  compid: 51               # our MAVLink component id
  mode: lockstep           # lockstep: one step per answered state | realtime: integrate on the wall clock
  dt: 0.001                # integration step = lockstep control period, s (a whole number of µs)
  speed: '1.0'             # sim time / wall time; 'max' = as fast as possible
  resend_timeout: 0.5      # lockstep: resend the state when no answer came for this long, wall s
  spin_us: 500.0           # lockstep: busy-poll this long for the answer before blocking (only while answers
                           # come that fast: a paced or stalled run does not burn a core)
  command_timeout: 0.5     # realtime: rotors to 0 when no command came for this long, wall s
  state_rate_hz: 1000.0    # realtime: state stream rate, Hz of sim time
  heartbeat_hz: 1.0        # HEARTBEAT rate, wall Hz (0 = off)
  status_period: 10.0      # status line with the counters on stderr every this many wall s (0 = off)
  duration: 0.0            # exit 0 when sim time reaches this, s (0 = run until SIGINT/SIGTERM)
  client: null             # serve only this sender, HOST:PORT on loopback; null: the first sender of a valid
                           # HEARTBEAT or HIL_ACTUATOR_CONTROLS (signed, with signing on) is served, nobody else
  client_timeout: 3.0      # wall s: a client silent this long gives way to the next valid sender (one whose
                           # socket closed gives way at once); others' datagrams are counted (foreign), ignored
  protocol: udp            # udp: our datagram protocol | px4: PX4's simulator interface, a TCP server on
                           # sim.port that the controller connects to (HIL_SENSOR + HIL_STATE_QUATERNION, lockstep)
  state_rates_frame: frd   # px4: frame of HIL_STATE_QUATERNION's body rates; flu = as RotorPy sends them (pitch and
                           # yaw rate negated); the HIL_SENSOR gyro is always body FRD
  accel_frame: frd         # px4: frame of HIL_SENSOR's accelerometer; flu = y and z negated (a frame bug, for tests)

# The controller's airframe section (attctl.config.sections.AirframeConfig, same keys and defaults as
# configs/default.yaml), so that the plant flies the parameters the controller assumes.
airframe:
  inertia:                 # Jxx, Jyy, Jzz, kg·m² (section IV)
  - 0.00383
  - 0.00367
  - 0.00732
  drag:                    # k4, k5, k6, N·m·s² (NOTES.md)
  - 0.0005567
  - 0.0005567
  - 0.0006354
  rotor_inertia: 6.0e-05   # Jr, kg·m²
  residual_rotor_speed: 10.0  # Ω_r, rad/s (used when plant.residual = constant)
  mass: 0.52               # kg
  arm_length: 0.232        # l of eq. (4), m
  thrust_coeff: 3.13e-05   # c of eq. (4), N·s²
  yaw_ratio: 0.023961661341853034  # b of eq. (4), m
  rotor_speed_min: 0.0     # rad/s (armed rotors never go below)
  rotor_speed_max: 400.0   # Ω_max, rad/s: controls[i] = Ω_i / Ω_max
  preset: paper_plus       # rotor layout: paper_plus | quad_x | quad_plus | hexa_x | hummingbird | custom
  rotors: []               # preset custom: PX4's CA_ROTORn_* per rotor (docs/airframes.md)

plant:
  model: paper             # paper: eqs. (1)-(3) as printed (p,q,r = Euler rates) | rigid_body: quaternion state
  residual: constant       # Ω_r: constant (airframe.residual_rotor_speed) | rotors (Σ sᵢΩᵢ by spin; Ω1−Ω2+Ω3−Ω4)
  signed_drag: null        # drag k·ω|ω| (true) or k·ω² as printed (false); null: paper false, rigid_body true
  substeps: 1              # RK4 steps per sim.dt
  backend: scalar          # scalar: float steppers (fast) | numpy: sitl.plant.paper_step / rigid_body_step

rotor:
  time_constant: 0.0       # command → rotor speed first-order lag, s (0 = ideal rotors)

initial:
  preset: rest             # rest: zero angles and rates | paper: the paper's x(0) (sitl.plant.PAPER_X0; attctl demo)
  attitude: null           # [φ, θ, ψ], rad, replacing the preset's; null: the preset's
  rates: null              # [p, q, r], rad/s, replacing the preset's; null: the preset's
  rotor_speed: 0.0         # initial speed of every rotor, rad/s

faults:
  seed: 0                  # seeds the noise and the packet loss: same seed, same run
  noise:                   # on the reported state only (the truth record stays clean)
    angle_std: [0.0, 0.0, 0.0]   # rad, Gaussian, per axis
    rate_std: [0.0, 0.0, 0.0]    # rad/s
    angle_bias: [0.0, 0.0, 0.0]  # rad
    rate_bias: [0.0, 0.0, 0.0]   # rad/s
    accel_std: 0.0               # m/s², on HIL_SENSOR's accelerometer (sim.protocol: px4)
    mag_std: 0.0                 # gauss, on HIL_SENSOR's magnetometer (sim.protocol: px4)
  delay_steps: 0           # the reported state is the true state this many steps ago
  loss:
    state: 0.0             # probability that a state datagram we send is dropped
    actuator: 0.0          # probability that a datagram we receive is dropped
  torque:                  # external torque disturbance, body axes, held over each step
    kind: none             # none | constant | step (from start) | sine (from start)
    magnitude: [0.0, 0.0, 0.0]   # N·m (sine: amplitude)
    start: 0.0             # s
    frequency: 1.0         # sine: Hz
    phase: 0.0             # sine: rad
  mismatch:                # plant parameters = airframe × these factors
    inertia_scale: [1.0, 1.0, 1.0]
    drag_scale: [1.0, 1.0, 1.0]
  rotor:                   # weakened or failed rotor
    index: 0               # rotor 1..n in the airframe's output order (paper_plus: 1 aft, 2 left, 3 front, 4 right); 0 = none
    efficiency: 1.0        # thrust and reaction-torque factor; 0 = failed (stopped)
    start: 0.0             # sim time the fault begins, s

truth:
  file: null               # write the true state per step to this .csv or .npz (columns: sitl/truth.py)
  decimation: 1            # every n-th step
  zenoh: false             # publish the truth (same columns) on Zenoh key sitl/<sysid>/truth
  zenoh_hz: 50.0           # publication rate, Hz of sim time
  zenoh_connect:           # Zenoh endpoints to connect to (the daemon listens on 7447 by default)
  - tcp/127.0.0.1:7447

signing:                   # MAVLink 2 signing of the sim link (as the daemon's signing section)
  key_file: null           # 32-byte key (raw, 64 hex digits or a passphrase), mode 600; with it we sign what we
                           # send and take only validly signed controls and heartbeats; null: off
  link_id: 0               # our signing link id
