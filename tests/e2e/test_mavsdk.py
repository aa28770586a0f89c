"""MAVSDK-Python (gRPC wrapper + its bundled mavsdk_server) driving the daemon as its docs say:
connect, telemetry, parameters, arm, offboard attitude start/stop, disarm."""

from __future__ import annotations

import asyncio
import sys
import warnings
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "integration"))
from daemon_harness import free_tcp_port, free_udp_port, start_daemon, start_sitl  # noqa: E402

with warnings.catch_warnings():
    warnings.simplefilter("ignore", FutureWarning)
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk import System  # noqa: E402
    from mavsdk.offboard import Attitude  # noqa: E402


async def _session(port: int, grpc_port: int) -> dict:
    out: dict = {}
    drone = System(port=grpc_port)
    await drone.connect(system_address=f"udpin://127.0.0.1:{port}")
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


def test_mavsdk_offboard_attitude(tmp_path: Path) -> None:
    sim_port, off_port = free_udp_port(), free_udp_port()
    sitl = start_sitl(tmp_path, sim_port, "sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    d = start_daemon(tmp_path, sim_port, free_udp_port(), f"links.offboard=udpout:127.0.0.1:{off_port}")
    try:
        out = asyncio.run(asyncio.wait_for(_session(off_port, free_tcp_port()), 90))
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


def test_readme_mavsdk_example_runs(tmp_path: Path) -> None:
    """examples/mavsdk_offboard.py, the script the README shows, flies against the daemon."""
    import subprocess

    from daemon_harness import PY, ROOT

    sim_port, off_port = free_udp_port(), free_udp_port()
    sitl = start_sitl(tmp_path, sim_port, "sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    d = start_daemon(tmp_path, sim_port, free_udp_port(), f"links.offboard=udpout:127.0.0.1:{off_port}")
    try:
        out = subprocess.run([PY, str(ROOT / "examples" / "mavsdk_offboard.py"), f"udpin://127.0.0.1:{off_port}",
                              str(free_tcp_port())], capture_output=True, text=True, timeout=120, cwd=ROOT)
    finally:
        d.close()
        sitl.close()
    assert out.returncode == 0, out.stdout + out.stderr
    assert "ATC_LAW = 2.0" in out.stdout
    roll = float(out.stdout.split("roll ", 1)[1].split(" deg", 1)[0])
    assert abs(roll - 10.0) < 1.0, out.stdout
    assert "examples/mavsdk_offboard.py" in (ROOT / "README.md").read_text()
