"""The shaping functions of the paper's laws, φ(z), φ′(z) and sig(z)^a (eqs. 11, 15, 24, 25), array and scalar forms.

    CBSC   φ(z) = z                            ψ(z) = z
    SFTBSC φ(z) = sig(z)^a                     ψ(z) = sig(z)^a
    NFTBSC φ(z) = sig(z)^a (1 − e^{−(z/l)²})   ψ(z) = sig(z)^a

z in rad, a = 2s − 1 a ratio of odd positive integers in (0, 1), l (rad) the NFTBSC smoothing
width; sig(z)^a = sign(z)·|z|^a, the real odd root. φ is the virtual control's shaping (eq. 11), φ′
its derivative in α̇ (never differenced), ψ the rate error's (eqs. 16, 24, 25). The laws that use
them are attctl.core.laws; both forms are checked pairwise by tests/unit/test_twins.py.
"""

from __future__ import annotations

import math

import numpy as np

#: The paper's three laws (the registry of every law, attctl's own included, is attctl.core.registry).
PAPER_LAWS = ("cbsc", "sftbsc", "nftbsc")

#: |z1| (rad) below which SFTBSC's φ′ is evaluated at this floor. φ′ = a|z|^(a−1)
#: is infinite at z = 0 exactly; the floor keeps the output finite (the
#: singularity is still visible: at 1e-15 rad, φ′ ≈ 1e12).
SFTBSC_Z_FLOOR = 1e-15


# ---------------------------------------------------------------------------
# sig powers and the shaping functions φ, φ′ (eqs. 11, 15)
# ---------------------------------------------------------------------------


def sig(z: np.ndarray, a: float) -> np.ndarray:
    """sig(z)^a = sign(z)·|z|^a, the real odd root for a = odd/odd."""
    z = np.asarray(z, dtype=float)
    if z.ndim == 0:
        return np.sign(z) * np.abs(z) ** a
    out = np.abs(z)
    np.power(out, a, out=out)  # (a is odd/odd in (0, 1): never one of numpy's special exponents)
    out *= np.sign(z)
    return out


def sig_scalar(z: float, a: float) -> float:
    """`sig` on a float (NaN stays NaN, sig(0) = 0)."""
    if z > 0.0:
        return z**a
    if z < 0.0:
        return -((-z) ** a)
    return z * 0.0  # 0 → 0, NaN → NaN (np.sign semantics)


def _pow_neg(x: float, e: float) -> float:
    """x**e for x > 0 and e < 0, +inf instead of OverflowError (numpy semantics)."""
    try:
        return x**e
    except OverflowError:
        return math.inf


