"""Rate limiting of the `state` key: `StateDecimator`, decimation to `state_hz` by the tick's time t.

Decimating on the tick's time (sim time in lockstep), not the wall clock, gives evenly spaced samples
whatever the plant's speed. A sample is due once per period 1/state_hz; due times advance by exactly one
period (with a relative tolerance of 1e-6 of it, so that t = k·dt rounding never skips a sample), and
restart from t when time goes backwards or jumps by more than a period. A NaN time is never due;
state_hz 0 makes every sample due. Pure, and a few hundred ns a call: it runs on the control tick.
"""

from __future__ import annotations

import math


class StateDecimator:
    """Which tick times are due under `state_hz` (module docstring)."""

    def __init__(self, state_hz: float) -> None:
        self.period = 1.0 / state_hz if state_hz > 0 else 0.0
        self._tol = self.period * 1e-6 + 1e-12
        self._due = -math.inf
        self._due_exact = -math.inf
        self._last_t = -math.inf

    def due(self, t: float) -> bool:
        """Whether `take(t)` would accept t; changes nothing (a NaN t reads as due, `take` refuses it)."""
        return not (self.period and self._last_t <= t < self._due)

    def take(self, t: float) -> bool:
        """Whether the sample at t is due; if it is, the next one is due a period later."""
        p = self.period
        if not p:
            return True
        if self._last_t <= t < self._due:
            return False
        if t != t:  # NaN time: nothing sensible to decimate on
            return False
        due = self._due_exact + p
        if t < self._last_t or t >= due:  # time went backwards, or a gap of more than one period
            due = t + p
        self._due_exact = due
        self._due = due - self._tol  # tolerate rounding in t = k·dt
        self._last_t = t
        return True
