"""The daemon's per-tick state record (CSV) as the demo reads it: followed live while flying
(`RecordTail`) and loaded whole afterwards (`load_record`)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from attctl.core.metrics import CHANNELS

#: Columns read back from the daemon's state record (attctl.service.STATE_HEADER).
COLUMNS = ("t", "armed", "roll", "pitch", "yaw", "ref_roll", "ref_pitch", "ref_yaw", "z1_roll", "z1_pitch",
           "z1_yaw", "u2_cmd", "u3_cmd", "u4_cmd", "u2", "u3", "u4", "w1", "w2", "w3", "w4", "saturated")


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
        lines = body.decode(errors="replace").splitlines()
        if not self.idx and lines:
            self.idx = {name: i for i, name in enumerate(lines[0].split(","))}
            lines = lines[1:]
        width = len(self.idx)
        new = [r for r in (ln.split(",") for ln in lines if ln) if len(r) == width]  # whole rows only
        if not new:
            return 0
        ia, isat = self.idx.get("armed", 2), self.idx.get("saturated", -1)
        if self.t0 is None:
            for r in new:
                if r[ia] == "1":
                    self.t0 = float(r[0])
                    break
        self.rows += len(new)
        self.sat += sum(r[isat] == "1" for r in new)
        if self.first_wall is None:
            self.first_wall = time.monotonic()
        self.last = new[-1]
        return len(new)

    def sim_time(self) -> float:
        """Trajectory time of the newest row (s since arming), 0 before arming."""
        if self.last is None or self.t0 is None:
            return 0.0
        return float(self.last[0]) - self.t0

    def z1(self) -> list[float]:
        if self.last is None or not self.idx:
            return [math.nan] * 3
        return [abs(float(self.last[self.idx[f"z1_{ch}"]])) for ch in CHANNELS]


def load_record(path: Path) -> dict[str, np.ndarray]:
    """The state record as arrays by column name (COLUMNS), every row; ValueError if columns are missing."""
    with open(path) as f:
        header = f.readline().strip().split(",")
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise ValueError(f"state record {path}: columns missing: {', '.join(missing)}")
    cols = [header.index(c) for c in COLUMNS]
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=cols, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(COLUMNS)}


@dataclass
class Flight:
    """What one law's flight produced, per vehicle: the armed part of each record (t from arming, s)
    and the wall seconds it took."""

    law: str
    records: dict[int, dict[str, np.ndarray]]
    wall: dict[int, float]