def shaping(law: str, z: np.ndarray, a: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """The virtual-control shaping φ(z) and its derivative φ′(z) for `law`.

    z in rad; returns (φ, φ′) (new arrays; for cbsc φ is z itself). NFTBSC's φ′ is 0 at z = 0 (its limit).
    Written with in-place updates of its own temporaries (fewer passes over a Monte Carlo batch); the
    operations and their order are those of the formulas, so the values are the same bits.
    """
    if law == "cbsc":
        return z, np.ones_like(z)
    if law not in ("sftbsc", "nftbsc"):
        raise KeyError(f"unknown law {law!r}; choose one of {', '.join(PAPER_LAWS)}")
    z = np.asarray(z, dtype=float)
    if z.ndim == 0:  # the in-place forms need arrays: as a 1-vector
        phi, dphi = shaping(law, z.reshape(1), a, width)
        return phi.reshape(()), dphi.reshape(())
    absz = np.abs(z)
    if law == "sftbsc":
        phi = absz**a
        phi *= np.sign(z)  # sig(z)^a
        dphi = np.maximum(absz, SFTBSC_Z_FLOOR, out=absz)
        np.power(dphi, a - 1.0, out=dphi)
        dphi *= a  # a·max(|z|, floor)^(a−1)
        return phi, dphi
    with np.errstate(over="ignore", invalid="ignore"):
        x = np.divide(z, width)
        np.square(x, out=x)  # (z/l)²; may overflow to inf for a tiny l: then gate = 1, e^{−x} = 0
        ex = np.negative(x)
        gate = np.expm1(ex)
        np.negative(gate, out=gate)  # 1 − e^{−(z/l)²}, accurate for small z
        np.exp(ex, out=ex)
        phi = np.sign(z)
        phi *= absz**a
        phi *= gate  # sig(z)^a (1 − e^{−x})
        nz = absz > 0.0
        all_nz = bool(nz.all())
        safe = absz if all_nz else np.where(nz, absz, 1.0)
        # φ′ = |z|^(a−1) [a (1 − e^{−x}) + 2x e^{−x}], x = (z/l)²; the second term is
        # sig(z)^a (2z/l²) e^{−x} written without 1/l² (which overflows for a tiny l).
        if x.max() < math.inf:  # every x finite (x >= 0; NaN fails)
            xe = np.multiply(x, ex, out=x)
        else:
            xe = np.where(np.isfinite(x), x * ex, 0.0)
        dphi = safe ** (a - 1.0)
        gate *= a
        xe *= 2.0
        gate += xe
        dphi *= gate
        # Non-finite only when |z| is so small that |z|^(a−1) overflows: φ′ → 0 there.
        ok = np.isfinite(dphi)
        if not (all_nz and ok.all()):
            np.copyto(dphi, 0.0, where=~(nz & ok))
    return phi, dphi


def _shape_cbsc(z: float, a: float, width: float) -> tuple[float, float]:
    return z, 1.0


def _shape_sftbsc(z: float, a: float, width: float) -> tuple[float, float]:
    """φ(z) = sig(z)^a, φ′(z) = a·max(|z|, floor)^(a−1)."""
    absz = abs(z)
    if z > 0.0:
        phi = absz**a
    elif z < 0.0:
        phi = -(absz**a)
    else:
        phi = z * 0.0
    zf = absz if not absz < SFTBSC_Z_FLOOR else SFTBSC_Z_FLOOR  # np.maximum: NaN propagates
    return phi, a * _pow_neg(zf, a - 1.0)


def _shape_nftbsc(z: float, a: float, width: float) -> tuple[float, float]:
    """φ(z) = sig(z)^a (1 − e^{−(z/l)²}); φ′ = |z|^(a−1) [a (1 − e^{−x}) + 2x e^{−x}], φ′(0) = 0."""
    zw = z / width
    x = zw * zw  # may be inf (tiny l): gate = 1, e^{−x} = 0
    gate = -math.expm1(-x)
    ex = math.exp(-x)
    absz = abs(z)
    pa = absz**a
    if z > 0.0:
        phi = pa * gate
    elif z < 0.0:
        phi = -pa * gate
    else:
        phi = z * 0.0 * gate
    if not absz > 0.0:  # z = 0 (or NaN): the limit 0
        return phi, 0.0
    xe = x * ex if math.isfinite(x) else 0.0
    dphi = _pow_neg(absz, a - 1.0) * (a * gate + 2.0 * xe)
    return phi, (dphi if math.isfinite(dphi) else 0.0)


#: (φ(z), φ′(z)) of each paper law on a float, by name (the scalar laws look theirs up once).
SCALAR_SHAPES = {"cbsc": _shape_cbsc, "sftbsc": _shape_sftbsc, "nftbsc": _shape_nftbsc}


def shaping_scalar(law: str, z: float, a: float, width: float) -> tuple[float, float]:
    """`shaping` on a float: (φ(z), φ′(z))."""
    try:
        fn = SCALAR_SHAPES[law]
    except KeyError:
        raise KeyError(f"unknown law {law!r}; choose one of {', '.join(PAPER_LAWS)}") from None
    return fn(z, a, width)
