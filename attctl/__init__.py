"""attctl — MAVLink attitude-controller service for quadrotors.

Implements classical backstepping (CBSC), singular finite-time backstepping
(SFTBSC) and the non-singular finite-time backstepping controller (NFTBSC) of
"A Non-Singular Finite-Time Backstepping Controller Design for Attitude
Tracking of a Quadrotor UAV".
"""

__version__ = "0.1.0"
