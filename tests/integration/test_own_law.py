"""attctl's own law in the daemon: switched live by ATC_LAW = 3, flown against the SITL, and the live
Lyapunov monitor on Zenoh (`state.lyapunov`) and on MAVLink (NAMED_VALUE_FLOAT LYAP_*)."""

from __future__ import annotations

import json
import time

import zenoh
from testkit import Harness, recv, zenoh_endpoint

from attctl.telemetry import zenoh_config_json


def _subscriber(endpoint: str):
    session = zenoh.open(zenoh.Config.from_json5(zenoh_config_json("client", [], [endpoint], False, True)))
    return session, session.declare_subscriber("attctl/1/state")


def test_live_switch_to_snftbsc_and_the_lyapunov_monitor(harness: Harness) -> None:
    sitl = harness.sitl("sim.speed=1.0")
    gcs = harness.gcs()
    daemon = harness.daemon(sitl, gcs, "mode=TRAJECTORY", "safety.auto_arm=true", "controller.law=nftbsc",
                            "telemetry.enabled=true", "telemetry.listen=[tcp/127.0.0.1:0]", "telemetry.state_hz=20",
                            "streams.lyapunov=10")
    session, sub = _subscriber(zenoh_endpoint(daemon))
    try:
        hb = recv(gcs, "HEARTBEAT", timeout=10)
        assert hb is not None
        # the paper's NFTBSC reports its certificate too (the paper's M)
        nv = recv(gcs, "NAMED_VALUE_FLOAT", timeout=10, cond=lambda m: m.name == "LYAP_REG")
        assert nv is not None and abs(nv.value - 0.003535) < 1e-5
        gcs.mav.param_set_send(1, 1, b"ATC_LAW", 3.0, 9)
        pv = recv(gcs, "PARAM_VALUE", timeout=10, cond=lambda m: m.param_id == "ATC_LAW")
        assert pv is not None and pv.param_value == 3.0
        seen_law, inside_at = None, None
        end = time.monotonic() + 40
        while time.monotonic() < end:
            s = sub.try_recv()
            if s is None:
                time.sleep(0.01)
                continue
            doc = json.loads(s.payload.to_bytes())
            if doc["law"] != "snftbsc":
                continue
            if seen_law is None:
                seen_law = doc["t"]
            ly = doc["lyapunov"]
            assert set(ly) == {"V", "V_region", "in_region", "t_entry_s", "T_s_bound"}
            assert abs(ly["V_region"] - 0.0053) < 2e-4  # SNFTBSC's M_ε region
            if all(ly["in_region"]) and doc["t"] - seen_law > 3.0:
                inside_at = doc
                break
        assert seen_law is not None, "no state sample with law snftbsc"
        assert inside_at is not None, "the axes did not all stay inside the Lyapunov region after the switch"
        entry, bound = inside_at["lyapunov"]["t_entry_s"], inside_at["lyapunov"]["T_s_bound"]
        assert entry is not None and all(e is not None and e <= b for e, b in zip(entry, bound, strict=True))
        assert all(abs(z) < 0.02 for z in inside_at["z1"])
        nv = recv(gcs, "NAMED_VALUE_FLOAT", timeout=10, cond=lambda m: m.name == "LYAP_IN" and m.value == 7)
        assert nv is not None  # all three axes in the region, as a ground station sees it
    finally:
        sub.undeclare()
        session.close()
    assert daemon.stop() == 0, daemon.text()[-2000:]
    assert "Lyapunov:" not in daemon.text()  # no axis left the region once inside
