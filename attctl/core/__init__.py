"""attctl's pure core: the paper's mathematics, numpy and scalar forms side by side, no I/O.

angles      wrapping, quaternion <-> Euler ZYX, Euler kinematics
model       airframe parameters, lumped dynamics f_ξ (eqs. 1-3, 8)
laws        CBSC / SFTBSC / NFTBSC behind one Law protocol (eqs. 9-16, 24-25), Euler-kinematics wrapper
allocation  eq. (4) forward map and its bounded inverse with desaturation (Mixer, ScalarMixer)
reference   section IV references, third-order setpoint filter
rotors      rotor command → speed, first-order lag
lyapunov    M, k̄, region and settling bound (eqs. 17-19, Lemma 2)
metrics     the one tracking-metrics implementation

Nothing here imports anything of attctl outside attctl.core (an import-linter contract).
"""
