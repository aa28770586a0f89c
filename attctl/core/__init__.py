"""attctl's pure core: the paper's mathematics, numpy and scalar forms side by side, no I/O.

angles      wrapping, quaternion <-> Euler ZYX, Euler kinematics
model       airframe parameters, lumped dynamics f_ξ (eqs. 1-3, 8)
shaping     the shaping functions φ, φ′ and sig (eqs. 11, 24, 25)
laws        CBSC / SFTBSC / NFTBSC behind one Law protocol (eqs. 9-16, 24-25), Euler-kinematics wrapper
snftbsc     attctl's own law: smooth NFTBSC with an extended-state disturbance observer
registry    every law by name, its ATC_LAW number and label, `make_law`
allocation  eq. (4) forward map and its bounded inverse with sequential desaturation (Mixer, ScalarMixer)
geometry    N-rotor geometry (body FRD), PX4's effectiveness matrix, presets, RotorPy's Hummingbird
rotor_allocation  PX4's sequential-desaturation allocation for a Geometry (allocate_flat, Scalar/RotorAllocator)
reference   section IV references, third-order setpoint filter
rotors      rotor command → speed, first-order lag
lyapunov    M, k̄, region and settling bound (eqs. 17-19, Lemma 2), the live monitor
metrics     the one tracking-metrics implementation
compiled/   the numba twin of the controller's tick (tick_kernel loads it; _tick_numba is the kernel)

Nothing here imports anything of attctl outside attctl.core (an import-linter contract).
"""
