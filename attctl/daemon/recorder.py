"""The per-tick state record (CSV), one row per control tick, the file the demo's plots are made from.

Columns (STATE_HEADER): t (control clock, s), mode, armed, attitude roll/pitch/yaw (rad), body rates
p/q/r (rad/s), the reference and its rate (rad, rad/s), z1 (rad), z2 (rad/s), the commanded torques
u2..u4_cmd and what the rotors realise u2..u4 (N·m), thrust (N), rotor speeds w1..w4 (rad/s), saturated.
Rows are written whole (one write per row); `flush()` runs at 1 Hz, so a killed daemon leaves a file
that parses up to its last complete row.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

STATE_HEADER = ",".join(
    ["t", "mode", "armed", "roll", "pitch", "yaw", "p", "q", "r", "ref_roll", "ref_pitch", "ref_yaw",
     "ref_rate_roll", "ref_rate_pitch", "ref_rate_yaw", "z1_roll", "z1_pitch", "z1_yaw", "z2_roll", "z2_pitch",
     "z2_yaw", "u2_cmd", "u3_cmd", "u4_cmd", "u2", "u3", "u4", "thrust", "w1", "w2", "w3", "w4", "saturated"])


#: One row, %-formatted in one go (a third cheaper than joining 29 f-strings; the same text).
_ROW = "%.9g,%s,%d," + ",".join(["%.9g"] * 29) + ",%d\n"


class StateRecorder:
    """Appends STATE_HEADER rows to a CSV file; `open()` creates it and writes the header."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._f: TextIO | None = None

    def open(self) -> None:
        self._f = open(self.path, "w")  # noqa: SIM115 — kept open for the daemon's lifetime
        self._f.write(STATE_HEADER + "\n")

    def write(self, t: float, mode: str, armed: bool, values: Sequence[float], saturated: bool) -> None:
        """One row: t (s), mode, armed, then the 29 numbers of STATE_HEADER from roll to w4, saturated."""
        assert self._f is not None
        self._f.write(_ROW % (t, mode, armed, *values, saturated))

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
