"""One control tick's mathematics: reference → law → control allocation → normalised rotor commands.

The allocation is the airframe's (attctl.core.rotor_allocation.ScalarRotorAllocator: PX4's effectiveness of
the rotor list and its sequential desaturation with MC_AIRMODE, failed rotors left out by ATC_ROT_FAIL), for
every airframe, the paper's eq. (4) '+' (preset paper_plus) included; the offline reproduction `attctl paper`
keeps eq. (4)'s own desaturation (attctl.core.allocation).

`AttitudeController` is pure (no sockets, no clock, no logging), the attctl counterpart of
PX4's `AttitudeControl` library: `configure(settings)` pushes changed parameters in once
(PX4's `parameters_updated()`), `reset(state)` restarts the setpoint filter from the
measured attitude (arming, mode changes, failsafe recovery — no reference jump), and
`update(t, dt, state, mode, setpoint, ...)` computes one tick on the scalar forms of
attctl.core (or the compiled twin), the Lyapunov certificate included. Vectors are tuples
of three floats (roll, pitch, yaw): angles rad, rates rad/s, torques [u2, u3, u4] N·m; rotor
speeds (Ω1..Ωn, the airframe's output order) rad/s; controls Ω_i/Ω_max ∈ [0, 1].

References by mode: TRAJECTORY — the paper's section IV references with t = 0 at mode
entry; HOLD — level attitude at the yaw held at entry, through the setpoint filter;
OFFBOARD — the setpoint (attitude, or body rates integrated into the target when the
attitude is ignored) through the setpoint filter, with its rate feed-forward.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from attctl.control.setpoint import Setpoint
from attctl.core.angles import wrap_angle_scalar
from attctl.core.compiled.tick_kernel import compiled_allocator, kernel_params, law_id
from attctl.core.laws import AttitudeState, Law, LawParams, Reference
from attctl.core.lyapunov import LyapunovMonitor, LyapunovSample, bound_M, bound_M_smooth
from attctl.core.model import Airframe
from attctl.core.reference import ScalarFilter, paper_reference_scalar, substeps
from attctl.core.registry import make_law
from attctl.core.rotor_allocation import ScalarRotorAllocator
from attctl.params.table import LiveSettings

Vec3 = tuple[float, float, float]
_ZERO3: Vec3 = (0.0, 0.0, 0.0)
_LEVEL = Reference(_ZERO3, _ZERO3, _ZERO3)


class TickOutput(NamedTuple):
    """One tick's result: the reference flown, z1 (rad), z2 (rad/s), the law's torque demand and what the
    rotors realise (N·m), collective thrust (N), rotor speeds (rad/s) and normalised commands, one per rotor
    in the airframe's output order,
    and whether the allocation gave anything up."""

    ref: Reference = _LEVEL
    z1: Vec3 = _ZERO3
    z2: Vec3 = _ZERO3
    torque_cmd: Vec3 = _ZERO3
    torque: Vec3 = _ZERO3
    thrust: float = 0.0
    rotor_speed: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    controls: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    saturated: bool = False
    lyapunov: LyapunovSample | None = None  # the live certificate, for the laws it applies to


def lyapunov_bounds(law: str, lp: LawParams) -> tuple[float, float, float, float] | None:
    """(M, k1, k2, s) of the live Lyapunov certificate of `law` (eqs. 17–19, Lemma 2): NFTBSC with the paper's
    M, SNFTBSC with its M_ε; None for the laws the analysis does not cover (CBSC, SFTBSC)."""
    if law == "nftbsc":
        return bound_M(lp.k1, lp.s, lp.smoothing_width), lp.k1, lp.k2, lp.s
    if law == "snftbsc":
        return bound_M_smooth(lp.k1, lp.k2, lp.s, lp.smooth_eps), lp.k1, lp.k2, lp.s
    return None


def lyapunov_monitor(s: LiveSettings) -> LyapunovMonitor | None:
    """The live Lyapunov monitor of the law in `s` (`lyapunov_bounds`), None where none applies."""
    b = lyapunov_bounds(s.law, s.law_params())
    return None if b is None else LyapunovMonitor(*b)


class AttitudeController:
    """The per-tick mathematics of the daemon (module docstring). `counters` counts what it refused to emit."""

    def __init__(self, airframe: Airframe, settings: LiveSettings, kinematics: str = "paper",
                 signed_drag: bool = False, idle_rotor_speed: float = 0.0) -> None:
        self.airframe = airframe
        self.kinematics = kinematics
        self.signed_drag = signed_drag
        self.geometry = airframe.rotors
        self.n_rotors = self.geometry.n
        self._zero = (0.0,) * self.n_rotors
        self.allocator = self._make_allocator(settings)
        self._alloc_jit: Callable[..., Any] | None = None
        self._allocate = self.allocator.allocate
        self.thrust_max = airframe.max_thrust
        self.hover_thrust = airframe.hover_thrust
        self.w_max = airframe.rotor_speed_max
        self.idle_rotor_speed = idle_rotor_speed
        self.counters: Counter[str] = Counter()
        self.hold_yaw = 0.0
        self.settings = settings
        self.law: Law = self._make_law(settings)
        self.monitor = lyapunov_monitor(settings)
        self.filter = ScalarFilter(settings.filter_params())
        self._version = settings.version
        self._law_params = settings.law_params()
        self._kernel: Callable[..., Any] | None = None
        self._step: Callable[..., Any] | None = None  # the kernel, when it covers the law
        self._kparams: Any = None
        self._klaw = 0

    def use_kernel(self, kernel: Callable[..., Any] | None) -> None:
        """Tick with the compiled `controller_step` (attctl.core.compiled.tick_kernel.load_kernel: the same bits as the
        Python tick) where it covers the law (the paper's laws, paper kinematics), and with the compiled allocation
        (every airframe and law); None: the Python tick."""
        self._kernel = kernel
        self._alloc_jit = None if kernel is None else compiled_allocator()
        self._bind_allocator()
        self._bind_kernel()

    def _bind_allocator(self) -> None:
        """The allocation's compiled form on this allocator's parameters, when a kernel is in use."""
        if self._alloc_jit is None:
            self._allocate = self.allocator.allocate
            return
        fn, P, out = self._alloc_jit, self.allocator.params(), np.zeros(self.n_rotors)

        def allocate(thrust: float, torque: Sequence[float]) -> tuple[tuple[float, ...], float, Vec3, bool]:
            u1, tx, ty, tz, sat = fn(P, thrust, torque[0], torque[1], torque[2], out)
            return tuple(out.tolist()), u1, (tx, ty, tz), sat

        self._allocate = allocate

    @property
    def compiled(self) -> bool:
        """Whether the compiled tick runs (`use_kernel` given one and the law is one it covers)."""
        return self._step is not None

    def _bind_kernel(self) -> None:
        lid = law_id(self.settings.law, self.kinematics)
        if self._kernel is None or lid is None:
            self._step = None
            return
        self._klaw = lid
        self._kparams = kernel_params(self.law, self.filter.params)  # type: ignore[arg-type]
        self._step = self._kernel

    def _make_allocator(self, s: LiveSettings) -> ScalarRotorAllocator:
        af = self.airframe
        return ScalarRotorAllocator(self.geometry, af.rotor_speed_min, af.rotor_speed_max, airmode=s.airmode,
                                    failed=s.failed_rotors)

    def _make_law(self, s: LiveSettings) -> Law:
        return make_law(s.law, s.law_params(), self.airframe, scalar=True, kinematics=self.kinematics,
                        signed_drag=self.signed_drag)

    def configure(self, settings: LiveSettings) -> None:
        """Apply changed parameters, each consumer only when what it uses changed (a no-op when
        `settings.version` is the one applied): a new law (ATC_LAW) is built afresh, with a new Lyapunov
        monitor; new gains go into the running law and monitor (`set_params`, `set_bounds`), which keep
        their state (SNFTBSC's disturbance estimate, the entry times); new filter limits go into the
        running setpoint filter. Stream rates, timeouts and tilt limits are not the controller's."""
        if settings.version == self._version:
            return
        old, self.settings, self._version = self.settings, settings, settings.version
        if (settings.airmode, settings.failed_mask) != (old.airmode, old.failed_mask):
            self.allocator = self._make_allocator(settings)  # stateless: safe in flight
            self._bind_allocator()
        lp = settings.law_params()
        if settings.law != old.law:
            self.law = self._make_law(settings)
            self.monitor = lyapunov_monitor(settings)
        elif lp != self._law_params:
            self.law.set_params(lp)
            b = lyapunov_bounds(settings.law, lp)
            if self.monitor is not None and b is not None:
                self.monitor.set_bounds(*b)
        else:
            self._law_params = lp
            if settings.filter_params() == old.filter_params():
                return
        self._law_params = lp
        self.filter.params = settings.filter_params()
        self._bind_kernel()

    def reset(self, angles: Vec3, rates: Vec3) -> None:
        """Restart the setpoint filter at the measured attitude (rad) and rates (rad/s, clipped to the
        reference rate limit) and hold the current yaw; the law forgets its internal state."""
        lim = self.settings.ref_rate_limit
        self.filter.params = self.settings.filter_params()
        self.filter.reset(angles, tuple(min(max(r, -lim), lim) for r in rates))
        self.hold_yaw = float(angles[2])
        self.law.reset()
        if self.monitor is not None:
            self.monitor.reset()

    def reference(self, t: float, dt: float, mode: str, mode_entry_t: float, setpoint: Setpoint | None) -> Reference:
        """The reference of `mode` at control time t (s), dt (s) since the last tick."""
        if mode == "TRAJECTORY":
            return paper_reference_scalar(t - mode_entry_t)
        target, ff = self._filter_target(dt, mode, setpoint)
        return self.filter.update(dt, target, ff)

    def _filter_target(self, dt: float, mode: str, setpoint: Setpoint | None) -> tuple[Vec3, Vec3 | None]:
        """The setpoint filter's target (rad) and rate feed-forward (rad/s, None = 0) in HOLD / OFFBOARD."""
        if mode == "HOLD" or setpoint is None:
            return (0.0, 0.0, self.hold_yaw), None
        ff = setpoint.rate_ff
        if setpoint.angles is None:  # rate-only setpoint: integrate the commanded rates into the target
            a = self.filter.angle
            return (wrap_angle_scalar(a[0] + ff[0] * dt), wrap_angle_scalar(a[1] + ff[1] * dt),
                    wrap_angle_scalar(a[2] + ff[2] * dt)), ff
        return setpoint.angles, ff

    def update(self, t: float, dt: float, state: AttitudeState, mode: str, mode_entry_t: float,
               setpoint: Setpoint | None, armed: bool) -> TickOutput:
        """One tick with a valid vehicle state: reference, law (eqs. 9–16), control allocation (the airframe's
        rotors, PX4's sequential desaturation: attctl.core.rotor_allocation) and, for the laws the analysis
        covers, the live Lyapunov certificate (eqs. 17–19, Lemma 2).

        Disarmed: the law still runs (telemetry shows what it would do) but the rotors get 0 and the
        filter follows the measured attitude, so arming starts without a jump."""
        if self._step is not None:
            ref, z1, z2, u = self._law_compiled(dt, state, mode, mode_entry_t, setpoint, t)
        else:
            ref = self.reference(t, dt, mode, mode_entry_t, setpoint)
            u, z1, z2 = self.law.step(t, state, ref)
            if not (math.isfinite(u[0]) and math.isfinite(u[1]) and math.isfinite(u[2])):
                self.counters["nonfinite_torque"] += 1
                u = _ZERO3
        m = self.monitor
        if not armed:
            self.reset(state.angles, state.rates)  # the monitor too: it certifies from here
            zero = self._zero
            ly = None if m is None else m.update(t, z1, z2)
            return TickOutput(ref, z1, z2, u, _ZERO3, 0.0, zero, zero, False, ly)
        w, u1, tau, sat = self._allocate(self._thrust(mode, setpoint), u)
        wm = self.w_max
        c = tuple([x / wm for x in w])
        for x in c:
            if not (0.0 <= x <= 1.0):  # NaN fails too
                self.counters["nonfinite_output"] += 1  # never emitted
                c = self._zero
                break
        return TickOutput(ref, z1, z2, u, tau, u1, w, c, sat, None if m is None else m.update(t, z1, z2))

    def _thrust(self, mode: str, setpoint: Setpoint | None) -> float:
        """Collective thrust demand (N): the offboard setpoint's, else hover."""
        if mode == "OFFBOARD" and setpoint is not None and setpoint.thrust is not None:
            return setpoint.thrust * self.thrust_max
        return self.hover_thrust

    def _law_compiled(self, dt: float, state: AttitudeState, mode: str, mode_entry_t: float,
                      setpoint: Setpoint | None, t: float) -> tuple[Reference, Vec3, Vec3, Vec3]:
        """Reference and law in one call of the compiled kernel (attctl.core.compiled._tick_numba.controller_step):
        (reference, z1 rad, z2 rad/s, torque demand N·m), the filter's state advanced."""
        f = self.filter
        if mode == "TRAJECTORY":  # the kernel evaluates the paper's reference at x0
            filt, n, h = False, 1, 0.0
            x0 = t - mode_entry_t
            x1 = x2 = x3 = x4 = x5 = x6 = x7 = x8 = g0 = g1 = g2 = g3 = g4 = g5 = 0.0
        else:
            filt = True
            n = substeps(f.params.bandwidth, dt)
            h = dt / n
            (x0, x1, x2), (x3, x4, x5), (x6, x7, x8) = f.angle, f.rate, f.accel
            (g0, g1, g2), ff = self._filter_target(dt, mode, setpoint)
            g3, g4, g5 = (0.0, 0.0, 0.0) if ff is None else ff
        (a0, a1, a2), (p, q, r) = state
        ref_t, z1, z2, u, flags = self._step(  # type: ignore[misc]
            self._kparams, self._klaw, filt, n, h, x0, x1, x2, x3, x4, x5, x6, x7, x8, g0, g1, g2, g3, g4, g5,
            a0, a1, a2, p, q, r)
        if filt:
            f.angle, f.rate, f.accel = ref_t
        if flags & 1:
            self.counters["nonfinite_torque"] += 1
        return Reference(*ref_t), z1, z2, u

    def idle(self, last: TickOutput, armed: bool) -> TickOutput:
        """Outputs without a usable vehicle state (failsafe, no state yet): rotors at the configured idle
        speed when armed, else 0; the last reference and errors are kept for the record."""
        idle = self.idle_rotor_speed if armed else 0.0
        c = min(1.0, idle / self.w_max)
        n = self.n_rotors
        return last._replace(torque=_ZERO3, thrust=0.0, rotor_speed=(idle,) * n, controls=(c,) * n,
                             saturated=False, lyapunov=None)

    def zero_output(self) -> TickOutput:
        """The output before any tick: everything 0, one rotor speed and command per rotor."""
        return TickOutput(rotor_speed=self._zero, controls=self._zero)
