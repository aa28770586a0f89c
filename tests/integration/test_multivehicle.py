"""Three vehicles on one host, one Zenoh network: one subscriber sees all three key prefixes.

Default telemetry layout: every daemon is told to listen on the same loopback endpoint; the first
one gets it, the others find it in use and connect to it. A subscriber connecting there sees all.
(Vehicle 1 listens on an OS-chosen port; vehicles 2 and 3 are told to listen where it does.)
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import zenoh
from testkit import Harness, read_state, wait_sim_time, zenoh_endpoint


def test_three_vehicles_one_subscriber(tmp_path: Path, harness: Harness) -> None:
    endpoint = "tcp/127.0.0.1:0"
    procs = []
    states = []
    try:
        for i in (1, 2, 3):
            sitl = harness.sitl("sim.speed=1.0", f"sim.sysid={i}", name=f"sitl{i}")
            procs.append(sitl)
            st = tmp_path / f"state{i}.csv"
            states.append(st)
            procs.append(harness.daemon(sitl, None, f"links.sysid={i}", "mode=TRAJECTORY",
                                        "safety.auto_arm=true", f"record.state_file={st}", "telemetry.enabled=true",
                                        f"telemetry.listen=[{endpoint}]", "telemetry.state_hz=20",
                                        name=f"daemon{i}"))  # ready: its zenoh listener is open
            if i == 1:
                endpoint = zenoh_endpoint(procs[-1])
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        seen: dict[str, int] = {}
        with zenoh.open(conf) as session:
            sub = session.declare_subscriber("attctl/*/state")
            end = time.monotonic() + 20
            while time.monotonic() < end and not (len(seen) == 3 and min(seen.values()) >= 10):
                s = sub.try_recv()
                if s is None:
                    time.sleep(0.01)
                    continue
                key = str(s.key_expr)
                seen[key] = seen.get(key, 0) + 1
                doc = json.loads(s.payload.to_bytes())
                assert key == f"attctl/{key.split('/')[1]}/state" and doc["law"] == "nftbsc"
            sub.undeclare()
        assert set(seen) == {"attctl/1/state", "attctl/2/state", "attctl/3/state"}, seen
        for st in states:
            assert wait_sim_time(st, 4.0, timeout=60)
        for p in procs[1::2]:
            assert p.stop() == 0, p.text()[-1000:]
        for st in states:
            cols = read_state(st)
            t = np.array(cols["t"])
            z1 = np.abs(np.stack([cols["z1_roll"], cols["z1_pitch"], cols["z1_yaw"]], axis=1))
            assert z1[(t > 3.0)].max() < 0.02  # each tracks its own trajectory
    finally:
        for p in procs:
            p.close()
