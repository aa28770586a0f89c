"""attctl.daemon.loop's real-time knobs: the RT-throttling warning for SCHED_FIFO with a spinning loop."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from attctl.daemon.loop import rt_throttle_warning


def test_stock_throttling_with_spin_is_named_with_its_gap() -> None:
    w = rt_throttle_warning(True, "950000\n", "1000000\n")
    assert w is not None and w.startswith("warning: SCHED_FIFO with controller.timing=spin")
    assert "sched_rt_runtime_us 950000 of sched_rt_period_us 1000000" in w
    assert "50 ms of every 1000 ms" in w and "controller.timing=hybrid" in w
    assert "kernel.sched_rt_runtime_us=-1" in w


@pytest.mark.parametrize(("spin", "runtime", "period"), [
    (False, "950000", "1000000"),   # the loop sleeps: the budget is never used up
    (True, "-1", "1000000"),        # throttling off
    (True, "1000000", "1000000"),   # the whole period
    (True, None, "1000000"),        # not Linux / unreadable
    (True, "950000", None),
    (True, "garbage", "1000000"),
    (True, "950000", "0"),
])
def test_no_warning_when_nothing_throttles_a_spinning_loop(spin: bool, runtime: str | None,
                                                           period: str | None) -> None:
    assert rt_throttle_warning(spin, runtime, period) is None


_CHILD = """
import sys
from attctl.daemon.loop import apply_realtime
apply_realtime(int(sys.argv[1]), [], print, spin=sys.argv[2] == "spin", proc_kernel=sys.argv[3])
"""


def _apply_in_child(tmp_path: Path, priority: int, timing: str) -> list[str]:
    # SCHED_FIFO is set on a short-lived child, never on the test process
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(priority), timing, str(tmp_path)],
                          capture_output=True, text=True, timeout=60, check=True)
    return proc.stdout.splitlines()


def _fake_proc(tmp_path: Path, runtime: str) -> None:
    (tmp_path / "sched_rt_runtime_us").write_text(runtime + "\n")
    (tmp_path / "sched_rt_period_us").write_text("1000000\n")


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no SCHED_FIFO on this OS")
def test_apply_realtime_warns_only_when_fifo_took_effect_and_the_loop_spins(tmp_path: Path) -> None:
    _fake_proc(tmp_path, "950000")
    lines = _apply_in_child(tmp_path, 10, "spin")
    if any(line.startswith("warning: cannot set SCHED_FIFO") for line in lines):
        # no privilege here: nothing runs real-time, so nothing is throttled and nothing is claimed
        assert not any("RT throttling" in line for line in lines)
        return
    assert "SCHED_FIFO priority 10" in lines
    assert sum("RT throttling (sched_rt_runtime_us 950000" in line for line in lines) == 1
    assert not any("RT throttling" in line for line in _apply_in_child(tmp_path, 10, "hybrid"))
    _fake_proc(tmp_path, "-1")
    assert not any("RT throttling" in line for line in _apply_in_child(tmp_path, 10, "spin"))
    assert not any("RT throttling" in line for line in _apply_in_child(tmp_path, 0, "spin"))
