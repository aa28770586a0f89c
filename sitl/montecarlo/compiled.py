"""Optional compiled kernels of the Monte Carlo loop (numba; `pip install 'attctl[fast]'`).

The pure numpy stages (control_stages.py, actuation_stages.py, plant_stages.py) are the reference.
These kernels are the same arithmetic —
the same IEEE operations in the same order, per run, with no fast-math and no fused multiply-add —
fused into one loop over the runs of a batch, so that each step's data stays in registers instead of
making ~20 passes over (B, 3) arrays. Only +, −, ×, ÷, |·|, min/max, comparisons and √ (all
correctly rounded, hence identical on any implementation) are compiled; the transcendental
functions (pow, exp, expm1, log) stay numpy calls, whose SIMD implementations a compiled libm
would not reproduce bit for bit. tests/unit/test_montecarlo.py checks that a study gives the same
bits either way.

`KERNELS` is None when numba is not installed or ATTCTL_MONTECARLO_KERNEL=numpy; then the
numpy stages run.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

KERNEL_ENV = "ATTCTL_MONTECARLO_KERNEL"


def _build() -> Any:
    """The compiled kernels (the module sitl.montecarlo._kernels), or None."""
    choice = os.environ.get(KERNEL_ENV, "auto").strip().lower()
    if choice == "numpy":
        return None
    try:
        from sitl.montecarlo import _kernels
    except ImportError:
        if choice == "numba":
            raise ImportError(f"{KERNEL_ENV}=numba but numba is not installed (pip install 'attctl[fast]')") \
                from None
        return None
    return _kernels


KERNELS = _build()


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel on tiny inputs."""
    if KERNELS is None:
        return
    z = np.zeros((1, 3))
    one = np.ones((1, 3))
    KERNELS.paper_rk4(z, z, z, one, z, z, np.zeros(1), False, 1e-3, 1, z.copy(), z.copy())
