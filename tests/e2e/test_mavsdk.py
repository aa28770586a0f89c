"""MAVSDK-Python 4.x (the native binding, `pip install mavsdk`) driving the daemon as its docs say:
connect, telemetry (incl. attitude_quaternion, which needs ATTITUDE_QUATERNION), parameters, arm,
offboard attitude start/stop, disarm, and a request for a mode that is not ours (PX4 POSCTL).

MAVSDK-Python 4.x has no MAVLink 2 signing API (neither Configuration nor any plugin sets a key), so
there is no signed MAVSDK session here; signing is tested with pymavlink (tests/integration/test_conformance.py).
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from testkit import Harness

from attctl.params.table import PARAMS

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.manual_control import ManualControlAsync, ManualControlError  # noqa: E402
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402


async def _first(gen):
    async for x in gen:
        return x


async def _until(gen, cond):
    async for x in gen:
        if cond(x):
            return x


async def _session(port: int) -> dict:
    """MAVSDK on udpout to the daemon's offboard port: it speaks first, the daemon answers whoever talks to it."""
    out: dict = {}
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        drone = await sdk.first_autopilot(timeout_s=30.0)
        assert drone is not None, "MAVSDK found no autopilot"
        out["autopilot"] = int(await drone.autopilot_type())
        action, offboard = ActionAsync(drone), OffboardAsync(drone)
        param, tel = ParamAsync(drone), TelemetryAsync(drone)
        out["k1"] = await param.get_param_float("ATC_K1")
        await param.set_param_float("ATC_K1", 2.5)
        out["k1_after"] = await param.get_param_float("ATC_K1")
        every = await param.get_all_params()  # PARAM_REQUEST_LIST: PX4's _HASH_CHECK first, which MAVSDK skips
        out["all_names"] = [p.name for p in every.float_params] + [p.name for p in every.int_params]
        q = await asyncio.wait_for(_first(tel.subscribe_attitude_quaternion()), 10)
        out["quat_norm"] = q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z
        out["mode_start"] = await asyncio.wait_for(_first(tel.subscribe_flight_mode()), 10)
        # SYS_STATUS's pre-arm bit: healthy once the vehicle state flows (arming would be accepted)
        await asyncio.wait_for(_until(tel.subscribe_health(), lambda h: h.is_armable), 15)
        await action.arm()
        await asyncio.wait_for(_until(tel.subscribe_armed(), bool), 10)
        try:  # PX4 POSCTL (3, 0) is not ours: refused (it used to start the trajectory)
            await ManualControlAsync(drone).start_position_control()
            out["posctl"] = "accepted"
        except ManualControlError as exc:
            out["posctl"] = str(exc)
        out["mode_after_posctl"] = await asyncio.wait_for(_first(tel.subscribe_flight_mode()), 10)
        await offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5))
        await offboard.start()
        for _ in range(60):
            await offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5))
            await asyncio.sleep(0.05)
        out["mode_offboard"] = await asyncio.wait_for(_first(tel.subscribe_flight_mode()), 10)
        out["roll_deg"] = (await asyncio.wait_for(_first(tel.subscribe_attitude_euler()), 10)).roll_deg
        await offboard.stop()
        out["mode_after"] = await asyncio.wait_for(_until(tel.subscribe_flight_mode(),
                                                          lambda m: m != FlightMode.OFFBOARD), 10)
        await action.disarm()
        await asyncio.wait_for(_until(tel.subscribe_armed(), lambda a: not a), 10)
        out["disarmed"] = True
    return out


def test_mavsdk_offboard_attitude(tmp_path: Path, harness: Harness) -> None:
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    d = harness.daemon(sitl, None)
    try:
        out = asyncio.run(asyncio.wait_for(_session(d.ready["offboard_local_port"]), 90))
    finally:
        d.close()
        sitl.close()
    assert out["autopilot"] == Autopilot.PX4, out  # MAV_AUTOPILOT_PX4: MAVSDK treats us as PX4
    assert out["posctl"] != "accepted" and out["mode_after_posctl"] == FlightMode.HOLD, out
    assert out["k1"] == 2.0 and out["k1_after"] == 2.5
    assert sorted(out["all_names"]) == sorted(p.name for p in PARAMS), out["all_names"]
    assert abs(out["quat_norm"] - 1.0) < 1e-3, out  # ATTITUDE_QUATERNION reaches attitude_quaternion()
    assert out["mode_start"] == FlightMode.HOLD, out
    assert out["mode_offboard"] == FlightMode.OFFBOARD, out
    assert abs(out["roll_deg"] - 10.0) < 1.0, out
    assert out["mode_after"] == FlightMode.HOLD, out
    assert out["disarmed"]
    log = d.text()
    assert "Mode OFFBOARD (command)" in log and "Mode HOLD (command)" in log


def test_readme_mavsdk_example_runs(tmp_path: Path, harness: Harness) -> None:
    """examples/mavsdk_offboard.py, the script the README shows, flies against the daemon."""
    import subprocess

    from testkit import PY, ROOT

    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    d = harness.daemon(sitl, None)
    try:
        out = subprocess.run([PY, str(ROOT / "examples" / "mavsdk_offboard.py"),
                              f"udpout://127.0.0.1:{d.ready['offboard_local_port']}"],
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
    finally:
        d.close()
        sitl.close()
    assert out.returncode == 0, out.stdout + out.stderr
    assert "ATC_LAW = 2.0" in out.stdout
    roll = float(out.stdout.split("roll ", 1)[1].split(" deg", 1)[0])
    assert abs(roll - 10.0) < 1.0, out.stdout
    assert "examples/mavsdk_offboard.py" in (ROOT / "README.md").read_text()
