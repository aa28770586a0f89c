"""The law registry: every control law by name, its ATC_LAW number and label, in both forms.

    cbsc     0  classical backstepping                      (paper, eqs. 9–10, 24)
    sftbsc   1  singular finite-time backstepping            (paper, eq. 25)
    nftbsc   2  non-singular finite-time backstepping        (paper, eqs. 11, 14 — "Proposed")
    snftbsc  3  smooth NFTBSC + extended-state observer      (attctl's own, attctl.core.snftbsc)

`make_law(name, params, airframe, scalar=..., kinematics=...)` builds any of them behind the
`attctl.core.laws.Law` protocol; "euler" kinematics wraps it for a rigid body.
"""

from __future__ import annotations

from attctl.core.laws import (
    PAPER_LAWS,
    BacksteppingLaw,
    EulerKinematicsLaw,
    Law,
    LawParams,
    ScalarBacksteppingLaw,
    ScalarEulerKinematicsLaw,
)
from attctl.core.model import Airframe
from attctl.core.snftbsc import NAME as SNFTBSC
from attctl.core.snftbsc import ScalarSNFTBSCLaw, SNFTBSCLaw

#: attctl's own laws (beyond the paper), in `metrics.json["extended"]`.
OWN_LAWS = (SNFTBSC,)
LAW_NAMES = (*PAPER_LAWS, *OWN_LAWS)
LAW_IDS = {"cbsc": 0, "sftbsc": 1, "nftbsc": 2, SNFTBSC: 3}  # ATC_LAW parameter values
LAW_LABELS = {"cbsc": "CBSC", "sftbsc": "SFTBSC", "nftbsc": "Proposed (NFTBSC)", SNFTBSC: "attctl SNFTBSC+ESO"}
assert set(LAW_NAMES) == set(LAW_IDS) == set(LAW_LABELS)


def make_law(name: str, params: LawParams, airframe: Airframe, *, scalar: bool = False,
             kinematics: str = "paper", signed_drag: bool = True) -> Law:
    """The law called `name` in the array (default) or scalar form; `kinematics="euler"` wraps it in
    the Euler-kinematics mapping (with the body's drag signed when `signed_drag`)."""
    if name == SNFTBSC:
        law: Law = (ScalarSNFTBSCLaw if scalar else SNFTBSCLaw)(params, airframe)
    elif name in PAPER_LAWS:
        law = (ScalarBacksteppingLaw if scalar else BacksteppingLaw)(name, params, airframe)
    else:
        raise KeyError(f"unknown law {name!r}; choose one of {', '.join(LAW_NAMES)}")
    if kinematics == "euler":
        law = (ScalarEulerKinematicsLaw if scalar else EulerKinematicsLaw)(law, airframe, signed_drag)
    elif kinematics != "paper":
        raise ValueError(f"kinematics {kinematics!r}: expected 'paper' or 'euler'")
    return law
