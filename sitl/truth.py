"""The SITL's truth record: what the plant really did, step by step (no sockets).

To a file (`truth.file`, `.csv` or `.npz`, every `truth.decimation`-th step),
one row per integration step k, with the true state at t_k and what was applied
over [t_k, t_k + dt):
  step               k
  t                  sim time t_k, s
  phi theta psi      true Euler ZYX angles, rad (paper model: the state, unwrapped;
                     rigid_body: from the quaternion, in (−π, π])
  p q r              true body rates, rad/s
  qw qx qy qz        true attitude quaternion (body FRD w.r.t. NED)
  u1                 collective thrust from the rotors, N
  u2 u3 u4           rotor torques (eq. 4 forward), N·m
  dx dy dz           external disturbance torque, N·m
  w1 .. wn           rotor speeds applied (mean over the step), rad/s, n rotors in the airframe's order
  c1 .. cn           normalised commands in force (after NaN/clamp handling)
  armed              1 when the command in force was armed, else 0
CSV has this header line; NPZ holds one array per column name.
With `truth.zenoh`, the same rows are also published as JSON objects (one key per
column) on `sitl/<sysid>/truth` every 1/`truth.zenoh_hz` s of sim time.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from sitl.config import SitlConfig


def truth_columns(n_rotors: int = 4) -> tuple[str, ...]:
    """The truth record's columns for an airframe of `n_rotors` rotors."""
    return ("step", "t", "phi", "theta", "psi", "p", "q", "r", "qw", "qx", "qy", "qz",
            "u1", "u2", "u3", "u4", "dx", "dy", "dz", *(f"w{i}" for i in range(1, n_rotors + 1)),
            *(f"c{i}" for i in range(1, n_rotors + 1)), "armed")


#: The columns of a four-rotor airframe's truth record.
TRUTH_COLUMNS = truth_columns(4)


class TruthRecorder:
    """Writes truth rows (`truth_columns(n_rotors)`) to .csv (streamed) or .npz (written at close)."""

    def __init__(self, path: str | Path, n_rotors: int = 4) -> None:
        self.path = Path(path)
        self.columns = truth_columns(n_rotors)
        self.npz = self.path.suffix.lower() == ".npz"
        self.rows: list[tuple] = []
        self._f: TextIO | None = None
        if not self.npz:
            self._f = open(self.path, "w")  # noqa: SIM115 — open for the server's lifetime
            self._f.write(",".join(self.columns) + "\n")

    def write(self, row: tuple) -> None:
        """One row (a tuple in `columns` order)."""
        if self._f is not None:
            self._f.write(",".join(map(repr, row)) + "\n")
        else:
            self.rows.append(row)

    def close(self) -> None:
        """Close the file; an .npz is written here."""
        if self._f is not None:
            self._f.close()
            self._f = None
        elif self.npz:
            arr = np.asarray(self.rows, dtype=float).reshape(-1, len(self.columns))
            np.savez(self.path, **{c: arr[:, i] for i, c in enumerate(self.columns)})
            self.npz = False


class TruthOutput:
    """Where the truth rows go: the file (every `truth.decimation`-th step) and the Zenoh key
    `sitl/<sysid>/truth` (every 1/`truth.zenoh_hz` s of sim time), each when configured.

    The constructor opens the file; `start_telemetry` starts Zenoh (the server calls it once
    its UDP port is bound).
    """

    def __init__(self, cfg: SitlConfig) -> None:
        self.cfg = cfg
        n = cfg.airframe.geometry().n
        self.columns = truth_columns(n)
        self.recorder = TruthRecorder(cfg.truth.file, n) if cfg.truth.file else None
        self.telemetry: Any = None
        self._decimation = cfg.truth.decimation
        self._tm_every = 1
        self.active = self.recorder is not None

    def start_telemetry(self, log: Callable[[str], None]) -> None:
        """Start the Zenoh publisher when `truth.zenoh` (its messages go to `log`)."""
        cfg = self.cfg
        if not cfg.truth.zenoh:
            return
        from attctl.telemetry import Telemetry, TelemetrySettings

        self.telemetry = Telemetry(TelemetrySettings(listen=(), connect=tuple(cfg.truth.zenoh_connect),
                                                     key_prefix=f"sitl/{cfg.sim.sysid}", state_hz=0.0),
                                   log=log).open()  # never raises: a failure is logged, the SITL runs on
        self._tm_every = max(1, int(round(1.0 / (cfg.truth.zenoh_hz * cfg.sim.dt))))
        self.active = True

    def write(self, row: tuple) -> None:
        """One step's row (`columns`; row[0] is the step index k)."""
        if self.recorder is not None and row[0] % self._decimation == 0:
            self.recorder.write(row)
        if self.telemetry is not None and row[0] % self._tm_every == 0:
            self.telemetry.publish("truth", dict(zip(self.columns, (float(v) for v in row), strict=True)))

    def close(self) -> None:
        """Write and close the file (an .npz is written here), then stop Zenoh."""
        if self.recorder is not None:
            self.recorder.close()
        if self.telemetry is not None:
            self.telemetry.close()
