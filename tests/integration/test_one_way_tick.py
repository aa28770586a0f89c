"""The daemon's tick as a plant sees it: exactly one HIL_ACTUATOR_CONTROLS per vehicle state, failsafes included.

A plant written here (a UDP socket and pymavlink's encoder, no SITL) drives a real `attctl run` in lockstep
with states of its choosing — regular 1 ms steps, a run of 2 ms steps (the sim_step_mismatch failsafe), states
out of the valid range (refused: the state_rejected failsafe), regular steps again — and waits for the answer
to each before sending the next. Datagrams from one socket arrive in order on loopback, so a second answer to
a state arrives before the answer to the next one: counting answers per time stamp sees every duplicate.
"""

from __future__ import annotations

import os
import socket
import time
from collections import Counter

os.environ.setdefault("MAVLINK20", "1")
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from testkit import Harness, recv

from attctl import procs

ANSWER_TIMEOUT = 10.0  # s: generous, a loaded machine


class Plant:
    """Sends ATTITUDE + HIL_STATE_QUATERNION datagrams (as the SITL does) and reads the daemon's controls."""

    def __init__(self, sock: socket.socket, daemon_port: int) -> None:
        self.sock = sock
        self.addr = ("127.0.0.1", daemon_port)
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True
        self.answers: Counter[int] = Counter()

    def send_state(self, t_us: int, rates: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        att = mavlink2.MAVLink_attitude_message(t_us // 1000, 0.02, -0.01, 0.1, *rates)
        hsq = mavlink2.MAVLink_hil_state_quaternion_message(
            t_us, [0.9987, 0.0101, -0.0049, 0.0499], *rates, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        self.sock.sendto(bytes(att.pack(self.mav)) + bytes(hsq.pack(self.mav)), self.addr)

    def wait_answer(self, t_us: int) -> bool:
        """Read controls until one answers t_us (counting every answer by stamp); False after ANSWER_TIMEOUT s
        (the daemon's heartbeats keep arriving meanwhile: the bound is on the whole wait)."""
        deadline = time.monotonic() + ANSWER_TIMEOUT
        while (left := deadline - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                return False
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                    self.answers[m.time_usec] += 1
                    if m.time_usec == t_us:
                        return True
        return False


def test_one_command_per_state_through_mismatch_and_refused_states(harness: Harness) -> None:
    sock = harness.udp_socket()
    d = harness.daemon(procs.port_of(sock), None, "mode=HOLD", "safety.auto_arm=true")
    plant = Plant(sock, d.ready["sim_local_port"])
    # the daemon's hello heartbeats come first; the first state is answered once it is there
    regular = [k * 1000 for k in range(6)]
    mismatch = [7000, 9000, 11000, 13000]  # 2 ms steps: the third trips sim_step_mismatch
    back = [14000, 15000, 16000]
    refused = [17000, 18000, 19000]  # |p| = 80 rad/s, beyond safety.max_rate (50 rad/s)
    recovered = [20000, 21000, 22000]
    for t_us in regular + mismatch + back:
        plant.send_state(t_us)
        assert plant.wait_answer(t_us), f"no answer to the state at {t_us} us; {d.text()[-2000:]}"
    for t_us in refused:
        plant.send_state(t_us, rates=(80.0, 0.0, 0.0))
        assert plant.wait_answer(t_us), (f"the refused state at {t_us} us was not answered (the plant would "
                                         f"wait for ever); {d.text()[-2000:]}")
    for t_us in recovered:
        plant.send_state(t_us)
        assert plant.wait_answer(t_us), f"no answer to the state at {t_us} us; {d.text()[-2000:]}"
    twice = {t: n for t, n in plant.answers.items() if n != 1}
    assert not twice, f"stamps answered more than once: {twice}"
    assert set(plant.answers) == set(regular + mismatch + back + refused + recovered)
    assert d.stop() == 0
    text = d.text()
    assert "FAILSAFE sim_step_mismatch" in text and "FAILSAFE state_rejected" in text, text[-3000:]
    assert text.count("Failsafe cleared") >= 2, text[-3000:]


@pytest.mark.parametrize("speed", ["0.5", "max"])
def test_lockstep_timestamps_follow_sim_time(harness: Harness, speed: str) -> None:
    """In lockstep the daemon's clock is the simulator's: ATTITUDE's time_boot_ms is the sim time of the tick it
    reports, whatever the plant's speed against the wall clock (on main it followed the wall clock: with the
    plant at 0.5× real time, time_boot_ms advanced 1.6–2.5 ms per sim ms)."""
    sitl = harness.sitl(f"sim.speed={speed}", "sim.duration=1.5")
    gcs = harness.gcs()
    d = harness.daemon(sitl, gcs, "mode=HOLD", "safety.auto_arm=true")
    stamps = []
    end = time.monotonic() + 60
    while sitl.alive() and time.monotonic() < end:
        m = recv(gcs, "ATTITUDE", timeout=0.5)
        if m is not None:
            stamps.append(m.time_boot_ms)
    assert sitl.wait(10) == 0, sitl.text()[-1500:]
    assert len(stamps) > 5, stamps
    assert max(stamps) <= 1500 + 2, (max(stamps), d.text()[-1500:])  # never ahead of the plant's clock
    assert max(stamps) >= 1000, stamps[-5:]
    assert stamps == sorted(stamps)
