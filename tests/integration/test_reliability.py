"""Reliability suite: the daemon attacked the way the real world will (issue 7, item 3).

Real subprocesses (`python -m sitl`, `python -m attctl run`), real UDP sockets on 127.0.0.1, a real
zenoh peer on an OS-chosen loopback tcp port; every wait is bounded, every process killed in `finally`.

- fuzzing the daemon's GCS, offboard and sim ports while it flies (random bytes, truncated and
  bit-flipped MAVLink 2 packets, valid packets with hostile values);
- a flood of valid-but-useless GCS traffic while flying in real time (overruns and lateness printed);
- faults: SITL SIGKILLed mid-flight and restarted (tlog and state record intact up to the fault), GCS
  gone silent, zenoh peer vanished, port in use at start-up, corrupted configs.

The pure core's property-based tests are in tests/unit/test_properties.py.
"""

from __future__ import annotations

import math
import os
import re
import socket
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np
from testkit import (
    PY,
    ROOT,
    Harness,
    final_stats,
    main_mode,
    open_zenoh_listener,
    read_csv_columns,
    read_state,
    recv,
    reopen_zenoh_listener,
    sim_time,
    sitl_counters,
    wait_sim_time,
)

from attctl import procs
from attctl.params.table import PARAMS

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
ARMED = 128
HOLD, OFFBOARD, TRAJECTORY = (4, 3), (6, 0), (4, 4)
NAN, INF = float("nan"), float("inf")
#: Float values no input may turn into an accepted setpoint, state or parameter.
HOSTILE = (NAN, INF, -INF, 1e38, -1e38, 3.0e38)
PARAM_NAMES = tuple(p.name for p in PARAMS)


