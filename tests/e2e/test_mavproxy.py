"""MAVProxy (the real ground station, from PyPI, headless) against the daemon, driven as a user types.

Installed by `make test` with `pip install --no-deps MAVProxy` (its GUI stack is not needed).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from testkit import PY, Harness

from attctl.params.table import PARAMS

pexpect = pytest.importorskip("pexpect")
MAVPROXY = Path(PY).parent / "mavproxy.py"


@pytest.fixture()
def vehicle(harness: Harness):
    """(the daemon's local GCS port, the daemon): MAVProxy talks to that port and the daemon answers it."""
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    d = harness.daemon(sitl, None, "mode=HOLD")
    yield d.ready["gcs_local_port"], d


def _spawn(tmp_path: Path, port: int):
    if not MAVPROXY.exists() and shutil.which("mavproxy.py") is None:
        pytest.fail("MAVProxy is not installed: `make test` installs it (pip install --no-deps MAVProxy)")
    exe = str(MAVPROXY) if MAVPROXY.exists() else "mavproxy.py"
    # udpout: MAVProxy speaks first (its heartbeat) and the daemon answers whoever talks to it, so no port
    # has to be chosen for MAVProxy to listen on
    c = pexpect.spawn(exe, [f"--master=udpout:127.0.0.1:{port}", "--default-modules=param,mode,arm,link,cmdlong"],
                      encoding="utf-8", timeout=20, cwd=str(tmp_path), env={"PATH": str(Path(PY).parent),
                                                                              "HOME": str(tmp_path)})
    c.logfile_read = open(tmp_path / "mavproxy.out", "w")  # noqa: SIM115
    return c


def _expect_all(c, patterns: list[str]) -> None:
    """Each of `patterns`, in whatever order MAVProxy prints them."""
    todo = list(patterns)
    while todo:
        todo.pop(c.expect(todo))


def test_mavproxy_session(tmp_path: Path, vehicle) -> None:
    port, d = vehicle
    c = _spawn(tmp_path, port)
    try:
        c.expect("Detected vehicle 1:1")
        c.sendline("set param_ftp False")
        c.expect(f"Received {len(PARAMS)} parameters", timeout=30)  # the parameter protocol, as MAVProxy does at start
        c.sendline("param fetch")
        c.expect("Requested parameter list")
        c.sendline("param show ATC_*")
        c.expect(r"ATC_LAW\s+2\.0")
        c.sendline("param set ATC_K1 3")
        c.expect(r"AP: ATC_K1 = 3")
        c.sendline("param show ATC_K1")
        c.expect(r"ATC_K1\s+3\.0")
        c.sendline("param set ATC_K1 -5")
        c.expect(r"AP: ATC_K1: -5 out of range")
        c.sendline("arm throttle")
        c.expect("COMPONENT_ARM_DISARM: ACCEPTED")
        c.sendline("status ATTITUDE")
        c.expect(r"\d+: ATTITUDE \{time_boot_ms : \d+, roll : ")
        # HOLD shown as LOITER: MAVProxy's prompt is the mode's name. It reprints the prompt around its
        # asynchronous output (the arming replies above), so whether "LOITER> " comes right before the status
        # lines is timing (a flake-hunt run saw it come before them); that it was printed is not.
        c.logfile_read.flush()
        assert "LOITER> " in (tmp_path / "mavproxy.out").read_text()
        # A PX4 vehicle: MAVProxy names our modes the PX4 way (HOLD = LOITER, TRAJECTORY = MISSION); its
        # `mode NAME` is broken for PX4 (it hands pymavlink's px4_map tuple to set_mode_px4), so the README
        # switches modes with MAV_CMD_DO_SET_MODE: custom-mode flag 1, PX4 main, sub.
        c.sendline("long DO_SET_MODE 1 4 4")  # TRAJECTORY
        _expect_all(c, ["DO_SET_MODE: ACCEPTED", "Mode MISSION"])
        c.sendline("long DO_SET_MODE 1 4 3")  # HOLD
        _expect_all(c, ["DO_SET_MODE: ACCEPTED", "Mode LOITER"])
        c.sendline("long DO_SET_MODE 1 3 0")  # PX4 POSCTL: not ours
        c.expect("DO_SET_MODE: UNSUPPORTED")
        c.sendline("long DO_SET_MODE 1 6 0")  # OFFBOARD, refused without a setpoint stream
        c.expect("DO_SET_MODE: TEMPORARILY_REJECTED")
        c.sendline("disarm")
        c.expect("COMPONENT_ARM_DISARM: ACCEPTED")
        c.sendline("exit")
    finally:
        c.terminate(force=True)
    log = d.text()
    assert "ATC_K1 = 3" in log and "Mode TRAJECTORY (command)" in log and "Mode HOLD (command)" in log
