"""attctl.demo.recording.RecordTail: following a growing state record written by the daemon's StateRecorder."""

from __future__ import annotations

from pathlib import Path

from attctl.control.commander import Status
from attctl.control.controller import TickOutput
from attctl.control.sample import TickSample
from attctl.core.laws import Reference
from attctl.daemon.recorder import StateRecorder
from attctl.demo.recording import RecordTail


def _values(k: int) -> tuple[float, ...]:
    return tuple(k * 1e-3 + i for i in range(29))


def _sample(t: float, mode: str, armed: bool, v: tuple[float, ...], saturated: bool) -> TickSample:
    """A sample whose 29 numbers, in record order (attitude, rates, ref, ref rate, z1, z2, torque_cmd,
    torque_applied, thrust, rotor speeds), are `v`."""
    out = TickOutput(Reference(v[6:9], v[9:12], (0.0, 0.0, 0.0)), v[12:15], v[15:18], v[18:21], v[21:24], v[24],
                     v[25:29], (0.0,) * 4, saturated)
    return TickSample(t, 0, "nftbsc", Status(mode, mode, armed), v[0:3], v[3:6], out, 0.0)


def test_tail_counts_rows_saturation_arming_and_keeps_the_last_row(tmp_path: Path) -> None:
    path = tmp_path / "state.csv"
    rec = StateRecorder(path)
    rec.open()
    tail = RecordTail(path)
    assert tail.poll() == 0 and tail.sim_time() == 0.0
    for k in range(5):  # disarmed rows first
        rec.write(_sample(k * 1e-3, "TRAJECTORY", False, _values(k), False))
    rec.flush()
    assert tail.poll() == 5 and tail.t0 is None and tail.sim_time() == 0.0
    for k in range(5, 1005):
        rec.write(_sample(k * 1e-3, "TRAJECTORY", True, _values(k), k % 10 == 0))
    rec.flush()
    # a row cut in the middle (the daemon is writing it): not counted until it is whole
    with open(path, "a") as f:
        f.write("1.005,TRAJECTORY,1,0.1")
    assert tail.poll() == 1000
    assert tail.rows == 1005 and tail.sat == 100 and tail.t0 == 0.005
    assert abs(tail.sim_time() - (1.004 - 0.005)) < 1e-12
    assert all(abs(a - b) < 1e-6 for a, b in zip(tail.z1(), (_values(1004)[i] for i in (12, 13, 14)), strict=True))
    with open(path, "a") as f:
        f.write("".join(f",{v:.9g}" for v in _values(1005)[1:]) + ",1\n")
    assert tail.poll() == 1 and tail.rows == 1006 and tail.sat == 101
    assert tail.last is not None and tail.last[0] == "1.005"
    rec.close()


def test_tail_skips_a_malformed_last_row(tmp_path: Path) -> None:
    path = tmp_path / "state.csv"
    rec = StateRecorder(path)
    rec.open()
    for k in range(3):
        rec.write(_sample(k * 1e-3, "HOLD", True, _values(k), False))
    rec.close()
    with open(path, "a") as f:
        f.write("garbage\n")
    tail = RecordTail(path)
    assert tail.poll() == 3 and tail.rows == 3 and tail.last is not None and tail.last[0] == "0.002"
