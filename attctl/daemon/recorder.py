"""The per-tick state record (CSV), one row per control tick, the file the demo's plots are made from.

Columns: those of the per-tick sample's field table (attctl.control.sample.RecordLayout, with units and
meanings there): t (control clock, s), mode, armed, attitude roll/pitch/yaw (rad), body rates p/q/r
(rad/s), the reference and its rate (rad, rad/s), z1 (rad), z2 (rad/s), the commanded torques
torque_cmd_* and what the rotors realise torque_applied_* (N·m), thrust (N), rotor speeds w1..wn
(rad/s), saturated; with `estimator.kind: ahrs` then roll_truth, pitch_truth, yaw_truth (rad, the ground
truth while roll/pitch/yaw are the AHRS estimate) and estimate_error (rad). Rows are written whole (one write
per row); `flush()` runs at 1 Hz, so a killed daemon leaves a file that parses up to its last complete row.
"""

from __future__ import annotations

from pathlib import Path
from typing import TextIO

from attctl.control.sample import RecordLayout, TickSample


class StateRecorder:
    """Appends one row per TickSample to a CSV file; `open()` creates it and writes the header."""

    def __init__(self, path: str | Path, n_rotors: int = 4, estimator: bool = False) -> None:
        """`estimator`: the attitude estimator's columns too (roll_truth, pitch_truth, yaw_truth, estimate_error)."""
        self.path = Path(path)
        self.layout = RecordLayout(n_rotors, estimator)
        self._row = self.layout.row
        self._f: TextIO | None = None

    def open(self) -> None:
        self._f = open(self.path, "w")  # noqa: SIM115 — kept open for the daemon's lifetime
        self._f.write(self.layout.header() + "\n")

    def write(self, sample: TickSample) -> None:
        """One row of `sample`."""
        assert self._f is not None
        self._f.write(self._row(sample))

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
