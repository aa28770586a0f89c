"""Hostile files against the real programs (issue 24, findings 4, 5 and 9).

- A YAML alias bomb of a few hundred bytes (config file, parameter file; the plant's and the Monte Carlo
  study's config) makes the program exit 2 at once with a short message naming the file and the line, in
  bounded memory (the child runs under an address-space limit; its own peak RSS is read from wait4).
- A signing key file others can read is refused (exit 2, naming the file, its mode and `chmod 600`); a
  private one works: signed traffic is answered, unsigned refused.
- A parameter write never follows a link planted where the daemon writes: neither at the old predictable
  temporary name `.NAME.<pid>.tmp` nor at the final path.
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from testkit import PY, ROOT, Harness, recv

MAV = mavutil.mavlink
#: Address-space limit of the children that read a bomb: a normal `attctl run --check-config` needs ~250 MB
#: of address space (42 MB resident); an expanding bomb passes 600 MB of RSS within 12 s.
CHILD_AS_LIMIT = 2 << 30
#: The bound on a refused bomb's peak RSS (a normal start-up peaks at ~45 MB).
RSS_LIMIT_KB = 200 * 1024


def _bomb(key: str, indent: str = "") -> str:
    """9 levels of 9 aliases (9^9 leaves when expanded) as the value of `key`."""
    names = "abcdefghi"
    items = ['&a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    items += [f"&{c} [" + ",".join([f"*{p}"] * 9) + "]" for p, c in zip(names, names[1:], strict=False)]
    return f"{indent}{key}: [" + f",\n{indent}  ".join(items) + "]\n"


def _run_bounded(argv: list[str], tmp: Path, timeout: float = 30.0) -> tuple[int, str, int]:
    """Run argv (cwd: the repository) under CHILD_AS_LIMIT; (exit code, output, peak RSS in kB). Fails the
    test if it has not exited within `timeout` s (it is then killed with its process group)."""
    out_path = tmp / f"out-{time.monotonic_ns()}.txt"

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (CHILD_AS_LIMIT, CHILD_AS_LIMIT))

    with open(out_path, "wb") as out:
        proc = subprocess.Popen(argv, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                preexec_fn=limit, start_new_session=True)
    deadline = time.monotonic() + timeout
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid == proc.pid:
            proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here: keep Popen from waiting again
            return proc.returncode, out_path.read_text(errors="replace"), usage.ru_maxrss
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            os.wait4(proc.pid, 0)
            proc.returncode = -9
            pytest.fail(f"{argv[2:5]} still running after {timeout} s: {out_path.read_text(errors='replace')[-500:]}")
        time.sleep(0.05)


def test_alias_bomb_config_exits_2_at_once(tmp_path: Path) -> None:
    """The finding: 474 bytes hung `attctl run --check-config` (RSS past 500 MB at 12 s)."""
    daemon_cfg = tmp_path / "daemon-bomb.yaml"
    daemon_cfg.write_text(_bomb("mode"))
    sitl_cfg = tmp_path / "sitl-bomb.yaml"
    sitl_cfg.write_text("sim:\n" + _bomb("mode", "  "))
    mc_cfg = tmp_path / "mc-bomb.yaml"
    mc_cfg.write_text(_bomb("laws"))
    assert max(len(p.read_bytes()) for p in (daemon_cfg, sitl_cfg, mc_cfg)) < 500
    cases = [
        ([PY, "-m", "attctl", "run", "-c", str(daemon_cfg), "--check-config"], daemon_cfg, "line 1, column 8"),
        ([PY, "-m", "attctl", "run", "-c", str(daemon_cfg), "--set", "links.gcs_local_port=0",
          "--set", "links.offboard_local_port=0", "--duration", "5"], daemon_cfg, "line 1, column 8"),
        ([PY, "-m", "attctl", "sitl", "-c", str(sitl_cfg)], sitl_cfg, "line 2, column 10"),
        ([PY, "-m", "attctl", "montecarlo", "-c", str(mc_cfg), "--runs", "1"], mc_cfg, "line 1, column 8"),
    ]
    for argv, path, where in cases:
        rc, text, rss_kb = _run_bounded(argv, tmp_path)
        assert rc == 2, (argv, rc, text[-1500:])
        assert f"config file {path}: {where}: YAML anchor &a refused" in text, (argv, text[-1500:])
        assert "Traceback" not in text and len(text) < 2000, (argv, text[-1500:])
        assert rss_kb < RSS_LIMIT_KB, (argv, rss_kb)


def test_alias_bomb_parameter_file_exits_2_at_once(tmp_path: Path) -> None:
    pfile = tmp_path / "params-1.yaml"
    pfile.write_text("version: 1\nsysid: 1\nparams:\n" + _bomb("ATC_K1", "  "))
    for extra in (["--check-config"], ["--set", "links.gcs_local_port=0", "--set", "links.offboard_local_port=0",
                                       "--set", "links.sim=udpout:127.0.0.1:9", "--duration", "5"]):
        rc, text, rss_kb = _run_bounded([PY, "-m", "attctl", "run", "--params", str(pfile), *extra], tmp_path)
        assert rc == 2, (extra, rc, text[-1500:])
        assert f"parameter file {pfile}: line 4, column 12: YAML anchor &a refused" in text, text[-1500:]
        assert "Traceback" not in text and len(text) < 2000 and rss_kb < RSS_LIMIT_KB, (rss_kb, text[-1500:])


def _key(tmp_path: Path, mode: int, key: bytes = bytes(range(32))) -> Path:
    p = tmp_path / f"key-{mode:o}.bin"
    p.write_bytes(key)
    os.chmod(p, mode)
    return p


def test_key_file_others_can_read_is_exit_2_naming_file_and_fix(tmp_path: Path, harness: Harness) -> None:
    for mode in (0o644, 0o640, 0o604):
        key_file = _key(tmp_path, mode)
        out = subprocess.run([PY, "-m", "attctl", "run", "--check-config", "--set", f"signing.key_file={key_file}"],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, (mode, out.stderr[-1500:])
        assert f"signing.key_file: signing key file {key_file}: permissions {mode:04o} are too open" in out.stderr
        assert f"chmod 600 {key_file}" in out.stderr and "Traceback" not in out.stderr, out.stderr[-1500:]
    # a real start (not only --check-config) refuses it too, before it opens any link
    d = harness.daemon(harness.udp_socket().getsockname()[1], None, f"signing.key_file={_key(tmp_path, 0o644)}",
                       extra=["--duration", "10"], ready=False)
    assert d.wait(60) == 2, d.text()[-1500:]
    assert "0644 are too open" in d.text() and "chmod 600" in d.text() and "stopped: rotors" not in d.text()


def test_private_key_file_works_signed_answered_unsigned_refused(tmp_path: Path, harness: Harness) -> None:
    key = bytes(range(32))
    key_file = _key(tmp_path, 0o600, key)
    sitl = harness.sitl("sim.speed=1.0")
    m = harness.gcs()
    d = harness.daemon(sitl, m, f"signing.key_file={key_file}")
    assert m.wait_heartbeat(timeout=10)
    m.mav.param_set_send(1, 1, b"ATC_K1", 5.0, MAV.MAV_PARAM_TYPE_REAL32)  # unsigned: refused
    m.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)
    m.mav.param_request_read_send(1, 1, b"ATC_K1", -1)  # same socket, same order: after the unsigned write
    p = recv(m, "PARAM_VALUE", 5, lambda x: x.param_id == "ATC_K1")
    assert p is not None and p.param_value == 2.0
    m.mav.param_set_send(1, 1, b"ATC_K1", 4.0, MAV.MAV_PARAM_TYPE_REAL32)
    assert recv(m, "PARAM_VALUE", 5, lambda x: x.param_id == "ATC_K1" and x.param_value == 4.0) is not None
    assert d.stop() == 0


def _wait_for(cond, what: str, timeout: float = 15.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"never: {what}")


def _stored(path: Path) -> str:
    try:
        return "" if path.is_symlink() else path.read_text()
    except OSError:
        return ""


def test_param_set_never_follows_planted_links(tmp_path: Path, harness: Harness) -> None:
    """Someone who can write the parameter directory plants, once the daemon runs, a link at the temporary
    name the old writer used (`.params-1.yaml.<pid>.tmp`: it opened it O_TRUNC and wrote through the link)
    and one at the final path. After a PARAM_SET both targets are untouched, the parameter file is a
    regular file with the new value, the daemon keeps working."""
    state = tmp_path / "state"
    state.mkdir()
    pfile = state / "params-1.yaml"
    victim_tmp, victim_final = tmp_path / "victim-tmp.txt", tmp_path / "victim-final.txt"
    victim_tmp.write_text("not yours (1)\n")
    victim_final.write_text("not yours (2)\n")
    gcs = harness.gcs()
    d = harness.daemon(harness.sitl("sim.speed=1.0"), gcs, extra=["--params", str(pfile)])
    assert "parameters: no file at" in d.text()
    planted_tmp = state / f".{pfile.name}.{d.pid}.tmp"
    planted_tmp.symlink_to(victim_tmp)
    pfile.symlink_to(victim_final)
    assert recv(gcs, "HEARTBEAT", timeout=10) is not None
    gcs.mav.param_set_send(1, 1, b"ATC_K1", 3.25, MAV.MAV_PARAM_TYPE_REAL32)
    assert recv(gcs, "PARAM_VALUE", 5, lambda x: x.param_id == "ATC_K1" and x.param_value == 3.25) is not None
    _wait_for(lambda: "ATC_K1: 3.25" in _stored(pfile), "the parameter file holds ATC_K1: 3.25")
    assert victim_tmp.read_text() == "not yours (1)\n" and victim_final.read_text() == "not yours (2)\n"
    assert not pfile.is_symlink() and planted_tmp.is_symlink()
    gcs.mav.param_set_send(1, 1, b"ATC_K1", 3.5, MAV.MAV_PARAM_TYPE_REAL32)  # and again: still a plain write
    _wait_for(lambda: "ATC_K1: 3.5" in _stored(pfile), "the parameter file holds ATC_K1: 3.5")
    assert victim_tmp.read_text() == "not yours (1)\n" and victim_final.read_text() == "not yours (2)\n"
    assert sorted(x.name for x in state.iterdir()) == sorted([pfile.name, planted_tmp.name])  # no temp left
    assert d.stop() == 0
