"""Read attctl's Zenoh telemetry from your own Python code (the same keys `attctl telemetry` prints).

Usage: python examples/zenoh_subscribe.py [tcp/127.0.0.1:7447] [seconds]
"""

import json
import sys
import time

import zenoh

endpoint = sys.argv[1] if len(sys.argv) > 1 else "tcp/127.0.0.1:7447"
seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 5.0
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(conf) as session:
    sub = session.declare_subscriber("attctl/*/state")
    end, n = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        s = json.loads(sample.payload.to_bytes())
        n += 1
        if n % 20 == 1:
            print(f"{sample.key_expr} t={s['t']:.2f} s mode={s['mode']} z1={[round(z, 4) for z in s['z1']]} rad")
    print(f"{n} state samples")