# ---------------------------------------------------------------------------------- packet factory
class Packets:
    """MAVLink 2 packets built with pymavlink, as a GCS (255/190) or a vehicle (1/1) would send them."""

    def __init__(self, seed: int, src_system: int = 255, src_component: int = 190) -> None:
        self.rng = np.random.default_rng(seed)
        self.mav = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)

    def pack(self, msg) -> bytes:
        return bytes(msg.pack(self.mav))

    def pick(self, seq):
        return seq[int(self.rng.integers(len(seq)))]

    def hostile(self) -> float:
        return float(self.pick(HOSTILE))

    # --- valid, harmless packets (to be truncated / bit-flipped)
    def valid_gcs(self) -> bytes:
        r, m = self.rng, self.mav
        kind = int(r.integers(6))
        if kind == 0:
            msg = m.set_attitude_target_encode(1, 1, 1, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5)
        elif kind == 1:
            msg = m.command_long_encode(1, 1, MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        elif kind == 2:
            msg = m.param_set_encode(1, 1, b"ATC_K1", 2.0, 9)
        elif kind == 3:
            msg = m.heartbeat_encode(6, 8, 0, 0, 4)
        elif kind == 4:
            msg = m.param_request_read_encode(1, 1, b"ATC_K2", -1)
        else:
            msg = m.attitude_encode(int(r.integers(1 << 31)), 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)
        return self.pack(msg)

    def valid_sim(self) -> bytes:
        r, m = self.rng, self.mav
        t_ms = int(r.integers(1 << 30))
        att = m.attitude_encode(t_ms, 0.1, -0.1, 0.2, 0.0, 0.0, 0.0)
        hsq = m.hil_state_quaternion_encode(t_ms * 1000, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                            0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        return self.pack(att) if r.random() < 0.5 else self.pack(hsq)  # one message: no valid part survives

    @staticmethod
    def truncate(rng, pkt: bytes) -> bytes:
        return pkt[:int(rng.integers(1, len(pkt)))]

    @staticmethod
    def bitflip(rng, pkt: bytes) -> bytes:
        """1–3 distinct bits flipped (the CRC catches them; a flipped message id may decode as an
        unknown message, which is ignored and counted)."""
        b = bytearray(pkt)
        for bit in rng.choice(len(b) * 8, size=int(rng.integers(1, 4)), replace=False):
            b[int(bit) // 8] ^= 1 << (int(bit) % 8)
        return bytes(b)

    # --- valid packets with hostile values: every one must be refused
    def hostile_gcs(self) -> tuple[str, bytes]:
        """(expected refusal counter, packet)."""
        r, m, h = self.rng, self.mav, self.hostile
        kind = int(r.integers(9))
        if kind == 0:  # non-finite / huge / zero / non-unit quaternion
            q = self.pick(([h(), 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0],
                           [1.0, h(), 0.0, 0.0], [1.0, 0.0, 0.0, 1e-3 + 1.0]))
            return "setpoint_rejected", self.pack(m.set_attitude_target_encode(0, 1, 1, 0, q, 0.0, 0.0, 0.0, 0.5))
        if kind == 1:  # hostile body rates or thrust
            rates = [0.0, 0.0, 0.0]
            thrust = 0.5
            if r.random() < 0.5:
                rates[int(r.integers(3))] = h()
            else:
                thrust = self.pick((NAN, INF, -INF, 1e38, -0.5, 1.5))
            return "setpoint_rejected", self.pack(m.set_attitude_target_encode(0, 1, 1, 0, [1.0, 0.0, 0.0, 0.0],
                                                                               *rates, thrust))
        if kind == 2:  # type_mask ignoring everything (the largest uint8), tilt beyond the limit
            if r.random() < 0.5:
                msg = m.set_attitude_target_encode(0, 1, 1, 255, [h(), h(), h(), h()], h(), h(), h(), h())
            else:  # tilt beyond the limit: clamped (taken) and counted, as PX4 limits it
                phi = float(r.uniform(1.6, 3.1))
                msg = m.set_attitude_target_encode(0, 1, 1, 7, [math.cos(phi / 2), math.sin(phi / 2), 0.0, 0.0],
                                                   0.0, 0.0, 0.0, 0.5)
                return "setpoint_tilt_clamped", self.pack(msg)
            return "setpoint_rejected", self.pack(msg)
        if kind == 3:  # other vehicle / other component
            ts, tc = self.pick(((2, 1), (255, 1), (1, 2), (1, 250), (42, 0)))
            sub = int(r.integers(3))
            if sub == 0:
                msg = m.set_attitude_target_encode(0, ts, tc, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5)
            elif sub == 1:
                msg = m.command_long_encode(ts, tc, MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
            else:
                msg = m.param_set_encode(ts, tc, b"ATC_K1", 500.0, 9)
            return "wrong_target", self.pack(msg)
        if kind == 4:  # parameter writes out of range / non-finite / unknown
            if r.random() < 0.85:
                name = self.pick(PARAM_NAMES).encode()
                value = self.pick((NAN, INF, -INF, 1e38, -1e38, -1.0, 1e6))
            else:
                name = bytes(r.integers(33, 127, int(r.integers(1, 17))).astype(np.uint8))
                if name.decode() in PARAM_NAMES:
                    name = b"NO_SUCH_PARAM"
                value = 1.0
            return "param_refused", self.pack(m.param_set_encode(1, 1, name, value, 9))
        if kind == 5:  # arm/disarm with a hostile param1 (neither 0 nor 1): denied
            return "ack_denied", self.pack(m.command_long_encode(1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, h(),
                                                                 h(), h(), h(), h(), h(), h()))
        if kind == 6:  # mode change to non-finite / unknown main-sub numbers (param1 valid)
            p2, p3 = self.pick(((h(), 0.0), (6.0 + 250.0, 0.0), (4.0, h()), (4.0, 9.0), (h(), h())))
            # valid PX4 numbers of a mode that is not ours (AUTO.PRECLAND) are UNSUPPORTED, the rest DENIED
            kind_ack = "ack_other" if (p2, p3) == (4.0, 9.0) else "ack_denied"
            return kind_ack, self.pack(m.command_long_encode(1, 1, MAV_CMD_DO_SET_MODE, 0, 1.0, p2, p3,
                                                             h(), h(), h(), h()))
        if kind == 7:  # message interval / request of unknown or non-finite ids; unknown commands
            sub = int(r.integers(3))
            if sub == 0:
                msg = m.command_long_encode(1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, self.pick((NAN, INF, 1e38, 9999.0)),
                                            1000.0, 0, 0, 0, 0, 0)
            elif sub == 1:
                msg = m.command_long_encode(1, 1, MAV_CMD_REQUEST_MESSAGE, 0, self.pick((NAN, INF, -1.0, 1e38)),
                                            0, 0, 0, 0, 0, 0)
            else:
                msg = m.command_long_encode(1, 1, int(r.integers(20000, 65535)), 0, h(), h(), h(), h(), h(), h(), h())
            return "ack_other", self.pack(msg)
        # kind 8: parameter reads of unknown names / hostile indices, SET_MODE to unknown modes
        if r.random() < 0.5:
            idx = int(self.pick((-1, len(PARAMS), 200, 32767, -32768)))  # -1 reads by (unknown) name; past the end
            msg = m.param_request_read_encode(1, 1, b"NOPE_" + bytes([65 + int(r.integers(26))]), idx)
            return "param_unknown", self.pack(msg)
        return "set_mode_unknown", self.pack(m.set_mode_encode(1, 1, int(self.pick((7, 99, 255, 0xFFFFFFFF,
                                                                                      (9 << 16) | (9 << 24))))))

    def hostile_sim(self) -> bytes:
        """ATTITUDE / HIL_STATE_QUATERNION with at least one hostile field: must be refused (state_rejected)."""
        r, m, h = self.rng, self.mav, self.hostile
        t_ms = int(r.integers(1 << 30))
        if r.random() < 0.5:
            vals = [0.1, -0.1, 0.2, 0.0, 0.0, 0.0]
            i = int(r.integers(6))
            vals[i] = self.pick((h(), 4.0, -4.0)) if i < 3 else self.pick((h(), 51.0, -1e4))
            att = m.attitude_encode(t_ms, *vals)
            if r.random() < 0.5:
                return self.pack(att)
            hsq = m.hil_state_quaternion_encode(t_ms * 1000, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                                0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            return self.pack(att) + self.pack(hsq)  # the ATTITUDE is used (and refused)
        q = self.pick(([0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [h(), 0.0, 0.0, 0.0], [0.7, 0.7, 0.7, 0.0],
                       [1.0, 0.0, 0.0, 0.0]))
        rates = [0.0, 0.0, 0.0]
        if q == [1.0, 0.0, 0.0, 0.0]:
            rates[int(r.integers(3))] = self.pick((h(), 60.0))
        hsq = m.hil_state_quaternion_encode(t_ms * 1000, q, *rates, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        return self.pack(hsq)


def _drain(sock: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65535))
        except (BlockingIOError, InterruptedError):
            return out


def _replies(mav: mavlink2.MAVLink, datagrams: list[bytes], controls: list[float], acks: Counter) -> None:
    """Collect controls[0..3] of every HIL_ACTUATOR_CONTROLS and the result of every COMMAND_ACK."""
    for d in datagrams:
        try:
            msgs = mav.parse_buffer(d) or []
        except Exception:
            continue
        for msg in msgs:
            if msg.get_type() == "HIL_ACTUATOR_CONTROLS":
                controls.extend(msg.controls[:4])
            elif msg.get_type() == "COMMAND_ACK":
                acks[msg.result] += 1


# ---------------------------------------------------------------------------------- fuzzing
def test_fuzz_gcs_offboard_and_sim_ports_while_flying(tmp_path: Path, harness: Harness) -> None:
    """Tens of thousands of hostile datagrams on the GCS, offboard and sim ports of a flying daemon
    (lockstep, SITL at max speed, TRAJECTORY, armed): it keeps ticking, every actuator command is
    finite and in [0, 1], it counts what it refused, the parameters are unchanged, it exits 0."""
    state, truth = tmp_path / "state.csv", tmp_path / "truth.csv"
    sitl = harness.sitl("sim.speed=max", f"truth.file={truth}", "truth.decimation=1")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=TRAJECTORY", "safety.auto_arm=true",
                       f"record.state_file={state}")
    fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fuzz.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)  # the daemon's replies and streams
    fuzz.bind(("127.0.0.1", 0))
    fuzz.setblocking(False)
    sent: Counter[str] = Counter()
    expect: Counter[str] = Counter()
    seen_controls: list[float] = []
    try:
        assert recv(m, "HEARTBEAT", 15, lambda h: h.system_status == 4 and h.base_mode & ARMED) is not None, \
            d.text()[-2000:]
        gcs_local, off_local = d.ready["gcs_local_port"], d.ready["offboard_local_port"]
        sim_local = d.ready["sim_local_port"]
        targets = {"gcs": ("127.0.0.1", gcs_local), "off": ("127.0.0.1", off_local),
                   "sim": ("127.0.0.1", sim_local)}
        assert wait_sim_time(state, 0.5, 20)
        t_before = sim_time(state)
        pk = Packets(seed=7)
        rng = pk.rng
        rx = mavlink2.MAVLink(None)
        rx.robust_parsing = True
        acks: Counter[int] = Counter()
        n_rounds = 80
        t_sim0, t_fuzz0 = sim_time(state), time.monotonic()
        for _ in range(n_rounds):  # one round = 500 datagrams, then a short pause: the daemon drains them
            for _ in range(500):
                u = rng.random()
                link = "sim" if rng.random() < 0.35 else ("gcs" if rng.random() < 0.75 else "off")
                if u < 0.25:
                    data, kind = rng.bytes(int(rng.integers(1, 300))), "random"
                elif u < 0.45:
                    base = pk.valid_sim() if link == "sim" else pk.valid_gcs()
                    data, kind = pk.truncate(rng, base), "truncated"
                elif u < 0.65:
                    base = pk.valid_sim() if link == "sim" else pk.valid_gcs()
                    data, kind = pk.bitflip(rng, base), "bitflip"
                else:
                    if link == "sim":
                        data, kind = pk.hostile_sim(), "hostile"
                        expect["sim_state_rejected"] += 1
                    else:
                        why, data = pk.hostile_gcs()
                        kind = "hostile"
                        expect[why] += 1
                if kind != "hostile":
                    expect[f"{'sim' if link == 'sim' else 'gcs'}_malformed"] += 1
                sent[f"{link}:{kind}"] += 1
                fuzz.sendto(data, targets[link])
                if sum(sent.values()) % 100 == 0:
                    _replies(rx, _drain(fuzz), seen_controls, acks)
            # pace by the daemon's answers: wait (bounded) until every command sent so far was acknowledged,
            # so that the kernel does not drop datagrams the daemon had no time to read (the GCS and
            # offboard sockets are read in order; the sim socket is read first on every loop turn)
            n_cmd = expect["ack_denied"] + expect["ack_other"]
            end = time.monotonic() + 3.0
            while True:
                time.sleep(0.01)
                _replies(rx, _drain(fuzz), seen_controls, acks)
                if sum(acks.values()) >= n_cmd or time.monotonic() > end:
                    break
        time.sleep(0.3)
        _replies(rx, _drain(fuzz), seen_controls, acks)
        t_fuzz = time.monotonic() - t_fuzz0
        total = sum(sent.values())
        print(f"\nfuzzed {total} datagrams in {t_fuzz:.1f} s wall ({total / t_fuzz:.0f}/s; sim time advanced "
              f"{sim_time(state) - t_sim0:.2f} s meanwhile): " + ", ".join(f"{k}={v}" for k, v in sorted(sent.items())))
        print(f"expected refusals: {dict(expect)}; COMMAND_ACK results seen by the fuzzer: {dict(acks)}")
        # every hostile command was answered, none accepted (2 = DENIED, 3 = UNSUPPORTED)
        n_cmd = expect["ack_denied"] + expect["ack_other"]
        assert acks.get(0, 0) == 0, acks
        assert sum(acks.values()) >= 0.99 * n_cmd, (acks, n_cmd)
        assert acks.get(2, 0) >= 0.99 * expect["ack_denied"], acks
        # still flying: armed, ACTIVE, TRAJECTORY, ticking
        while m.recv_match(blocking=False) is not None:
            pass
        hb = recv(m, "HEARTBEAT", 3, lambda h: h.system_status == 4)
        assert hb is not None and hb.base_mode & ARMED and main_mode(hb) == TRAJECTORY, hb
        t_now = sim_time(state)
        assert wait_sim_time(state, t_now + 0.5, 20), "the daemon stopped ticking after the fuzz"
        assert t_now > t_before
        # parameters unchanged (every hostile write refused)
        m.mav.param_request_list_send(1, 1)
        params: dict[str, float] = {}
        end = time.monotonic() + 5
        while len(params) < len(PARAM_NAMES) and time.monotonic() < end:
            p = recv(m, "PARAM_VALUE", 1)
            if p is not None:
                params[p.param_id] = p.param_value
        assert params.get("ATC_LAW") == 2.0 and params.get("ATC_K1") == 2.0 and params.get("ATC_MAX_TILT") > 0.1, \
            params
        assert d.stop() == 0, d.text()[-2000:]
        stats = final_stats(d.text())
        c = stats["counters"]
        print(f"daemon: ticks={stats['ticks']} counters={c}")
        assert d.returncode == 0
        assert c.get("gcs_handler_errors", 0) == 0, c
        assert c.get("nonfinite_output", 0) == 0 and c.get("nonfinite_torque", 0) == 0, c
        # the refused traffic is accounted for (paced: at most a few dropped by the kernel)
        # (a damaged packet whose message id became unknown decodes as UNKNOWN_n without a CRC check, as
        # pymavlink does; the daemon counts it as ignored; random bytes can hold more than one)
        bad, ign, n = c.get("gcs_malformed", 0), c.get("gcs_ignored", 0), expect["gcs_malformed"]
        assert 0.85 * n <= bad <= n and 0.99 * n <= bad + ign <= 1.02 * n, (c, expect)
        assert c.get("step_mismatch", 0) == 0 and c.get("state_repeats", 0) == 0, c  # lockstep undisturbed
        # everything sent to the sim port by a stranger (not the SITL) is refused before it is parsed;
        # the parsing of hostile vehicle state itself is fuzzed in test_hostile_vehicle_state_refused
        n_sim = expect["sim_malformed"] + expect["sim_state_rejected"]
        assert 0.99 * n_sim <= c.get("sim_foreign", 0) <= n_sim, (c, expect)
        assert c.get("state_rejected", 0) == 0 and c.get("sim_malformed", 0) == 0, c
        assert 0.99 * expect["setpoint_rejected"] <= c.get("setpoint_rejected", 0) <= expect["setpoint_rejected"]
        assert 0.99 * expect["wrong_target"] <= c.get("wrong_target", 0) <= expect["wrong_target"]
        assert 0.99 * expect["param_refused"] <= c.get("param_refused", 0) <= expect["param_refused"]
        assert 0.99 * expect["param_unknown"] <= c.get("param_unknown", 0) <= expect["param_unknown"]
        # no hostile setpoint was taken, but those clamped to the tilt limit
        assert 0.99 * expect["setpoint_tilt_clamped"] <= c.get("setpoint_tilt_clamped", 0) \
            == c.get("setpoints", 0) <= expect["setpoint_tilt_clamped"], c
        # the actuator commands: in the state record, seen by the fuzzer (a sim peer) and applied by the SITL
        cols = read_state(state)
        w = np.array([cols[k] for k in ("w1", "w2", "w3", "w4")])
        u = np.array([cols[f"torque_applied_{ax}"] for ax in ("roll", "pitch", "yaw")])
        assert np.isfinite(w).all() and np.isfinite(u).all()
        assert (w >= 0).all() and (w <= 400.0).all()
        assert all(v == 1.0 for v in cols["armed"][-1000:])
        assert seen_controls == []  # actuator commands go to the vehicle only, never to a stranger
        assert sitl.stop() == 0
        sc = sitl_counters(sitl.text())
        print(f"sitl: {sc}")
        assert sc["nonfinite_controls"] == 0 and sc["out_of_range_controls"] == 0, sc
        tr = read_csv_columns(truth)
        cmd = np.array([tr[k] for k in ("c1", "c2", "c3", "c4")])
        assert cmd.shape[1] >= stats["ticks"] * 0.9
        assert np.isfinite(cmd).all() and (cmd >= 0).all() and (cmd <= 1).all()
        assert total >= 20000
    finally:
        fuzz.close()
        m.close()
        d.close()
        sitl.close()


def test_set_mode_nonfinite_param1_gets_denied_ack(tmp_path: Path, harness: Harness) -> None:
    """A MAV_CMD_DO_SET_MODE whose param1 (base mode) is NaN or ±Inf must be answered DENIED like any
    other bad command, not crash the handler (which then sends no COMMAND_ACK at all)."""
    m = harness.gcs()
    d = harness.daemon(procs.port_of(harness.udp_socket()), m, "mode=HOLD")  # no vehicle: a silent sim port
    try:
        assert m.wait_heartbeat(timeout=15), d.text()[-1500:]
        results = []
        for p1 in (NAN, INF, -INF):
            m.mav.command_long_send(1, 1, MAV_CMD_DO_SET_MODE, 0, p1, 4, 3, 0, 0, 0, 0)
            ack = recv(m, "COMMAND_ACK", 1, lambda a: a.command == MAV_CMD_DO_SET_MODE)
            results.append(None if ack is None else ack.result)
        assert d.stop() == 0
        c = final_stats(d.text())["counters"]
        print(f"\nDO_SET_MODE acks for param1 NaN/+Inf/-Inf: {results}; counters {c}")
        assert c.get("gcs_handler_errors", 0) == 0, c
        assert results == [2, 2, 2], results  # MAV_RESULT_DENIED
    finally:
        m.close()
        d.close()


def test_spoofed_vehicle_state_from_a_stranger_is_refused(tmp_path: Path, harness: Harness) -> None:
    """Valid-looking vehicle state sent to the daemon's sim port by another local process (not the SITL
    the daemon talks to) must be refused and counted, and must not disturb the flight."""
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=HOLD", "safety.auto_arm=true")
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind(("127.0.0.1", 0))
    try:
        assert recv(m, "HEARTBEAT", 15, lambda h: h.system_status == 4) is not None, d.text()[-2000:]
        target = ("127.0.0.1", d.ready["sim_local_port"])
        pk = Packets(seed=5, src_system=1, src_component=1)
        for i in range(100):  # level, at rest, finite: only the sender and the time stamps are wrong
            t_ms = 10_000_000 + 7 * i
            spoof.sendto(pk.pack(pk.mav.attitude_encode(t_ms, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0))
                         + pk.pack(pk.mav.hil_state_quaternion_encode(t_ms * 1000, _q_roll(0.5), 0.0, 0.0, 0.0,
                                                                       0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)), target)
            time.sleep(0.005)
        time.sleep(0.3)
        while m.recv_match(blocking=False) is not None:
            pass
        hb = recv(m, "HEARTBEAT", 3)
        assert d.stop() == 0
        text = d.text()
        print(f"\nafter 100 spoofed states: heartbeat status {None if hb is None else hb.system_status}; "
              f"counters {final_stats(text)['counters']}")
        assert "FAILSAFE" not in text and "went backwards" not in text, text[-1500:]
        assert hb is not None and hb.system_status == 4
    finally:
        spoof.close()
        m.close()
        d.close()
        sitl.close()


def _q_roll(phi: float) -> list[float]:
    return [math.cos(phi / 2), math.sin(phi / 2), 0.0, 0.0]


# ---------------------------------------------------------------------------------- flood
def test_flood_of_useless_gcs_traffic_realtime(tmp_path: Path, harness: Harness) -> None:
    """Valid-but-useless traffic (HEARTBEAT, PARAM_REQUEST_READ of unknown names, REQUEST_DATA_STREAM)
    flooding the GCS and offboard ports of a real-time 250 Hz daemon: still flying (armed, ACTIVE,
    HOLD level, no failsafe), ticks ≈ rate × time; overruns and lateness printed."""
    rate, duration = 250.0, 9.0
    state = tmp_path / "state.csv"
    sitl = harness.sitl("sim.mode=realtime", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "controller.lockstep=false", f"controller.rate_hz={rate:g}",
                       "mode=HOLD", "safety.auto_arm=true", f"record.state_file={state}",
                       extra=["--duration", f"{duration:g}"])
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flood.bind(("127.0.0.1", 0))
    flood.setblocking(False)
    try:
        assert recv(m, "HEARTBEAT", 15, lambda h: h.system_status == 4 and h.base_mode & ARMED) is not None, \
            d.text()[-2000:]
        gcs_local, off_local = d.ready["gcs_local_port"], d.ready["offboard_local_port"]
        pk = Packets(seed=11)
        mav = pk.mav
        pkts = [pk.pack(mav.heartbeat_encode(6, 8, 0, 0, 4)),
                pk.pack(mav.request_data_stream_encode(1, 1, 0, 50, 1)),
                pk.pack(mav.request_data_stream_encode(1, 1, 10, 200, 1))]
        pkts += [pk.pack(mav.param_request_read_encode(1, 1, f"NO_SUCH_{i:05d}".encode(), -1)) for i in range(50)]
        sent = Counter()
        t0 = time.monotonic()
        t_end = t0 + 3.0
        i = 0
        offered = 5000.0  # datagrams/s (50× a busy serial GCS link; bench/soak.py --flood-rate goes higher)
        while time.monotonic() < t_end:
            if i > offered * (time.monotonic() - t0):
                time.sleep(0.002)
                continue
            for _ in range(50):
                p = pkts[i % len(pkts)]
                kind = "heartbeat" if i % len(pkts) == 0 else ("request_data_stream" if i % len(pkts) < 3
                                                               else "param_request_read")
                flood.sendto(p, ("127.0.0.1", gcs_local if i % 4 else off_local))
                sent[kind] += 1
                i += 1
            _drain(flood)
        t1 = time.monotonic()
        total = sum(sent.values())
        print(f"\nflood: {total} datagrams in {t1 - t0:.2f} s ({total / (t1 - t0):.0f}/s): {dict(sent)}")
        hb = recv(m, "HEARTBEAT", 3)
        assert hb is not None and hb.system_status == 4 and hb.base_mode & ARMED and main_mode(hb) == HOLD, hb
        assert d.wait(duration + 20) == 0, d.text()[-2000:]
        stats = final_stats(d.text())
        print(f"flood: daemon ticks={stats['ticks']} overruns={stats['overruns']} lateness_us={stats['lateness_us']} "
              f"compute_us={stats['compute_us']} counters={stats['counters']}")
        assert "FAILSAFE" not in d.text().split("Armed", 1)[-1], d.text()[-2000:]
        assert stats["counters"].get("param_unknown", 0) >= 0.5 * sent["param_request_read"], stats
        assert stats["counters"].get("gcs_handler_errors", 0) == 0
        cols = read_state(state)
        t = np.array(cols["t"])
        in_flood = (t >= t0) & (t <= t1)
        n_flood = int(in_flood.sum())
        print(f"flood: {n_flood} ticks recorded during the {t1 - t0:.2f} s flood (nominal {rate * (t1 - t0):.0f})")
        # generous: the 2-core machine is shared, the flood sender itself takes a core
        assert 0.5 * rate * (t1 - t0) <= n_flood <= 1.02 * rate * (t1 - t0) + 2
        assert 0.85 * rate * duration <= stats["ticks"] + stats["overruns"] <= 1.02 * rate * duration
        assert np.all(np.diff(t) > 0)
        armed = np.array(cols["armed"])
        assert armed[in_flood].min() == 1.0
        assert all(md == "HOLD" for md, f in zip(cols["mode"], in_flood, strict=True) if f)
        assert np.max(np.abs(np.array(cols["roll"])[in_flood])) < 0.05
        assert np.max(np.abs(np.array(cols["pitch"])[in_flood])) < 0.05
    finally:
        flood.close()
        m.close()
        d.close()
        sitl.close()


# ---------------------------------------------------------------------------------- faults
def _tlog_messages(path: Path) -> tuple[list, int]:
    """Every message of a tlog, parsed by pymavlink to the end; (messages, BAD_DATA count)."""
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path), robust_parsing=True)
    msgs, bad = [], 0
    try:
        while True:
            msg = mlog.recv_msg()
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                bad += 1
            else:
                msgs.append(msg)
    finally:
        mlog.close()
    return msgs, bad


def _state_rows(path: Path) -> list[list[str]]:
    """Complete rows of the state record (the header checked; a torn last line is returned too, to fail)."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    assert header[0] == "t" and header[-1] == "saturated"
    rows = [ln.split(",") for ln in lines[1:]]
    for r in rows:
        assert len(r) == len(header), f"incomplete state row: {r}"
        for i, v in enumerate(r):
            if header[i] != "mode":
                assert math.isfinite(float(v)), r
    return rows


def test_sitl_sigkill_restart_keeps_tlog_and_state_record(tmp_path: Path, harness: Harness) -> None:
    """SITL SIGKILLed mid-flight: CRITICAL failsafe (rotors idle), tlog and state record complete up to the
    fault (read while the daemon is still in failsafe); SITL restarted: recovery without a daemon restart;
    at exit the tlog parses to its end and the record is monotone in t within each SITL session."""
    state, tlog = tmp_path / "state.csv", tmp_path / "flight.tlog"
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0.1,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=HOLD", "safety.auto_arm=true", f"record.state_file={state}",
                       extra=["--tlog", str(tlog)])
    sitl2 = None
    try:
        assert recv(m, "HEARTBEAT", 15, lambda h: h.system_status == 4) is not None, d.text()[-2000:]
        assert wait_sim_time(state, 1.5, 20)
        sitl.kill()
        t_kill = time.monotonic()
        assert recv(m, "HEARTBEAT", 5, lambda h: h.system_status == 5) is not None, d.text()[-2000:]
        assert d.wait_for("FAILSAFE state_lost", 5), d.text()[-2000:]
        time.sleep(max(0.0, t_kill + 2.2 - time.monotonic()))  # the daemon flushes its records at 1 Hz
        assert d.alive()
        # --- the records up to the fault, read while the daemon is still in failsafe
        rows = _state_rows(state)
        t = np.array([float(r[0]) for r in rows])
        dt = np.round(np.diff(t) * 1e6)
        assert np.all((dt == 1000) | (dt == 0)), np.unique(dt)  # every sim step (0 = a resent state)
        steps = {int(round(v * 1000)) for v in t}
        assert min(steps) == 0 and steps == set(range(max(steps) + 1))  # from sim t = 0, no step missing
        t_fault = t[-1]
        snap = tmp_path / "snapshot.tlog"
        snap.write_bytes(tlog.read_bytes())
        msgs, bad = _tlog_messages(snap)
        assert bad == 0
        hsq_t = sorted({x.time_usec for x in msgs if x.get_type() == "HIL_STATE_QUATERNION"})
        act_t = {x.time_usec for x in msgs if x.get_type() == "HIL_ACTUATOR_CONTROLS"}
        assert hsq_t and hsq_t[-1] == int(round(t_fault * 1e6)), (hsq_t[-3:], t_fault)
        assert {int(round(v * 1e6)) for v in t} <= act_t  # an actuator answer for every recorded tick
        assert set(hsq_t) == {int(round(v * 1e6)) for v in t}  # every state received was ticked and recorded
        print(f"\nSITL SIGKILL at sim t={t_fault:.3f} s: {len(rows)} state rows, {len(msgs)} tlog messages intact")
        # --- restart: recovery without a daemon restart
        # the same port again: the daemon sends there (the one port a test reuses, freed by the kill)
        sitl2 = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]", name="sitl2",
                             port=sitl.ready["port"])
        t_restart = time.monotonic()
        assert recv(m, "HEARTBEAT", 15, lambda h: h.system_status == 4 and h.base_mode & ARMED) is not None, \
            d.text()[-2000:]
        print(f"recovered {time.monotonic() - t_restart:.2f} s after the SITL restart")
        assert d.wait_for("Failsafe cleared", 3)
        end = time.monotonic() + 15
        while time.monotonic() < end:
            rows2 = _state_rows(state)
            if len(rows2) > len(rows) + 500:
                break
            time.sleep(0.2)
        assert d.stop() == 0, d.text()[-2000:]
        # --- final records: the part up to the fault unchanged, the new session after it
        rows2 = _state_rows(state)
        assert rows2[:len(rows)] == rows
        t2 = np.array([float(r[0]) for r in rows2[len(rows):]])
        assert len(t2) > 500 and t2[0] < 0.05
        dt2 = np.round(np.diff(t2) * 1e6)
        assert np.all((dt2 == 1000) | (dt2 == 0)), np.unique(dt2)
        msgs2, bad2 = _tlog_messages(tlog)
        assert bad2 == 0 and len(msgs2) > len(msgs)
        types = Counter(x.get_type() for x in msgs2)
        assert types["HIL_ACTUATOR_CONTROLS"] >= len(rows2) and types["STATUSTEXT"] >= 2
        texts = [x.text for x in msgs2 if x.get_type() == "STATUSTEXT"]
        assert any("FAILSAFE" in s for s in texts) and any("Failsafe cleared" in s for s in texts), texts
        # the last state before the kill was answered once, by its tick: a dead lockstep plant steps no more,
        # and the state-loss failsafe sends no second command for a state already answered (the restarted
        # plant's first state, t = 0, is answered by the failsafe-clearing pass)
        t_fault_us = int(round(t_fault * 1e6))
        last = [x for x in msgs if x.get_type() == "HIL_ACTUATOR_CONTROLS" and x.time_usec == t_fault_us]
        assert len(last) == 1, [x.controls[:4] for x in last]
    finally:
        m.close()
        d.close()
        sitl.close()
        if sitl2:
            sitl2.close()


def test_gcs_gone_silent_keeps_flying_offboard_to_hold(tmp_path: Path, harness: Harness) -> None:
    """The GCS streams setpoints in OFFBOARD, then goes silent (socket closed, no heartbeats): the daemon
    keeps flying, falls back to HOLD (level) one setpoint timeout later and says so; a GCS coming back
    finds it armed in HOLD, in the setpoint-loss failsafe (CRITICAL)."""
    state = tmp_path / "state.csv"
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=HOLD", "safety.auto_arm=true", f"record.state_file={state}")
    m2 = None
    try:
        assert recv(m, "HEARTBEAT", 15, lambda h: h.system_status == 4) is not None, d.text()[-2000:]
        q = [math.cos(0.1), math.sin(0.1), 0.0, 0.0]  # roll 0.2 rad

        def stream(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                m.mav.heartbeat_send(6, 8, 0, 0, 4)
                m.mav.set_attitude_target_send(0, 1, 1, 0, q, 0.0, 0.0, 0.0, 0.5)
                time.sleep(0.02)

        stream(0.4)
        m.mav.command_long_send(1, 1, MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        ack = recv(m, "COMMAND_ACK", 3, lambda a: a.command == MAV_CMD_DO_SET_MODE)
        assert ack is not None and ack.result == 0
        stream(1.5)
        m.close()  # the GCS is gone: no setpoints, no heartbeats, nobody listening
        m = None
        time.sleep(2.0)
        assert d.alive()
        m2 = harness.gcs(talk_to=d.ready["gcs_local_port"])  # a GCS coming back (on a new port) says hello
        m2.mav.heartbeat_send(6, 8, 0, 0, 4)
        hb = recv(m2, "HEARTBEAT", 3)
        # HOLD and, as PX4 reports an active failsafe, CRITICAL until the operator requests a mode
        assert hb is not None and hb.system_status == 5 and hb.base_mode & ARMED and main_mode(hb) == HOLD, hb
        mt = re.search(r"setpoint loss detected at t=([\d.]+) s \(last setpoint t=([\d.]+) s, timeout ([\d.]+)",
                       d.text())
        assert mt, d.text()[-2000:]
        t_det, t_last, timeout = map(float, mt.groups())
        assert timeout - 2e-4 < t_det - t_last <= timeout + 1e-3 + 2e-4  # times printed to 0.1 ms
        assert wait_sim_time(state, max(sim_time(state) + 0.5, t_det + 2.5), 15)  # still ticking, level again
        assert d.stop() == 0
        cols = read_state(state)
        t = np.array(cols["t"])
        assert np.all(np.diff(t) >= 0)
        modes = cols["mode"]
        first_off = modes.index("OFFBOARD")
        first_hold_after = next(i for i in range(first_off, len(modes)) if modes[i] == "HOLD")
        assert all(md == "OFFBOARD" for md in modes[first_off:first_hold_after])
        assert all(md == "HOLD" for md in modes[first_hold_after:])
        assert abs(t[first_hold_after] - t_det) < 1.5e-3
        roll = np.array(cols["roll"])
        assert abs(roll[first_hold_after - 1] - 0.2) < 0.05  # was following the setpoint
        assert np.max(np.abs(roll[t > t_det + 1.5])) < 0.03  # level again
        assert min(cols["armed"][first_off:]) == 1.0
        assert "FAILSAFE" not in d.text()
    finally:
        if m is not None:
            m.close()
        if m2 is not None:
            m2.close()
        d.close()
        sitl.close()


def test_zenoh_peer_vanishes_daemon_keeps_flying(tmp_path: Path, harness: Harness) -> None:
    """The daemon publishes telemetry to a zenoh peer (explicit tcp endpoint on loopback, scouting off);
    the peer closes: the daemon keeps flying in step with the SITL; a peer back on the endpoint gets the
    telemetry again; SIGINT exits 0."""
    import json

    ep = ""

    def open_peer() -> tuple:
        nonlocal ep
        if ep:  # back where it was (the port this test's first peer held)
            session = reopen_zenoh_listener(ep)
        else:  # listening on an OS-chosen port, read back from the session itself
            session, ep = open_zenoh_listener()
        got: list[dict] = []
        sub = session.declare_subscriber("attctl/1/state", lambda s: got.append(json.loads(s.payload.to_bytes())))
        return session, sub, got

    def wait_samples(got: list, n: int, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end and len(got) < n:
            time.sleep(0.05)
        return len(got) >= n

    state = tmp_path / "state.csv"
    session, sub, got = open_peer()
    session2 = None
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=HOLD", "safety.auto_arm=true", f"record.state_file={state}",
                       "telemetry.enabled=true", "telemetry.listen=[]", f"telemetry.connect=[{ep}]",
                       "telemetry.state_hz=50")
    try:
        assert recv(m, "HEARTBEAT", 15, lambda h: h.system_status == 4) is not None, d.text()[-2000:]
        assert wait_samples(got, 20, 15), d.text()[-2000:]
        assert all(math.isfinite(v) for s in got[-20:] for v in s["rotor_speed"])
        tw, ts = time.monotonic(), sim_time(state)
        time.sleep(2.0)
        base_rate = (sim_time(state) - ts) / (time.monotonic() - tw)
        sub.undeclare()
        session.close()
        session = None
        t_wall0, t_sim0 = time.monotonic(), sim_time(state)
        time.sleep(3.0)
        assert d.alive()
        assert wait_sim_time(state, t_sim0 + 2.0, 10), "the loop stalled after the zenoh peer vanished"
        hb = recv(m, "HEARTBEAT", 3)
        assert hb is not None and hb.system_status == 4 and hb.base_mode & ARMED, hb
        wall = time.monotonic() - t_wall0
        sim = sim_time(state) - t_sim0
        print(f"\nzenoh peer gone: sim advanced {sim:.2f} s in {wall:.2f} s wall ({sim / wall:.2f}x; "
              f"{base_rate:.2f}x with the peer connected)")
        session2, sub2, got2 = open_peer()
        resumed = wait_samples(got2, 5, 15)
        print(f"zenoh peer back on {ep}: telemetry resumed = {resumed} ({len(got2)} samples)")
        assert resumed
        assert d.stop(20) == 0, d.text()[-2000:]
        stats = final_stats(d.text())
        assert stats["counters"].get("gcs_handler_errors", 0) == 0
        assert "FAILSAFE" not in d.text()
    finally:
        m.close()
        d.close()
        sitl.close()
        for s in (session, session2):
            if s is not None:
                s.close()


def _run_all(cmds: dict[str, list[str]], log_dir: Path, timeout: float = 60.0) -> dict[str, tuple[int, str]]:
    """Run the commands concurrently (attctl.procs, bounded); name → (exit code, stderr+stdout)."""
    out = {}
    with procs.ChildGroup(log_dir) as group:
        kids = {k: group.start(k, v, cwd=ROOT) for k, v in cmds.items()}
        for k, c in kids.items():
            try:
                rc = c.wait(timeout)
            except subprocess.TimeoutExpired:
                rc = c.kill()
            out[k] = (rc, c.text())
    return out


DAEMON = [PY, "-m", "attctl", "run", "--set", "telemetry.enabled=false", "--duration", "1"]


def test_port_in_use_at_startup(tmp_path: Path, harness: Harness) -> None:
    """A UDP port already taken: the daemon's GCS/offboard/sim port or the SITL's port → exit 2 naming it.
    A zenoh listen port already taken: documented fallback, connect to it instead and fly (exit 0)."""
    busy = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(4)]
    for s in busy:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in busy]
    ztcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    ztcp.bind(("127.0.0.1", 0))
    ztcp.listen()
    zport = ztcp.getsockname()[1]
    nobody = procs.port_of(harness.udp_socket())  # the zenoh case's vehicle: a silent port held here
    try:
        res = _run_all({
            "gcs": DAEMON + ["--set", f"links.gcs_local_port={ports[0]}"],
            "offboard": DAEMON + ["--set", "links.gcs_local_port=0", "--set", f"links.offboard_local_port={ports[1]}"],
            "sim": DAEMON + ["--set", "links.gcs_local_port=0", "--set", "links.offboard_local_port=0",
                             "--set", f"links.sim=udpin:127.0.0.1:{ports[2]}"],
            "sitl": [PY, "-m", "sitl", "--set", f"sim.port={ports[3]}", "--set", "sim.duration=1"],
            "zenoh": [PY, "-m", "attctl", "run", "--duration", "1", "--set", "links.gcs_local_port=0",
                      "--set", "links.offboard_local_port=0", "--set", f"links.sim=udpout:127.0.0.1:{nobody}",
                      "--set", "telemetry.enabled=true", "--set", f"telemetry.listen=[tcp/127.0.0.1:{zport}]",
                      "--set", "telemetry.connect=[]"],
        }, tmp_path)
        for name, port in zip(("gcs", "offboard", "sim", "sitl"), ports, strict=True):
            rc, text = res[name]
            assert rc == 2, (name, rc, text[-1500:])
            assert f"UDP port {port} is already in use" in text, (name, text[-1500:])
            assert "Traceback" not in text
        rc, text = res["zenoh"]
        assert rc == 0, text[-1500:]
        assert f"tcp/127.0.0.1:{zport} already in use" in text and "connecting to it instead" in text, text[-1500:]
    finally:
        for s in busy:
            s.close()
        ztcp.close()


def test_corrupted_config_exit_2(tmp_path: Path) -> None:
    """Corrupted config files → exit 2 with a message naming the problem; nothing flies, no traceback."""
    default = (ROOT / "configs" / "default.yaml").read_text()
    cut = default.index("cpu_affinity: [") + len("cpu_affinity: [")
    cases: dict[str, tuple[bytes, str]] = {
        "truncated": (default[:cut].encode(), "not valid YAML"),
        "binary": (b"\x00\xff\xfe\x01\x80garbage", "not UTF-8"),
        "tab": (b"controller:\n\tk1: 2\n", "not valid YAML"),
        "list": (b"- 1\n- 2\n", "top level must be a mapping"),
        "type": (b"controller:\n  k1: fast\n", "controller.k1"),
        "nan": (b"controller:\n  k1: .nan\n", "controller.k1: must be finite"),
        "range": (b"controller:\n  rate_hz: -5\n", "controller.rate_hz"),
        "unknown": (b"controllr:\n  k1: 2\n", "controllr: unknown key"),
        "law": (b"controller:\n  law: pid\n", "controller.law"),
    }
    cmds = {}
    for name, (data, _) in cases.items():
        f = tmp_path / f"{name}.yaml"
        f.write_bytes(data)
        cmds[name] = DAEMON + ["-c", str(f)]
    cmds["missing"] = DAEMON + ["-c", str(tmp_path / "missing.yaml")]
    cases["missing"] = (b"", "No such file")
    (tmp_path / "sitl_bad.yaml").write_text("sim:\n  dt: -1\n")
    cmds["sitl"] = [PY, "-m", "sitl", "-c", str(tmp_path / "sitl_bad.yaml")]
    cases["sitl"] = (b"", "sim.dt")
    res = _run_all(cmds, tmp_path)
    for name, (rc, text) in res.items():
        assert rc == 2, (name, rc, text[-1500:])
        assert cases[name][1] in text, (name, text[-1500:])
        assert "Traceback" not in text, (name, text[-1500:])
        assert "stopped: rotors" not in text  # the daemon never started


def test_hostile_vehicle_state_refused(tmp_path: Path, harness: Harness) -> None:
    """The test is the vehicle (the daemon's sim remote): between valid lockstep states it sends random
    bytes, truncated and bit-flipped state packets and states with hostile values. Every hostile one is
    refused and counted; every actuator command the daemon answers with is finite and in [0, 1]."""
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", 0))
    veh.settimeout(2.0)
    port = veh.getsockname()[1]
    d = harness.daemon(port, None, "mode=TRAJECTORY", "safety.auto_arm=true")
    pk = Packets(seed=11, src_system=1, src_component=51)
    rng = np.random.default_rng(12)
    rx = mavlink2.MAVLink(None)
    controls: list[float] = []
    sent: Counter = Counter()
    try:
        _, daemon_addr = veh.recvfrom(65535)  # the daemon's hello (HEARTBEAT)
        n_valid = 3000
        for k in range(n_valid):
            t_ms = k
            att = pk.mav.attitude_encode(t_ms, 0.39, 0.25, 0.3, 0.48, 1.0, 0.1)
            hsq = pk.mav.hil_state_quaternion_encode(k * 1000, [1.0, 0.0, 0.0, 0.0], 0.48, 1.0, 0.1,
                                                     0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            veh.sendto(pk.pack(att) + pk.pack(hsq), daemon_addr)
            for _ in range(3):  # three hostile datagrams per valid state
                kind = int(rng.integers(4))
                if kind == 0:
                    data = rng.bytes(int(rng.integers(1, 200)))
                    sent["random"] += 1
                elif kind == 1:
                    data = Packets.truncate(rng, pk.valid_sim())
                    sent["truncated"] += 1
                elif kind == 2:
                    data = Packets.bitflip(rng, pk.valid_sim())
                    sent["bitflip"] += 1
                else:
                    data = pk.hostile_sim()
                    sent["hostile"] += 1
                veh.sendto(data, daemon_addr)
            # the answer to the valid state (HIL_ACTUATOR_CONTROLS with its time stamp)
            end = time.monotonic() + 2.0
            answered = False
            while not answered and time.monotonic() < end:
                msgs = rx.parse_buffer(veh.recv(65535)) or []
                for msg in msgs:
                    if msg.get_type() == "HIL_ACTUATOR_CONTROLS":
                        controls.extend(msg.controls[:4])
                        answered = answered or msg.time_usec == k * 1000
            assert answered, f"no answer to the state at t = {k} ms"
        assert d.stop() == 0
        c = final_stats(d.text())["counters"]
        print(f"\nhostile vehicle: sent {dict(sent)} + {n_valid} valid states; counters {c}")
        assert c.get("state_rejected", 0) == sent["hostile"], (c, sent)
        n_bad = sent["random"] + sent["truncated"] + sent["bitflip"]
        assert 0.95 * n_bad <= c.get("sim_malformed", 0) + c.get("sim_ignored", 0) <= 1.05 * n_bad, (c, sent)
        assert c.get("step_mismatch", 0) == 0 and c.get("nonfinite_output", 0) == 0, c
        assert len(controls) >= 4 * n_valid
        assert all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in controls)
        assert max(controls) > 0.0  # armed and flying, not just zeros
    finally:
        veh.close()
        d.close()
