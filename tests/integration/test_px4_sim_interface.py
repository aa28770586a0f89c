"""PX4's simulator interface: `attctl sitl --set sim.protocol=px4` (a TCP server sending HIL_SENSOR +
HIL_STATE_QUATERNION) and `attctl run --set links.sim=tcp:127.0.0.1:PORT` (connecting as PX4 does), in lockstep.

Real subprocesses, loopback only, ports bound as 0 and read from ready lines, every wait bounded.
"""

from __future__ import annotations

import math
import re
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from testkit import Harness, LateTcpListener, final_stats, read_state, wait_sim_time

from attctl.mavlink.codec import FastDecoder, FastEncoder

pytestmark = pytest.mark.slow


def _px4_sitl(harness: Harness, *sets: str, name: str = "sitl"):
    return harness.sitl("sim.protocol=px4", "sim.speed=max", *sets, name=name)


def _daemon(harness: Harness, port: int, *sets: str):
    """The daemon against tcp:127.0.0.1:port (the harness' UDP sim link replaced)."""
    return harness.daemon(port, None, f"links.sim=tcp:127.0.0.1:{port}", "params.store=false", *sets)


def _wait(cond, timeout: float = 30.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False


def _tilt(cols: dict, i: int) -> float:
    return math.hypot(cols["roll"][i], cols["pitch"][i])


def test_lockstep_hold_levels_on_hil_sensor_time(tmp_path: Path, harness: Harness) -> None:
    """HOLD from a 0.3 rad tilt levels within a few seconds; the tick's t is HIL_SENSOR.time_usec, at the
    simulator's step (4 ms here, as Gazebo's 250 Hz: not the daemon's controller.rate_hz)."""
    state = tmp_path / "state.csv"
    sitl = _px4_sitl(harness, "sim.dt=0.004", "sim.duration=4", "initial.attitude=[0.3,0,0]")
    d = _daemon(harness, sitl.ready["port"], "mode=HOLD", "safety.auto_arm=true", f"record.state_file={state}")
    try:
        assert sitl.wait(60) == 0, sitl.text()[-1500:]
        assert wait_sim_time(state, 3.99, 20)  # (its last complete row: t = 3.992), d.text()[-1500:]
        assert d.stop() == 0, d.text()[-1500:]
        cols = read_state(state)
        t = np.array(cols["t"])
        assert len(t) >= 1000
        np.testing.assert_allclose(np.diff(t), 0.004, atol=1e-9)  # one tick per HIL_SENSOR, at its stamps
        np.testing.assert_allclose(t, 0.004 * np.arange(len(t)), atol=1e-9)
        assert abs(cols["roll"][0] - 0.3) < 1e-6
        i2 = int(np.searchsorted(t, 2.5))
        assert max(_tilt(cols, i) for i in range(i2, len(t))) < 0.02, "did not level within 2.5 s"
        assert all(a == 1.0 for a in cols["armed"])
        # no failsafe while it flew; once the simulator has ended its run, its states stop and a daemon stopped
        # more than safety.lockstep_state_timeout later says "FAILSAFE state_lost" (that is right, not a fault)
        failsafes = [ln for ln in d.text().splitlines() if "FAILSAFE" in ln and "FAILSAFE state_lost" not in ln]
        assert not failsafes, failsafes
        stats = final_stats(d.text())
        assert stats["counters"].get("step_refused", 0) == 0
        assert stats["counters"]["hil_sensor"] >= len(t)
        assert "Sim link: connected to the simulator" in d.text()
    finally:
        d.close()
        sitl.close()


def test_daemon_first_then_restarted_simulator(tmp_path: Path, harness: Harness) -> None:
    """The daemon starts before any simulator listens and connects when one appears; the simulator killed and
    started again: the daemon survives, goes to failsafe, reconnects and flies again."""
    state = tmp_path / "state.csv"
    with LateTcpListener() as port_holder:  # the port exists (refusing) before the simulator does
        d = _daemon(harness, port_holder.port, "mode=HOLD", "safety.auto_arm=true",
                    "safety.lockstep_state_timeout=0.3", f"record.state_file={state}")
        assert d.wait_for("Sim link: connecting to the simulator", 10)
        sitl1 = _px4_sitl(harness, "initial.attitude=[0.3,0,0]", name="sitl1")
        port_holder.forward_to(sitl1.ready["port"])
        assert wait_sim_time(state, 1.0, 30), d.text()[-2000:]
        assert d.wait_for("Sim link: connected to the simulator", 10)
        sitl1.kill()
        assert d.wait_for("Sim link: the simulator went away", 10), d.text()[-2000:]
        assert d.wait_for("FAILSAFE state_lost", 10), d.text()[-2000:]
        assert d.alive()
        rows_before = len(read_state(state)["t"])
        sitl2 = _px4_sitl(harness, "initial.attitude=[0,0.3,0]", name="sitl2")
        port_holder._target = sitl2.ready["port"]  # the relay's connections go to the new simulator
        assert d.wait_for("Failsafe cleared (state_lost)", 20), d.text()[-2000:]

        def flown_again() -> bool:
            t = read_state(state)["t"]
            return len(t) > rows_before + 2500 and t[-1] > 2.4

        assert _wait(flown_again, 30), d.text()[-2000:]
        assert d.alive()
        cols = read_state(state)
        t = np.array(cols["t"])
        j = rows_before + int(np.argmax(t[rows_before:] < 0.01))  # the restarted simulator's first step
        assert abs(cols["pitch"][j] - 0.3) < 1e-3
        assert "Sim time went backwards" in d.text()
        assert _tilt(cols, len(t) - 1) < 0.02, "did not level after the restart"
        assert cols["armed"][-1] == 1.0
        assert d.stop() == 0, d.text()[-2000:]
        sitl2.close()


def test_rates_source_sensor_vs_flu_state(tmp_path: Path, harness: Harness) -> None:
    """HIL_STATE_QUATERNION's rates in FLU (RotorPy's trap: pitch and yaw rate negated): the default
    `links.sim_rates: sensor` takes the FRD gyro and flies; `state` takes the wrong signs (and says so in the
    record: q there runs against dθ/dt)."""
    out = {}
    for source in ("sensor", "state"):
        state = tmp_path / f"state-{source}.csv"
        sitl = _px4_sitl(harness, "sim.state_rates_frame=flu", "sim.duration=3", "initial.attitude=[0,0.3,0]",
                         name=f"sitl-{source}")
        d = _daemon(harness, sitl.ready["port"], "mode=HOLD", "safety.auto_arm=true", f"links.sim_rates={source}",
                    f"record.state_file={state}")
        try:
            assert sitl.wait(60) == 0, sitl.text()[-1500:]
            assert wait_sim_time(state, 2.99, 20), d.text()[-1500:]
            assert d.stop() == 0
            out[source] = read_state(state)
        finally:
            d.close()
            sitl.close()
    for source, cols in out.items():
        t, pitch, q = np.array(cols["t"]), np.array(cols["pitch"]), np.array(cols["q"])
        dpitch = np.gradient(pitch, t)
        n = int(np.searchsorted(t, 0.5))
        corr = float(np.dot(q[:n], dpitch[:n]))
        if source == "sensor":
            assert corr > 0, "the gyro's pitch rate is dθ/dt"
            assert abs(pitch[-1]) < 0.02 and abs(cols["roll"][-1]) < 0.02, "did not level on the gyro's rates"
        else:
            assert corr < 0, "links.sim_rates=state takes HIL_STATE_QUATERNION's (FLU) pitch rate"


class _FakeSimulator:
    """A minimal PX4-interface simulator in the test: listens on port 0, sends the steps it is told to."""

    def __init__(self) -> None:
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.srv.settimeout(20.0)
        self.port = self.srv.getsockname()[1]
        enc = FastEncoder(1, 51)
        self.sensor, self.hsq = enc.packer("hil_sensor"), enc.packer("hil_state_quaternion")
        self.act = FastDecoder("hil_actuator_controls")
        self.conn: socket.socket | None = None
        self.buf = b""

    def accept(self) -> None:
        self.conn, _ = self.srv.accept()
        self.conn.settimeout(10.0)

    def step(self, t_us: int) -> tuple:
        """Send one step stamped t_us; the HIL_ACTUATOR_CONTROLS answering it (time_usec, flags, controls)."""
        assert self.conn is not None
        self.conn.sendall(self.hsq(t_us, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, -1000)
                          + self.sensor(t_us, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 1013.0, 0.0, 0.0, 20.0,
                                        7 | 56 | 448, 0))
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            while len(self.buf) >= 3 and self.buf[0] == 0xFD:
                n = self.buf[1] + 12 + (13 if self.buf[2] & 1 else 0)
                if len(self.buf) < n:
                    break
                frame, self.buf = self.buf[:n], self.buf[n:]
                r = self.act.parse(frame)
                if r is not None:
                    v = r[2]
                    return v[0], v[1], v[2:18]
            self.buf += self.conn.recv(65536)
        raise AssertionError("no HIL_ACTUATOR_CONTROLS")

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
        self.srv.close()


def test_bad_step_refused_with_a_notice(harness: Harness) -> None:
    """A HIL_SENSOR whose step is ≤ 0 or > 100 ms is refused (notice, failsafe, answered idle stamped with its
    own time); the next sane step flies again."""
    sim = _FakeSimulator()
    d = _daemon(harness, sim.port, "mode=HOLD", "safety.auto_arm=true")
    try:
        sim.accept()
        t = 0
        for _ in range(50):
            t_us, flags, controls = sim.step(t)
            assert t_us == t and flags & 1  # lockstep flag, the sensor's stamp echoed
            t += 4000
        assert max(controls[:4]) > 0.1  # armed, hovering thrust
        t += 200_000 - 4000  # a 200 ms step
        t_us, _, controls = sim.step(t)
        assert t_us == t and max(controls[:4]) == 0.0  # refused: idle
        assert d.wait_for(re.compile(r"Sim step 200000 us refused"), 10), d.text()[-1500:]
        assert d.wait_for("FAILSAFE sim_step_refused", 10)
        t_us, _, controls = sim.step(t)  # a zero step
        assert t_us == t and max(controls[:4]) == 0.0
        for _ in range(5):
            t += 4000
            t_us, _, controls = sim.step(t)
        assert max(controls[:4]) > 0.1  # a sane step flies again
        assert d.wait_for("Failsafe cleared (sim_step_refused)", 10)
        assert d.stop() == 0
        assert final_stats(d.text())["counters"]["step_refused"] == 2
    finally:
        d.close()
        sim.close()
