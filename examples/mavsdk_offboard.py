"""Fly an attitude step through attctl with MAVSDK-Python 4.x (the native binding, `pip install mavsdk`).

Start `attctl sitl` and `attctl run` first; the daemon sends to offboard apps on udp 14540.
Usage: python examples/mavsdk_offboard.py [udpin://127.0.0.1:14540 | udpout://HOST:PORT]
"""

import asyncio
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync


async def main(address: str) -> None:
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mavsdk:
        await mavsdk.add_any_connection(address)
        drone = await mavsdk.first_autopilot(timeout_s=20.0)  # the vehicle's heartbeat (MAV_AUTOPILOT_PX4)
        if drone is None:
            raise SystemExit(f"no vehicle on {address}")
        action, offboard = ActionAsync(drone), OffboardAsync(drone)
        param, telemetry = ParamAsync(drone), TelemetryAsync(drone)
        print("ATC_LAW =", await param.get_param_float("ATC_LAW"))  # 2 = NFTBSC
        await param.set_param_float("ATC_K1", 2.5)                 # live tuning
        async for health in telemetry.subscribe_health():           # SYS_STATUS pre-arm bit: vehicle state
            if health.is_armable:                                    # is flowing, arming will be accepted
                break
        await action.arm()
        await offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5))  # roll 10°, thrust 0.5
        await offboard.start()                                       # → OFFBOARD
        for _ in range(40):                                          # keep the stream alive (> 2 Hz)
            await offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5))
            await asyncio.sleep(0.05)
        async for euler in telemetry.subscribe_attitude_euler():
            print(f"roll {euler.roll_deg:.2f} deg")
            break
        await offboard.stop()                                        # → HOLD (level)
        await action.disarm()


if __name__ == "__main__":
    asyncio.run(asyncio.wait_for(main(sys.argv[1] if len(sys.argv) > 1 else "udpin://127.0.0.1:14540"), 60))
