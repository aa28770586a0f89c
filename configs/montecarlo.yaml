# attctl montecarlo: the robustness study's embedded defaults, spelled out.
# (tests/unit/test_montecarlo.py keeps this file equal to the built-in defaults.)
# Load: attctl montecarlo -c configs/montecarlo.yaml [--set draws.drag_scale.high=3] ...
# Units: rad, rad/s, N·m, kg·m², s. Unknown keys are rejected, naming the key.
#
# Every run flies the paper's section IV references on the paper model (sitl/plant.py)
# for `duration` seconds. The control law keeps the NOMINAL airframe below (its model);
# the plant of each run gets its own draw of the quantities under `draws`, the same draw
# for every law (common random numbers: the comparison between laws is paired).
#
# A distribution is one of
#   {kind: const,   value: v}
#   {kind: uniform, low: a, high: b}                       U[a, b]
#   {kind: normal,  mean: m, std: s, low: a, high: b}      N(m, s²) clipped to [a, b]
#   {kind: choice,  values: [...], weights: [...]}         weights normalised; [] = equal
# drawn independently per run (and per axis for the 3-vector quantities). Keys left out
# keep the defaults below; a distribution's support must lie in its parameter's range.
runs: 1000                 # runs per law (--runs)
laws: [cbsc, sftbsc, nftbsc]
seed: 20260101             # root seed; batch b, parameter j draws from SeedSequence(seed, spawn_key=(b, j))
batch_size: 2500           # runs per batch: part of the study's identity (with seed); --workers is not
duration: 10.0             # horizon, s (a whole number of every control period)
plant_substeps: 1          # RK4 steps per control period
allocation: eq4            # eq4: bounded allocation with desaturation (eq. (4) on the paper_plus airframe, PX4's
                           #   sequential desaturation on the others); ideal: torques as commanded
airmode: 0                 # PX4's MC_AIRMODE of that allocation on airframes other than paper_plus: 0 disabled
                           #   (PX4's default), 1 roll/pitch, 2 roll/pitch/yaw (paper_plus: must stay 0)
max_rate: 100.0            # |body rate| (rad/s) beyond which a run counts as diverged (and is frozen)
gains:                     # shared by the three laws: the paper's k1 = k2 = 2, 2s-1 = 1/7, l = 0.1 rad
  k1: 2.0
  k2: 2.0
  exponent: 1/7
  smoothing_width: 0.1
  smooth_eps: 0.1            # attctl's own SNFTBSC only: ε of its regularised powers (rad, rad/s)
  observer_bandwidth: 12.0   # SNFTBSC only: disturbance-observer bandwidth, rad/s
# airframe: the NOMINAL airframe (what the law knows and the plant's base values) is the
#   controller's `airframe` section of configs/default.yaml (attctl.config.sections.AirframeConfig:
#   section IV inertia, k4..k6, Jr = 6e-5, Ω_r = 10; EPFL OS4 mass, arm, c, b; Ω_max 400 rad/s);
#   give an `airframe:` mapping here, with the same keys, to change it. Its `preset` picks the rotors:
#   paper_plus (the default: eq. (4), compiled kernels with numba) or quad_x, quad_plus, hexa_x,
#   hummingbird, custom (`rotors`): PX4's allocation on that N-rotor geometry, in numpy (docs/montecarlo.md).
draws:
  # true/nominal inertia per axis: ±20 % model error (the paper's "future work": inertia variation;
  # CAD estimates against a bifilar-pendulum measurement typically differ by 10–20 %)
  inertia_scale: {kind: uniform, low: 0.8, high: 1.2}
  # true/nominal drag k4..k6 per axis: the least known numbers of the model (×0.5 … ×1.5)
  drag_scale: {kind: uniform, low: 0.5, high: 1.5}
  # plant rotor inertia Jr, kg·m² (nominal 6e-5, ±33 %: propeller and motor-bell spread)
  rotor_inertia: {kind: uniform, low: 4.0e-05, high: 8.0e-05}
  # plant residual rotor speed Ω_r, rad/s (the paper's constant 10, ±10: yaw trim and manoeuvres)
  residual_rotor_speed: {kind: uniform, low: 0.0, high: 20.0}
  # added to the paper's x(0) = [0.39, 0.25, 0.3] rad, [0.48, 1, 0.1] rad/s, per axis
  x0_angle_offset: {kind: normal, mean: 0.0, std: 0.1, low: -0.3, high: 0.3}
  x0_rate_offset: {kind: normal, mean: 0.0, std: 0.3, low: -1.0, high: 1.0}
  # σ of white Gaussian noise on the measured angles (rad) and rates (rad/s), per run
  # (an attitude estimate good to ~0.1°, a MEMS gyro at 1 kHz: ~0.5°/s)
  angle_noise_std: {kind: uniform, low: 0.0, high: 0.003}
  rate_noise_std: {kind: uniform, low: 0.0, high: 0.01}
  # output delay, whole control periods (transport + ESC latency); a discrete set
  delay_periods: {kind: choice, values: [0, 1, 2], weights: [0.5, 0.3, 0.2]}
  # control period = plant RK4 step, s; a discrete set (runs are batched by period)
  control_period: {kind: choice, values: [0.001, 0.002, 0.004], weights: [0.6, 0.25, 0.15]}
  # first-order rotor lag τ Ω̇ = Ω_cmd − Ω, s (small brushless rotors: 5–50 ms)
  rotor_lag_tau: {kind: uniform, low: 0.005, high: 0.05}
  # rotor-speed limits of the allocation, rad/s (hover is 201.8 rad/s, nominal Ω_max 400;
  # Ω_max varies ±15 % with battery voltage, from a sagging to a fresh pack, and motor spread)
  rotor_speed_min: {kind: const, value: 0.0}
  rotor_speed_max: {kind: uniform, low: 340.0, high: 460.0}
spec:                      # the success specification every run is judged against
  settle_tol: 0.02         # rad: |z1| band on every axis (also the metrics' settle band)
  settle_within: 3.0       # s: inside the band from this time (or earlier) to the end of the horizon
  max_saturation: 0.2      # s: longest allowed stretch of eq. (4) allocation saturation
