"""The daemon's per-tick state record (CSV) as the demo reads it: followed live while flying
(`RecordTail`) and loaded whole afterwards (`load_record`)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from attctl.control.sample import FIELD
from attctl.core.metrics import CHANNELS

#: Columns read back from the daemon's state record: those of these fields of the per-tick sample's table
#: (attctl.control.sample.FIELDS), and the rotor speeds w1..wn, as many as the record has.
COLUMNS = tuple(c for name in ("t", "armed", "attitude", "ref", "z1", "torque_cmd", "torque_applied",
                               "saturated") for c in FIELD[name].columns)
ROTOR_PREFIX = FIELD["rotor_speed"].columns[0]


@dataclass
class RecordTail:
    """Follows a growing state record: newest row, row count, saturated count, trajectory time."""

    path: Path
    pos: int = 0
    partial: bytes = b""
    idx: dict[str, int] = field(default_factory=dict)
    rows: int = 0
    sat: int = 0
    t0: float | None = None
    last: list[str] | None = None
    first_wall: float | None = None  # monotonic s when the first rows were seen

    def poll(self) -> int:
        """Read what was appended; returns the number of new complete rows."""
        try:
            with open(self.path, "rb") as f:
                f.seek(self.pos)
                data = f.read()
        except OSError:
            return 0
        if not data:
            return 0
        self.pos += len(data)
        data = self.partial + data
        cut = data.rfind(b"\n")
        if cut < 0:
            self.partial = data
            return 0
        body, self.partial = data[:cut + 1], data[cut + 1:]
        if not self.idx:  # the header line
            head, _, body = body.partition(b"\n")
            self.idx = {name: i for i, name in enumerate(head.decode(errors="replace").split(","))}
        if not body:
            return 0
        # Counted on bytes, not split row by row: the demo reads ~10,000 rows per second of a lockstep
        # flight on the cores the daemon and the SITL fly on. Rows are written whole (one write each).
        width = len(self.idx)
        n = body.count(b"\n")
        last = _last_row(body)
        if len(last) != width:  # a malformed row: keep the whole ones only
            body = b"".join(ln + b"\n" for ln in body.splitlines() if len(ln.split(b",")) == width)
            if not body:
                return 0
            n = body.count(b"\n")
            last = _last_row(body)
        self._count(body)
        self.rows += n
        if self.first_wall is None:
            self.first_wall = time.monotonic()
        self.last = last
        return n

    def _count(self, body: bytes) -> None:
        """Saturated rows and the first armed row's time in `body` (whole rows)."""
        width = len(self.idx)
        isat = self.idx.get("saturated", width - 1)
        if isat == width - 1:  # the last column: saturated rows end in ",1\n"
            self.sat += body.count(b",1\n")
        else:
            self.sat += sum(ln.split(b",")[isat] == b"1" for ln in body.splitlines())
        if self.t0 is None:
            ia = self.idx.get("armed", 2)
            for ln in body.splitlines():
                r = ln.split(b",")
                if r[ia] == b"1":
                    self.t0 = float(r[0])
                    break

    def sim_time(self) -> float:
        """Trajectory time of the newest row (s since arming), 0 before arming."""
        if self.last is None or self.t0 is None:
            return 0.0
        return float(self.last[0]) - self.t0

    def z1(self) -> list[float]:
        if self.last is None or not self.idx:
            return [math.nan] * 3
        return [abs(float(self.last[self.idx[f"z1_{ch}"]])) for ch in CHANNELS]


def _last_row(body: bytes) -> list[str]:
    """The fields of the last row of `body` (whole rows, each ending in a newline)."""
    return body[body.rfind(b"\n", 0, len(body) - 1) + 1:].decode(errors="replace").rstrip("\n").split(",")


def load_record(path: Path) -> dict[str, np.ndarray]:
    """The state record as arrays by column name (COLUMNS and the rotor speeds w1..wn), every row; ValueError
    if columns are missing."""
    with open(path) as f:
        header = f.readline().strip().split(",")
    missing = [c for c in (*COLUMNS, f"{ROTOR_PREFIX}1") if c not in header]
    if missing:
        raise ValueError(f"state record {path}: columns missing: {', '.join(missing)}")
    n = 1
    while f"{ROTOR_PREFIX}{n + 1}" in header:
        n += 1
    names = (*COLUMNS, *(f"{ROTOR_PREFIX}{i}" for i in range(1, n + 1)))
    cols = [header.index(c) for c in names]
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=cols, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(names)}


@dataclass
class Flight:
    """What one law's flight produced, per vehicle: the armed part of each record (t from arming, s)
    and the wall seconds it took."""

    law: str
    records: dict[int, dict[str, np.ndarray]]
    wall: dict[int, float]
