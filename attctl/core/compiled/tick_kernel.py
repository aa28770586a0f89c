"""The controller tick compiled (`controller.kernel: numba`; `pip install 'attctl[fast]'`).

attctl.control.controller.AttitudeController's Python tick (setpoint filter → paper law → control allocation →
normalised commands) is the reference; attctl.core.compiled._tick_numba.controller_step is its reference and law
in one compiled call and _tick_numba.allocate the control allocation (attctl.core.rotor_allocation.allocate_flat,
the very same source compiled: every airframe, the matrix form), the same bits (tests/unit/test_tick_kernel.py).
It covers the paper's three laws with `controller.kinematics: paper`; other laws and the Euler kinematics keep
the Python tick. `load_kernel` imports numba (~0.3 s) and the kernel from numba's on-disk
cache (compiled on first use, a few seconds): the daemon calls it when it opens, never in a constructor.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

from attctl.core.laws import PAPER_LAWS, ScalarBacksteppingLaw
from attctl.core.reference import FilterParams, filter_coefficients
from attctl.core.registry import LAW_IDS

#: `controller.kernel` values: the Python tick, or the compiled one (numba).
KERNELS = ("python", "numba")

def load_kernel(choice: str) -> Callable[..., Any] | None:
    """The compiled `controller_step` for `choice` = "numba" (compiled, or loaded from the cache, when its
    module is imported: it has one explicit signature), None for "python". ImportError naming the extra when
    numba is not installed; ValueError for another choice."""
    if choice == "python":
        return None
    if choice != "numba":
        raise ValueError(f"controller.kernel {choice!r}: expected one of {', '.join(KERNELS)}")
    try:
        _tick_numba = importlib.import_module("attctl.core.compiled._tick_numba")
    except ImportError as exc:
        raise ImportError(f"controller.kernel: numba needs numba ({exc}); pip install 'attctl[fast]'") from None
    return _tick_numba.controller_step


def compiled_allocator() -> Callable[..., Any]:
    """attctl.core.rotor_allocation.allocate_flat compiled by numba (_tick_numba.allocate; call after `load_kernel`
    gave the kernel: ImportError without numba)."""
    return importlib.import_module("attctl.core.compiled._tick_numba").allocate


def law_id(law: str, kinematics: str) -> int | None:
    """The kernel's number for `law` (its ATC_LAW value), None when the compiled tick does not cover it
    (attctl's own laws, `kinematics: euler`)."""
    if kinematics != "paper" or law not in PAPER_LAWS:
        return None
    return LAW_IDS[law]


def kernel_params(law: ScalarBacksteppingLaw, fp: FilterParams) -> np.ndarray:
    """The kernel's parameter vector (layout: the index names of attctl.core.compiled._tick_numba): the law's constants,
    then the setpoint filter's (`filter_coefficients`, as ScalarFilter uses them)."""
    return np.array((*law.constants(), *filter_coefficients(fp)), dtype=float)
