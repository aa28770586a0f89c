"""The SITL server as a real subprocess (`python -m sitl --set ...`) over real UDP on 127.0.0.1.

The client is sitl.client.SimClient (attctl.mavlink.codec only, no pymavlink import here).
The SITL binds an OS-chosen port and reports it on its ready line (attctl.procs); every wait has a
timeout; processes are killed in finally.
"""

from __future__ import annotations

import contextlib
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from attctl import procs
from attctl.config.schema import build, read_yaml, to_dict
from attctl.core.allocation import Mixer
from attctl.core.angles import wrap_angle
from attctl.mavlink.codec import MAV, MavCodec
from sitl.client import SimClient, SimState
from sitl.config import ConfigError, SitlConfig, load_sitl_config
from sitl.plant import PAPER_X0, PaperPlantParams, paper_step

ROOT = Path(__file__).resolve().parents[2]
PY = str(ROOT / ".venv" / "bin" / "python") if (ROOT / ".venv" / "bin" / "python").exists() else sys.executable
DT_US = 1000


@dataclass
class Sitl:
    child: procs.Child
    port: int
    stderr: str = ""

    @property
    def proc(self) -> subprocess.Popen:
        assert self.child.proc is not None
        return self.child.proc

    def counters(self) -> dict[str, int]:
        """Counters of the last status/exit line seen in stderr."""
        lines = [ln for ln in self.stderr.splitlines() if "datagrams=" in ln]
        assert lines, self.stderr
        return {k: int(v) for k, v in re.findall(r"(\w+)=(-?\d+)\b", lines[-1])}

    def stop(self, sig: int = signal.SIGINT) -> int:
        rc = self.child.stop(10.0, sig)
        self.stderr = self.child.text()
        assert rc is not None
        return rc


@contextlib.contextmanager
def sitl(*sets: str, speed: str = "max") -> Iterator[Sitl]:
    """Start `python -m sitl` on an OS-chosen port (read from its ready line); stop it (SIGINT, then kill)
    in finally."""
    args = [PY, "-m", "sitl", "--set", "sim.port=0", "--set", f"sim.speed={speed}", "--set", "sim.status_period=0",
            *procs.set_args(sets)]
    with tempfile.TemporaryDirectory(prefix="attctl-sitl-") as tmp:
        s = Sitl(procs.Child("sitl", args, Path(tmp) / "sitl.log", cwd=ROOT), 0)
        try:
            s.child.start()
            try:
                s.port = int(s.child.wait_ready(20)["port"])
            except procs.ChildError as exc:
                raise AssertionError(f"SITL did not start: {exc}") from None
            yield s
        finally:
            s.stop()


def connect(port: int, fast: bool = False) -> tuple[SimClient, SimState]:
    c = SimClient(port, fast=fast)
    for _ in range(25):  # a HEARTBEAT may be dropped on purpose (faults.loss): repeat it
        c.heartbeat()
        st = c.recv_state(0.2)
        if st is not None:
            return c, st
    c.close()
    raise AssertionError("no state after HEARTBEAT")


def advance(c: SimClient, st: SimState, controls: Sequence[float], armed: bool = True) -> SimState:
    """Answer state `st`; return the state one step later (answering resends again)."""
    c.send_controls(st.t_us, controls, armed)
    for _ in range(50):
        nxt = c.recv_state(5.0)
        assert nxt is not None, "no state after HIL_ACTUATOR_CONTROLS"
        if nxt.t_us == st.t_us + DT_US:
            return nxt
        assert nxt.t_us == st.t_us, f"unexpected sim time {nxt.t_us} after {st.t_us}"
        c.send_controls(st.t_us, controls, armed)  # a resend: answer it again
    raise AssertionError("no new state")


def fly(port: int, n: int, controls: Callable[[int, SimState], Sequence[float]],
        armed: bool = True) -> list[SimState]:
    c, st = connect(port)
    try:
        out = [st]
        for k in range(n):
            st = advance(c, st, controls(k, st), armed)
            out.append(st)
        return out
    finally:
        c.close()


def const(cmd: Sequence[float]) -> Callable[[int, SimState], Sequence[float]]:
    return lambda k, st: cmd


# ------------------------------------------------------------------------------ config / CLI


def test_configs_sitl_yaml_equals_embedded_defaults() -> None:
    cfg = build(SitlConfig, read_yaml(ROOT / "configs" / "sitl.yaml"))
    assert to_dict(cfg) == to_dict(SitlConfig())


