"""Fly an attitude step through attctl with MAVSDK-Python (the gRPC wrapper, `pip install "mavsdk<4"`).

Start `attctl sitl` and `attctl run` first; the daemon sends to offboard apps on udp 14540.
Usage: python examples/mavsdk_offboard.py [udpin://127.0.0.1:14540] [GRPC_PORT | HOST:GRPC_PORT]
(the gRPC port for the mavsdk_server this script starts, default 50051; or HOST:PORT of one already running)
"""

import asyncio
import sys

from mavsdk import System
from mavsdk.offboard import Attitude


async def main(address: str) -> None:
    host, _, port = (sys.argv[2] if len(sys.argv) > 2 else "50051").rpartition(":")  # mavsdk_server's gRPC port
    drone = System(mavsdk_server_address=host or None, port=int(port))
    await drone.connect(system_address=address)
    async for state in drone.core.connection_state():
        if state.is_connected:
            break
    print("ATC_LAW =", await drone.param.get_param_float("ATC_LAW"))  # 2 = NFTBSC
    await drone.param.set_param_float("ATC_K1", 2.5)                # live tuning
    await drone.action.arm()
    await drone.offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5))  # roll 10°, thrust 0.5
    await drone.offboard.start()                                       # → OFFBOARD
    for _ in range(40):                                                # keep the stream alive (> 2 Hz)
        await drone.offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5))
        await asyncio.sleep(0.05)
    async for euler in drone.telemetry.attitude_euler():
        print(f"roll {euler.roll_deg:.2f} deg")
        break
    await drone.offboard.stop()                                        # → HOLD (level)
    await drone.action.disarm()


if __name__ == "__main__":
    asyncio.run(asyncio.wait_for(main(sys.argv[1] if len(sys.argv) > 1 else "udpin://127.0.0.1:14540"), 60))
