"""The daemon's ULog flight logs read by readers we did not write (pyulog and its tools ulog_info / ulog_params),
checked field by field against the state record, after a SIGKILL, and downloaded over MAVLink's log protocol by
MAVProxy (`log list` / `log download`) and MAVSDK (log_files.get_entries / download_log_file) byte-identical.
"""

from __future__ import annotations

import asyncio
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from testkit import PY, Harness, read_state, recv, wait_sim_time

from attctl.daemon.ulog import NAV_STATE, record_map
from attctl.params.table import PARAMS

pyulog = pytest.importorskip("pyulog")
from pyulog import ULog  # noqa: E402

PX4_TOPICS = ("vehicle_attitude", "vehicle_attitude_setpoint", "vehicle_angular_velocity", "vehicle_rates_setpoint",
              "vehicle_torque_setpoint", "actuator_motors", "actuator_outputs", "vehicle_status")
FAST = "links.data_rate=2000000"  # bytes/s per link: a download of a few hundred kB takes about a second


def _data(u: ULog, topic: str) -> dict[str, np.ndarray]:
    return u.get_dataset(topic).data


def _wait(cond, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return bool(cond())


def test_ulog_fields_equal_the_state_record(tmp_path: Path, harness: Harness) -> None:
    duration = 1.5
    state, run, logs = tmp_path / "state.csv", tmp_path / "run.ulg", tmp_path / "logs"
    sitl = harness.sitl("sim.speed=max", f"sim.duration={duration}", "initial.preset=paper")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=TRAJECTORY", "safety.auto_arm=true", f"record.state_file={state}",
                       f"record.ulog={run}", f"record.log_dir={logs}", "record.ulog_hz=0")
    try:
        assert m.wait_heartbeat(timeout=10)
        assert wait_sim_time(state, 0.5, 30)
        while m.recv_match(blocking=False) is not None:  # the streams since start: a full socket buffer drops
            pass  # the newest datagrams, the reply among them
        m.mav.param_set_send(1, 1, b"ATC_K1", 2.5, 9)
        assert recv(m, "PARAM_VALUE", 5, lambda x: x.param_id == "ATC_K1" and x.param_value == 2.5)
        assert sitl.wait(60) == 0, sitl.text()[-1000:]
        assert wait_sim_time(state, duration - 1.5e-3, 10)
        assert d.stop() == 0, d.text()
    finally:
        d.close()
        sitl.close()
    cols = read_state(state)
    u = ULog(str(run))
    assert not u.file_corruption
    names = {x.name for x in u.data_list}
    assert set(PX4_TOPICS) | {"attctl_state", "attctl_law"} <= names
    assert u.msg_info_dict["sys_name"] == "attctl"
    n = len(cols["t"])
    ts = _data(u, "attctl_state")["timestamp"]
    assert len(ts) == n and n >= duration * 1000
    for col, (topic, field) in record_map(4).items():
        got = _data(u, topic)[field]
        want = cols[col]
        if col == "mode":
            want = [NAV_STATE[v] for v in want]
        want = np.asarray(want, dtype=np.float64)
        assert len(got) == n, col
        if got.dtype == np.float32:  # float32 in the log, %.9g in the CSV: equal to float32 rounding
            np.testing.assert_allclose(got, want.astype(np.float32), rtol=2.4e-7, atol=1e-30, err_msg=col)
        elif got.dtype == np.float64:  # t: double in the log, %.9g in the CSV
            np.testing.assert_allclose(got, want, rtol=1e-8, err_msg=col)
        else:
            np.testing.assert_array_equal(got.astype(np.float64), want, err_msg=col)
    np.testing.assert_array_equal(ts, np.round(np.asarray(cols["t"]) * 1e6).astype(np.uint64))
    # PX4's topics: a unit quaternion, the body rates, the rotor speeds
    q = np.stack([_data(u, "vehicle_attitude")[f"q[{i}]"] for i in range(4)])
    np.testing.assert_allclose(np.linalg.norm(q, axis=0), 1.0, atol=1e-6)
    np.testing.assert_allclose(_data(u, "vehicle_angular_velocity")["xyz[0]"], np.float32(cols["p"]), rtol=2.4e-7)
    np.testing.assert_allclose(_data(u, "actuator_outputs")["output[3]"], np.float32(cols["w4"]), rtol=2.4e-7)
    assert _data(u, "vehicle_status")["arming_state"][0] == 2
    # the parameters at start and their change; the change's STATUSTEXT as a logged string
    assert set(u.initial_parameters) == {p.name for p in PARAMS}
    assert u.initial_parameters["ATC_K1"] == 2.0
    assert [(k, v) for _, k, v in u.changed_parameters] == [("ATC_K1", 2.5)]
    assert any("ATC_K1 = 2.5" in x.message for x in u.logged_messages)
    # the flight (armed from the first tick) has its own file in the log directory
    flights = sorted(logs.glob("*.ulg"))
    assert len(flights) == 1
    assert len(_data(ULog(str(flights[0])), "attctl_state")["timestamp"]) == n
    # pyulog's tools print our topics and parameters
    bindir = Path(PY).parent
    info = subprocess.run([str(bindir / "ulog_info"), str(run)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and "attctl_law" in info.stdout and "vehicle_attitude" in info.stdout, info
    params = subprocess.run([str(bindir / "ulog_params"), str(run)], capture_output=True, text=True, timeout=60)
    assert params.returncode == 0 and "ATC_K1" in params.stdout, params


def test_sigkilled_daemon_log_parses(tmp_path: Path, harness: Harness) -> None:
    run = tmp_path / "run.ulg"
    sitl = harness.sitl("sim.speed=max", "initial.preset=paper")
    d = harness.daemon(sitl, None, "mode=TRAJECTORY", "safety.auto_arm=true", f"record.ulog={run}",
                       f"record.log_dir={tmp_path / 'logs'}")
    try:
        assert _wait(lambda: run.stat().st_size > 200_000, 30)
        d.kill()
    finally:
        d.close()
        sitl.close()
    u = ULog(str(run))
    assert not u.file_corruption
    ts = _data(u, "attctl_state")["timestamp"]
    assert len(ts) > 100 and np.all(np.diff(ts.astype(np.int64)) > 0)


def _flight(harness: Harness, logs: Path, seconds: float = 0.6):
    """A daemon (real time, HOLD) armed for `seconds` by a pymavlink ground station, then disarmed: one
    finished flight log in `logs`. Returns (sitl, daemon, the log)."""
    sitl = harness.sitl("sim.speed=1.0", "initial.attitude=[0,0,0]", "initial.rates=[0,0,0]")
    m = harness.gcs()
    d = harness.daemon(sitl, m, "mode=HOLD", f"record.log_dir={logs}", FAST)
    assert m.wait_heartbeat(timeout=10)
    for arm in (1, 0):
        end = time.monotonic() + 15
        while time.monotonic() < end:
            m.mav.command_long_send(1, 1, 400, 0, arm, 0, 0, 0, 0, 0, 0)
            ack = recv(m, "COMMAND_ACK", 1, lambda x: x.command == 400)
            if ack is not None and ack.result == 0:
                break
        assert ack is not None and ack.result == 0, d.text()[-1500:]
        if arm:
            time.sleep(seconds)  # the flight's length: how much log there is to download
    assert _wait(lambda: d.wait_for("Disarmed", 5) is not None, 10)
    files = sorted(logs.glob("*.ulg"))
    assert len(files) == 1, files
    assert _wait(lambda: ULog(str(files[0])).get_dataset("vehicle_status") is not None, 10)
    return sitl, d, files[0]


def test_mavproxy_log_list_and_download(tmp_path: Path, harness: Harness) -> None:
    pexpect = pytest.importorskip("pexpect")
    exe = Path(PY).parent / "mavproxy.py"
    if not exe.exists() and shutil.which("mavproxy.py") is None:
        pytest.fail("MAVProxy is not installed: `make test` installs it (pip install --no-deps MAVProxy)")
    sitl, d, log = _flight(harness, tmp_path / "logs")
    size = log.stat().st_size
    c = pexpect.spawn(str(exe) if exe.exists() else "mavproxy.py",
                      [f"--master=udpout:127.0.0.1:{d.ready['gcs_local_port']}", "--default-modules=log,link"],
                      encoding="utf-8", timeout=30, cwd=str(tmp_path),
                      env={"PATH": str(Path(PY).parent), "HOME": str(tmp_path)})
    c.logfile_read = open(tmp_path / "mavproxy.out", "w")  # noqa: SIM115
    try:
        c.expect("Detected vehicle 1:1")
        c.sendline("log list")
        c.expect(rf"Log 1\s+numLogs 1 lastLog 1 size {size}")
        c.sendline("log download 1 got.ulg")
        c.expect(r"Finished downloading got.ulg", timeout=60)
        c.sendline("exit")
    finally:
        c.close(force=True)
        d.close()
        sitl.close()
    assert (tmp_path / "got.ulg").read_bytes() == log.read_bytes()


def test_mavsdk_log_files_download(tmp_path: Path, harness: Harness) -> None:
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.log_files import LogFilesAsync

    sitl, d, log = _flight(harness, tmp_path / "logs")
    out = tmp_path / "mavsdk.ulg"

    async def session() -> list:
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            await sdk.add_any_connection(f"udpout://127.0.0.1:{d.ready['offboard_local_port']}")
            drone = await sdk.first_autopilot(timeout_s=30.0)
            assert drone is not None
            lf = LogFilesAsync(drone)
            entries = await lf.get_entries()
            async for _result, _progress in lf.download_log_file(entries[0], str(out)):
                pass
            return entries

    try:
        entries = asyncio.run(asyncio.wait_for(session(), 90))
    finally:
        d.close()
        sitl.close()
    assert len(entries) == 1 and entries[0].size_bytes == log.stat().st_size
    assert out.read_bytes() == log.read_bytes()