def test_bad_config_is_refused_naming_the_key(tmp_path: Path) -> None:
    for sets, key in ((["plant.model=quux"], "plant.model"), (["sim.speed=fast"], "sim.speed"),
                      (["faults.loss.state=1.5"], "faults.loss.state"), (["truth.file=x.txt"], "truth.file"),
                      (["sim.host=10.0.0.1"], "sim.host"), (["sim.dt=0.0000015"], "sim.dt"),
                      (["airframe.inertia=[1,2]"], "airframe.inertia"), (["faults.rotor.index=5"], "faults.rotor")):
        with pytest.raises(ConfigError, match=re.escape(key)):
            load_sitl_config(None, sets)
    # The processes: exit code 2 and the key on stderr (python -m sitl and attctl sitl).
    r = subprocess.run([PY, "-m", "sitl", "--set", "sim.bogus=1"], cwd=ROOT, capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 2 and "sim.bogus" in r.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("sim: [1, 2\n")
    r = subprocess.run([PY, "-m", "attctl", "sitl", "-c", str(bad)], cwd=ROOT, capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 2 and "bad.yaml" in r.stderr


def test_port_in_use_exits_2_with_a_clear_message() -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = subprocess.run([PY, "-m", "sitl", "--set", f"sim.port={port}"], cwd=ROOT, capture_output=True,
                           text=True, timeout=30)
    finally:
        s.close()
    assert r.returncode == 2
    assert "in use" in r.stderr and str(port) in r.stderr


def test_sigterm_exits_0_with_counters() -> None:
    with sitl() as s:
        c, st = connect(s.port)
        advance(c, st, [0.5] * 4)
        c.close()
        rc = s.stop(signal.SIGTERM)
    assert rc == 0
    cnt = s.counters()
    assert cnt["steps"] == 1 and cnt["heartbeats_in"] == 1 and cnt["actuator_in"] == 1


# ------------------------------------------------------------------------------ protocol


def test_state_message_contents_and_heartbeat() -> None:
    with sitl("sim.heartbeat_hz=20") as s:
        c, st = connect(s.port)
        try:
            assert st.t_us == 0 and st.time_boot_ms == 0
            # the default initial state is at rest (initial.preset: rest)
            assert st.attitude == (0.0, 0.0, 0.0) and st.rates == (0.0, 0.0, 0.0)
            assert st.hsq_rates == st.rates
            assert st.quaternion == (1.0, 0.0, 0.0, 0.0)
            # A HEARTBEAT from the SITL: MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_GENERIC, ids 1/51.
            codec = MavCodec(255, 190)
            c.sock.settimeout(2.0)
            hb = None
            deadline = time.monotonic() + 3
            while hb is None and time.monotonic() < deadline:
                data, _ = c.sock.recvfrom(4096)
                hb = next((m for m in codec.decode(data) if m.get_type() == "HEARTBEAT"), None)
            assert hb is not None
            assert hb.type == MAV.MAV_TYPE_QUADROTOR and hb.autopilot == MAV.MAV_AUTOPILOT_GENERIC
            assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 51
        finally:
            c.close()


def test_each_actuator_message_yields_exactly_one_state_one_period_later() -> None:
    with sitl("sim.resend_timeout=30", "sim.heartbeat_hz=0") as s:
        c, st = connect(s.port)
        try:
            for k in range(20):
                c.send_controls(st.t_us, [0.5] * 4)
                nxt = c.recv_state(5.0)
                assert nxt is not None
                assert nxt.t_us == st.t_us + DT_US and nxt.time_boot_ms == (k + 1)
                st = nxt
            # Nothing else arrives: one state per answer.
            assert c.recv_state(0.3) is None
            # A stale answer (for an old time) is ignored: no new state, counted.
            c.send_controls(st.t_us - DT_US, [0.5] * 4)
            assert c.recv_state(0.3) is None
            nxt = advance(c, st, [0.5] * 4)
            assert nxt.t_us == st.t_us + DT_US
        finally:
            c.close()
        assert s.stop() == 0
    cnt = s.counters()
    assert cnt["stale_actuator"] == 1 and cnt["steps"] == 21 and cnt["resends"] == 0


def test_malformed_traffic_is_counted_and_survived() -> None:
    with sitl("sim.resend_timeout=30", "sim.heartbeat_hz=0") as s:
        c, st = connect(s.port)
        try:
            good = MavCodec(255, 190).encode("hil_actuator_controls", st.t_us, [0.5] * 16, 128, 1)
            c.send_raw(b"\x00\x01garbage" * 7)  # junk
            c.send_raw(good[:-5])  # truncated
            c.send_raw(good[:20] + bytes([good[20] ^ 0xFF]) + good[21:])  # bad CRC
            c.send_raw(b"")  # empty datagram
            c.send_raw(MavCodec(255, 190).encode("command_long", 1, 51, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            # Controls out of range and non-finite: clamped / zeroed, counted, still a step.
            c.send_controls(st.t_us, [float("nan"), 2.0, -1.0, float("inf")])
            nxt = c.recv_state(5.0)
            assert nxt is not None and nxt.t_us == DT_US
            assert all(np.isfinite(nxt.attitude)) and all(np.isfinite(nxt.rates))
            st = advance(c, nxt, [0.5] * 4)
        finally:
            c.close()
        assert s.stop() == 0
    cnt = s.counters()
    assert cnt["malformed"] == 4
    assert cnt["wrong_type"] == 1
    assert cnt["nonfinite_controls"] == 2 and cnt["out_of_range_controls"] == 2
    assert cnt["steps"] == 2


def test_sigusr1_prints_counters_while_running() -> None:
    with sitl() as s:
        c, st = connect(s.port)
        advance(c, st, [0.5] * 4)
        s.proc.send_signal(signal.SIGUSR1)
        found = s.child.wait_for(re.compile(r"^.*counters.*$", re.MULTILINE), 5)
        line = "" if found is None else found.group(0)
        c.close()
        assert "counters" in line and "steps=1" in line
        assert s.proc.poll() is None


def test_resend_and_client_restart_pick_up_where_it_left() -> None:
    with sitl("sim.resend_timeout=0.1", "sim.heartbeat_hz=0") as s:
        c, st = connect(s.port)
        for _ in range(5):
            st = advance(c, st, [0.5] * 4)
        # No answer: the same state comes again; sim time does not advance.
        again = c.recv_state(3.0)
        assert again is not None and again == st
        c.close()  # the controller goes away...
        time.sleep(0.3)
        c2, st2 = connect(s.port)  # ...and a new one (new port) comes back
        try:
            assert st2 == st
            st3 = advance(c2, st2, [0.5] * 4)
            assert st3.t_us == st.t_us + DT_US
        finally:
            c2.close()
        assert s.stop() == 0
    cnt = s.counters()
    assert cnt["resends"] >= 1 and cnt["clients"] == 2 and cnt["steps"] == 6


# ------------------------------------------------------------------------------ determinism, physics


def _feedback(k: int, st: SimState) -> list[float]:
    """A state-dependent command (a crude roll/pitch damper) so that the runs are closed loop."""
    base = 0.5
    p, q, _ = st.rates
    d = float(np.clip(0.05 * p, -0.2, 0.2))
    e = float(np.clip(0.05 * q, -0.2, 0.2))
    return [base + e, base - d, base - e, base + d]


def test_lockstep_determinism_bit_identical() -> None:
    sets = ("faults.seed=7", "faults.noise.angle_std=[0.01,0.01,0.01]", "faults.noise.rate_std=[0.05,0.05,0.05]",
            "plant.model=rigid_body", "rotor.time_constant=0.02")
    runs = []
    for _ in range(2):
        with sitl(*sets) as s:
            runs.append(fly(s.port, 300, _feedback))
    assert runs[0] == runs[1]
    with sitl(*sets[1:], "faults.seed=8", "plant.model=rigid_body") as s:
        other = fly(s.port, 300, _feedback)
    assert other != runs[0]


@pytest.mark.parametrize("residual", ["constant", "rotors"])
def test_paper_model_over_udp_equals_offline_plant(residual: str) -> None:
    rng = np.random.default_rng(11)
    n = 400
    cmds = (rng.integers(256, 768, size=(n, 4)) / 1024.0).astype(np.float32).astype(float)  # float32-exact
    with sitl(f"plant.residual={residual}", "initial.preset=paper") as s:  # from the paper's x(0)
        states = fly(s.port, n, lambda k, st: cmds[k])
    cfg = SitlConfig()
    af = cfg.airframe
    mixer = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, af.rotor_speed_min, af.rotor_speed_max)
    params = PaperPlantParams(np.array(af.inertia), np.array(af.drag), af.rotor_inertia, af.residual_rotor_speed)
    x = PAPER_X0.copy()
    for k in range(n + 1):
        st = states[k]
        assert st.t_us == k * DT_US
        np.testing.assert_allclose(st.attitude, wrap_angle(x[:3]).astype(np.float32), rtol=0, atol=2e-6)
        np.testing.assert_allclose(st.rates, x[3:].astype(np.float32), rtol=0, atol=2e-6)
        if k < n:
            w = cmds[k] * af.rotor_speed_max
            _, torque = mixer.forward(w)
            om = w[0] - w[1] + w[2] - w[3] if residual == "rotors" else None
            x = paper_step(x, torque, params, 1e-3, residual_rotor_speed=om)


def test_numpy_backend_equals_scalar_backend_over_udp() -> None:
    out = []
    for backend in ("scalar", "numpy"):
        with sitl(f"plant.backend={backend}", "plant.model=rigid_body") as s:
            out.append(fly(s.port, 100, _feedback))
    for a, b in zip(*out, strict=True):
        np.testing.assert_allclose(a.attitude + a.rates + a.quaternion, b.attitude + b.rates + b.quaternion,
                                   atol=1e-6)


@pytest.mark.parametrize("model", ["paper", "rigid_body"])
def test_constant_roll_torque_from_rest_closed_form(model: str) -> None:
    # Commands [5/8, 7/8, 5/8, 1/8]: T1 = T3 and T1 + T3 = T2 + T4, so eq. (4) gives a pure roll
    # torque u2 = l·c·Ω_max²·(7/8² − 1/8²). No drag, Ω_r = 0, from rest: p = (u2/Jxx) t, φ = ½ (u2/Jxx) t².
    c = 3.13e-7
    sets = (f"plant.model={model}", f"airframe.thrust_coeff={c}", "airframe.residual_rotor_speed=0",
            "faults.mismatch.drag_scale=[0,0,0]", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    n = 500
    with sitl(*sets) as s:
        states = fly(s.port, n, const([0.625, 0.875, 0.625, 0.125]))
    af = SitlConfig().airframe
    u2 = af.arm_length * c * af.rotor_speed_max**2 * (0.875**2 - 0.125**2)
    a = u2 / af.inertia[0]
    for k in (100, 300, n):
        t = k * 1e-3
        st = states[k]
        assert st.rates[0] == pytest.approx(a * t, rel=1e-6)
        assert st.attitude[0] == pytest.approx(0.5 * a * t * t, rel=1e-5)
        assert max(abs(st.rates[1]), abs(st.rates[2]), abs(st.attitude[1]), abs(st.attitude[2])) < 1e-6


def test_rigid_body_zero_torque_over_udp_conserves_energy_and_momentum() -> None:
    sets = ("plant.model=rigid_body", "airframe.residual_rotor_speed=0", "faults.mismatch.drag_scale=[0,0,0]",
            "initial.rates=[2.0,5.0,-1.5]")
    with sitl(*sets) as s:
        states = fly(s.port, 1000, const([0.9] * 4), armed=False)  # disarmed: rotors at 0, no torque
    jv = np.array(SitlConfig().airframe.inertia)

    def energy_momentum(st: SimState) -> tuple[float, np.ndarray]:
        from sitl.plant import quat_to_dcm

        w = np.array(st.hsq_rates, dtype=float)
        q = np.array(st.quaternion, dtype=float)
        return 0.5 * float(np.sum(jv * w * w)), quat_to_dcm(q / np.linalg.norm(q)) @ (jv * w)

    e0, h0 = energy_momentum(states[0])
    for st in states[100::100]:
        e, h = energy_momentum(st)
        assert e == pytest.approx(e0, rel=1e-5)
        np.testing.assert_allclose(h, h0, atol=2e-5 * np.linalg.norm(h0))
    # The motion is not trivial: body rates change (intermediate-axis tumbling).
    assert abs(states[-1].rates[1] - states[0].rates[1]) > 0.1


def test_disarmed_commands_stop_the_rotors_and_truth_csv(tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    with sitl(f"truth.file={truth}", "rotor.time_constant=0.01") as s:
        c, st = connect(s.port)
        try:
            for _ in range(50):
                st = advance(c, st, [0.6] * 4, armed=True)
            for _ in range(50):
                st = advance(c, st, [0.6] * 4, armed=False)
        finally:
            c.close()
        assert s.stop() == 0
    from sitl.truth import TRUTH_COLUMNS

    lines = truth.read_text().splitlines()
    assert lines[0].split(",") == list(TRUTH_COLUMNS)
    rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    col = {n: rows[:, i] for i, n in enumerate(TRUTH_COLUMNS)}
    assert len(rows) == 100
    np.testing.assert_array_equal(col["step"], np.arange(100))
    np.testing.assert_allclose(col["t"], np.arange(100) * 1e-3, atol=1e-12)
    assert np.all(col["armed"][:50] == 1) and np.all(col["armed"][50:] == 0)
    assert col["w1"][49] > 0.9 * 0.6 * 400.0  # spun up (τ = 10 ms)
    assert col["w1"][99] < 0.01 * col["w1"][49]  # lagging down to 0 after disarm
    assert np.all(np.isfinite(rows))
