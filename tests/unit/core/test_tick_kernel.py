"""attctl.core.compiled.tick_kernel: the compiled tick (`controller.kernel: numba`) gives the Python tick's bits.

Two AttitudeControllers, one on the Python tick (the reference) and one on the numba kernel, fly the same
sequences of states and setpoints — every paper law, every mode, armed and disarmed, saturating demands,
non-finite states, exact zeros, parameter changes mid-flight — and every float of every output, the filter's
state and the refusal counters must be identical (repr: −0.0 and NaN included).
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from attctl.config.schema import ConfigError, load_config
from attctl.config.sections import AttctlConfig
from attctl.control.controller import AttitudeController
from attctl.control.setpoint import Setpoint
from attctl.core.compiled import tick_kernel
from attctl.core.laws import AttitudeState
from attctl.core.shaping import SFTBSC_Z_FLOOR
from attctl.params.table import LiveSettings, set_param

numba = pytest.importorskip("numba")
KERNEL = tick_kernel.load_kernel("numba")


def _bits(x: object) -> object:
    """Nested tuples of floats as comparable text: the exact value, the sign of zero, NaN."""
    if isinstance(x, tuple):
        return tuple(_bits(v) for v in x)
    if isinstance(x, float):
        return x.hex() if not math.isnan(x) else "nan"
    return x


def _pair(*sets: str) -> tuple[AttitudeController, AttitudeController, LiveSettings, LiveSettings]:
    cfg = load_config(AttctlConfig, None, list(sets))
    ctls, lives = [], []
    for kernel in (None, KERNEL):
        live = LiveSettings.from_config(cfg)
        ctl = AttitudeController(cfg.airframe.model(), live, cfg.kinematics(),
                                 idle_rotor_speed=cfg.safety.idle_rotor_speed)
        ctl.use_kernel(kernel)
        ctls.append(ctl)
        lives.append(live)
    return ctls[0], ctls[1], lives[0], lives[1]


def _same(py: AttitudeController, nb: AttitudeController, *args: object) -> None:
    a = py.update(*args)  # type: ignore[arg-type]
    b = nb.update(*args)  # type: ignore[arg-type]
    assert _bits(tuple(a)) == _bits(tuple(b)), args
    assert _bits((py.filter.angle, py.filter.rate, py.filter.accel)) == \
        _bits((nb.filter.angle, nb.filter.rate, nb.filter.accel))
    assert py.counters == nb.counters
    assert py.hold_yaw == nb.hold_yaw


def _random_state(rng: np.random.Generator, scale: float) -> AttitudeState:
    ang = tuple(float(v) for v in rng.uniform(-math.pi, math.pi, 3) * min(scale, 1.0))
    rates = tuple(float(v) for v in rng.normal(0.0, scale, 3))
    return AttitudeState(ang, rates)  # type: ignore[arg-type]


def _setpoint(rng: np.random.Generator, k: int) -> Setpoint | None:
    kind = k % 4
    if kind == 0:
        return None
    ff = tuple(float(v) for v in rng.normal(0.0, 3.0, 3))
    thrust = float(rng.uniform(0.0, 1.0)) if kind != 2 else None
    angles = None if kind == 3 else tuple(float(v) for v in rng.uniform(-1.0, 1.0, 3))
    return Setpoint(angles, ff, thrust, 0.0)  # type: ignore[arg-type]


@pytest.mark.parametrize("law", ["cbsc", "sftbsc", "nftbsc"])
def test_random_flights_give_the_python_ticks_bits(law: str) -> None:
    py, nb, _, _ = _pair(f"controller.law={law}")
    assert nb.compiled and not py.compiled
    rng = np.random.default_rng(hash(law) % 2**32)
    modes = ("TRAJECTORY", "HOLD", "OFFBOARD")
    for k in range(3000):
        mode = modes[(k // 250) % 3]
        scale = (0.01, 1.0, 30.0)[k % 3]  # near the reference, ordinary, saturating
        dt = (1e-3, 4e-3, 0.05, 0.0)[(k // 7) % 4]  # 0.05 s: the filter's sub-steps
        armed = k % 97 != 0
        _same(py, nb, k * 1e-3, dt, _random_state(rng, scale), mode, 0.25, _setpoint(rng, k), armed)


@pytest.mark.parametrize("law", ["cbsc", "sftbsc", "nftbsc"])
def test_edge_states_give_the_python_ticks_bits(law: str) -> None:
    py, nb, _, _ = _pair(f"controller.law={law}")
    tiny = SFTBSC_Z_FLOOR / 4
    edges = [(0.0, 0.0, 0.0), (-0.0, 0.0, -0.0), (tiny, -tiny, 5e-324), (math.pi, -math.pi, 3.0),
             (1e-8, -1e-12, 2.5), (math.nan, 0.1, 0.2), (0.1, math.inf, 0.0), (1e300, -1e300, 0.0)]
    for mode in ("TRAJECTORY", "HOLD", "OFFBOARD"):
        for k, ang in enumerate(edges):
            for rates in ((0.0, 0.0, 0.0), (1e6, -1e6, 3.0), (math.nan, 0.0, 0.0), (-0.0, 0.0, 1e-300)):
                sp = Setpoint((0.0, -0.0, math.pi), (0.0, 0.0, 0.0), 1.0, 0.0) if k % 2 else None
                _same(py, nb, 1.0 + k, 1e-3, AttitudeState(ang, rates), mode, 0.0, sp, True)
    assert nb.counters["nonfinite_torque"] > 0  # the non-finite demands were met and refused alike


def test_the_paper_reference_over_long_times_gives_the_python_ticks_bits() -> None:
    py, nb, _, _ = _pair()
    rng = np.random.default_rng(5)
    st = AttitudeState((0.1, -0.2, 0.3), (0.0, 0.5, -0.5))
    times = [0.0, -0.0, 1e-300, math.pi, 1e6, 1e9 + 0.5, *rng.uniform(0.0, 1e5, 2000), *rng.uniform(0.0, 60.0, 2000)]
    for t in times:
        _same(py, nb, float(t), 1e-3, st, "TRAJECTORY", 0.0, None, True)


def test_live_parameter_changes_rebuild_the_kernels_constants() -> None:
    py, nb, lp, _ = _pair()
    st = AttitudeState((0.3, -0.2, 0.5), (0.4, 0.1, -0.3))
    _same(py, nb, 0.0, 1e-3, st, "HOLD", 0.0, None, True)
    live = lp
    for name, value in (("ATC_K1", 4.5), ("ATC_REF_BW", 20.0), ("ATC_K2", 0.7), ("ATC_SMOOTH_L", 0.02),
                        ("ATC_LAW", 3.0), ("ATC_LAW", 1.0)):  # 3: SNFTBSC, a law the kernel does not cover
        live = set_param(live, name, value)
        py.configure(live)
        nb.configure(live)
        assert nb.compiled == (live.law != "snftbsc")
        for k in range(50):
            _same(py, nb, k * 1e-3, 1e-3, st, "HOLD", 0.0, None, True)


def test_what_the_kernel_does_not_cover_keeps_the_python_tick() -> None:
    _, nb, _, _ = _pair("controller.kinematics=euler")
    assert not nb.compiled
    _, nb, _, _ = _pair("controller.law=snftbsc")
    assert not nb.compiled


def test_a_missing_numba_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    from attctl.daemon.service import Daemon

    monkeypatch.setitem(sys.modules, "attctl.core.compiled._tick_numba", None)  # as if numba were not installed
    with pytest.raises(ImportError, match=r"pip install 'attctl\[fast\]'"):
        tick_kernel.load_kernel("numba")
    d = Daemon(load_config(AttctlConfig, None, ["controller.kernel=numba", "telemetry.enabled=false"]))
    with pytest.raises(ConfigError, match="controller.kernel: numba needs numba"):
        d.load_kernel()
    assert tick_kernel.load_kernel("python") is None


def test_kernel_choice_is_checked() -> None:
    assert tick_kernel.load_kernel("python") is None
    with pytest.raises(ValueError, match="controller.kernel 'fortran'"):
        tick_kernel.load_kernel("fortran")
    with pytest.raises(ConfigError, match="controller.kernel"):
        load_config(AttctlConfig, None, ["controller.kernel=fortran"])


def test_the_kernels_constants_are_the_cores() -> None:
    from attctl.core.compiled import _tick_numba

    assert _tick_numba.SFTBSC_Z_FLOOR == SFTBSC_Z_FLOOR
    ids = tuple(tick_kernel.law_id(law, "paper") for law in ("cbsc", "sftbsc", "nftbsc"))
    assert ids == (_tick_numba.LAW_CBSC, _tick_numba.LAW_SFTBSC, _tick_numba.LAW_NFTBSC)
    py, _, _, _ = _pair()
    p = tick_kernel.kernel_params(py.law, py.filter.params)  # type: ignore[arg-type]
    assert p.shape == (_tick_numba.N_PARAMS,) and p.flags.c_contiguous
