"""The controller tick compiled (`controller.kernel: numba`; `pip install 'attctl[fast]'`).

attctl.controller.AttitudeController's Python tick (setpoint filter → paper law → eq. (4) allocation →
normalised commands) is the reference; attctl.core._tick_numba.controller_step is the same arithmetic in
one compiled call, the same bits (tests/unit/test_tick_kernel.py), ~4× less time per tick. It covers the
paper's three laws with `controller.kinematics: paper`; other laws and the Euler kinematics keep the
Python tick. `load_kernel` imports numba (~0.3 s) and the kernel from numba's on-disk cache (compiled on
first use, a few seconds): the daemon calls it when it opens, never in a constructor.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

from attctl.core.allocation import ScalarMixer
from attctl.core.laws import PAPER_LAWS, ScalarBacksteppingLaw
from attctl.core.reference import FilterParams

#: `controller.kernel` values: the Python tick, or the compiled one (numba).
KERNELS = ("python", "numba")

_LAW_IDS = {"cbsc": 0, "sftbsc": 1, "nftbsc": 2}


def load_kernel(choice: str) -> Callable[..., Any] | None:
    """The compiled `controller_step` for `choice` = "numba" (compiled or loaded from the cache, warmed up),
    None for "python". ImportError naming the extra when numba is not installed; ValueError for another
    choice."""
    if choice == "python":
        return None
    if choice != "numba":
        raise ValueError(f"controller.kernel {choice!r}: expected one of {', '.join(KERNELS)}")
    try:
        _tick_numba = importlib.import_module("attctl.core._tick_numba")
    except ImportError as exc:
        raise ImportError(f"controller.kernel: numba needs numba ({exc}); pip install 'attctl[fast]'") from None
    step = _tick_numba.controller_step
    p = np.zeros(_tick_numba.N_PARAMS)
    p[_tick_numba.C] = p[_tick_numba.W_MAX] = p[_tick_numba.JX] = p[_tick_numba.JY] = p[_tick_numba.JZ] = 1.0
    p[_tick_numba.WIDTH] = 1.0
    step(p, 2, True, 1, 1e-3, *([0.0] * 15), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True)  # compile / load now
    return step


def law_id(law: str, kinematics: str) -> int | None:
    """The kernel's number for `law` (rad, rad/s conventions of the paper laws), None when the compiled tick
    does not cover it (attctl's own laws, `kinematics: euler`)."""
    if kinematics != "paper" or law not in PAPER_LAWS:
        return None
    return _LAW_IDS[law]


def kernel_params(law: ScalarBacksteppingLaw, fp: FilterParams, mixer: ScalarMixer, w_max: float) -> np.ndarray:
    """The kernel's parameter vector (layout: the index names of attctl.core._tick_numba): the law's constants,
    the setpoint filter's coefficients computed as ScalarFilter.update computes them (ω_n³, 3ω_n², 3ω_n,
    ±3.0ω_n; rate limit rad/s, accel limit rad/s²), the mixer's constants, Ω_max (rad/s)."""
    wn = fp.bandwidth
    filt = (wn**3, 3 * wn**2, 3 * wn, 3.0 * wn, -3.0 * wn, fp.rate_limit, fp.accel_limit)
    return np.array((*law.constants(), *filt, *mixer.constants(), w_max), dtype=float)
