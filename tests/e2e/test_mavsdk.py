"""MAVSDK-Python (gRPC wrapper + its bundled mavsdk_server) driving the daemon as its docs say:
connect, telemetry, parameters, arm, offboard attitude start/stop, disarm."""

from __future__ import annotations

import asyncio
import re
import warnings
from pathlib import Path

import pytest
from testkit import Harness

from attctl import procs

with warnings.catch_warnings():
    warnings.simplefilter("ignore", FutureWarning)
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk import System
    from mavsdk.offboard import Attitude

MAVSDK_SERVER = Path(mavsdk.__file__).parent / "bin" / "mavsdk_server"
GRPC_PORT = re.compile(r"Server set to listen on [\d.]+:(\d+)")


def _mavsdk_server(harness: Harness, d: procs.Child) -> int:
    """The bundled mavsdk_server talking to the daemon's offboard port (udpout: it speaks first and the daemon
    answers whoever talks to it), its gRPC server on an OS-chosen port: the port it reports."""
    srv = harness.group.start("mavsdk_server", [str(MAVSDK_SERVER), "-p", "0",
                                                f"udpout://127.0.0.1:{d.ready['offboard_local_port']}"])
    m = srv.wait_for(GRPC_PORT, 60)
    assert m is not None, srv.text()[-2000:]
    return int(m.group(1))


async def _session(grpc_port: int) -> dict:
    out: dict = {}
    drone = System(mavsdk_server_address="127.0.0.1", port=grpc_port)
    await drone.connect()
    async for st in drone.core.connection_state():
        if st.is_connected:
            break
    out["k1"] = await drone.param.get_param_float("ATC_K1")
    await drone.param.set_param_float("ATC_K1", 2.5)
    out["k1_after"] = await drone.param.get_param_float("ATC_K1")
    await drone.action.arm()
    async for armed in drone.telemetry.armed():
        if armed:
            break
    await drone.offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5))
    await drone.offboard.start()
    for _ in range(60):
        await drone.offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5))
        await asyncio.sleep(0.05)
    async for fm in drone.telemetry.flight_mode():
        out["mode_offboard"] = str(fm)
        break
    async for e in drone.telemetry.attitude_euler():
        out["roll_deg"] = e.roll_deg
        break
    await drone.offboard.stop()
    await asyncio.sleep(1.5)
    async for fm in drone.telemetry.flight_mode():
        out["mode_after"] = str(fm)
        break
    await drone.action.disarm()
    async for armed in drone.telemetry.armed():
        if not armed:
            break
    out["disarmed"] = True
    return out


def test_mavsdk_offboard_attitude(tmp_path: Path, harness: Harness) -> None:
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    d = harness.daemon(sitl, None)
    try:
        out = asyncio.run(asyncio.wait_for(_session(_mavsdk_server(harness, d)), 90))
    finally:
        d.close()
        sitl.close()
    assert out["k1"] == 2.0 and out["k1_after"] == 2.5
    assert out["mode_offboard"] == "OFFBOARD"
    assert abs(out["roll_deg"] - 10.0) < 1.0, out
    assert out["mode_after"] == "HOLD"
    assert out["disarmed"]
    log = d.text()
    assert "Mode OFFBOARD (command)" in log and "Mode HOLD (command)" in log


def test_readme_mavsdk_example_runs(tmp_path: Path, harness: Harness) -> None:
    """examples/mavsdk_offboard.py, the script the README shows, flies against the daemon (here through a
    mavsdk_server started by the test, so that its gRPC port is one it bound and reported)."""
    import subprocess

    from testkit import PY, ROOT

    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    d = harness.daemon(sitl, None)
    try:
        grpc = _mavsdk_server(harness, d)
        out = subprocess.run([PY, str(ROOT / "examples" / "mavsdk_offboard.py"),
                              f"udpout://127.0.0.1:{d.ready['offboard_local_port']}", f"127.0.0.1:{grpc}"],
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
    finally:
        d.close()
        sitl.close()
    assert out.returncode == 0, out.stdout + out.stderr
    assert "ATC_LAW = 2.0" in out.stdout
    roll = float(out.stdout.split("roll ", 1)[1].split(" deg", 1)[0])
    assert abs(roll - 10.0) < 1.0, out.stdout
    assert "examples/mavsdk_offboard.py" in (ROOT / "README.md").read_text()
