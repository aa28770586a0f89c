"""Strict configuration, through the real CLI: every class of bad input exits 2 naming the key."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from attctl.config.schema import ConfigError, load_config, parse_set, to_dict
from attctl.config.sections import AttctlConfig

ROOT = Path(__file__).resolve().parents[3]
ATTCTL = ROOT / ".venv" / "bin" / "attctl"


def attctl(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    """Run the real `attctl` console script (or `python -m attctl` if the venv script is absent)."""
    cmd = [str(ATTCTL)] if ATTCTL.exists() else [sys.executable, "-m", "attctl"]
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)


def paper(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    return attctl("paper", "--no-plots", "--duration", "1", "--out", str(tmp_path / "out"), *extra)


BAD_SETS = [
    # (override, text the message must contain)
    ("unknown", "foo=1", "foo"),
    ("unknown", "controller.kk=1", "controller.kk"),
    ("unknown", "airframe.inertia.x=1", "airframe.inertia"),
    ("type", "controller.k1=abc", "controller.k1"),
    ("type", "controller.lockstep=3", "controller.lockstep"),
    ("type", "links.sysid=1.5", "links.sysid"),
    ("type", "airframe.inertia=[1,2]", "airframe.inertia"),
    ("type", "controller=5", "controller"),
    ("type", "controller.cpu_affinity=[a]", "controller.cpu_affinity"),
    ("range", "controller.k1=-1", "controller.k1"),
    ("range", "controller.smoothing_width=0", "controller.smoothing_width"),
    ("range", "controller.rate_hz=5000", "controller.rate_hz"),
    ("range", "airframe.rotor_speed_max=0.5", "airframe.rotor_speed_max"),
    ("range", "airframe.rotor_speed_min=1e9", "airframe.rotor_speed_min"),
    ("range", "airframe.rotor_speed_min=500.0", "rotor_speed_min"),
    ("range", "controller.law=pid", "controller.law"),
    ("nonfinite", "controller.k1=.inf", "controller.k1"),
    ("nonfinite", "controller.k2=.nan", "controller.k2"),
    ("nonfinite", "airframe.inertia=[.inf,1,1]", "airframe.inertia[0]"),
    ("nonfinite", "airframe.mass=-.inf", "airframe.mass"),
    ("exponent", "controller.exponent=2/7", "controller.exponent"),
    ("exponent", "controller.exponent=1/2", "controller.exponent"),
    ("exponent", "controller.exponent=7/5", "controller.exponent"),
    ("exponent", "controller.exponent=1", "controller.exponent"),
    ("exponent", "controller.exponent=0", "controller.exponent"),
    ("exponent", "controller.exponent=-1/7", "controller.exponent"),
    ("exponent", "controller.exponent=abc", "controller.exponent"),
    ("syntax", "controller.k1", "controller.k1"),
]


@pytest.mark.parametrize("kind, item, key", BAD_SETS, ids=[f"{k}:{s}" for k, s, _ in BAD_SETS])
def test_bad_set_exits_2_naming_key(tmp_path: Path, kind: str, item: str, key: str) -> None:
    r = paper(tmp_path, "--set", item)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert key in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "out" / "metrics.json").exists()


def _write(tmp_path: Path, name: str, data: bytes | str) -> Path:
    p = tmp_path / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


@pytest.mark.parametrize("name, text, key", [
    ("unclosed.yaml", "controller:\n  k1: [1\n", "unclosed.yaml"),
    ("tabs.yaml", "controller:\n\tk1: 2\n", "tabs.yaml"),
    ("list.yaml", "- 1\n- 2\n", "list.yaml"),
    ("scalar.yaml", "just a string\n", "scalar.yaml"),
    ("badkey.yaml", "controller:\n  k1: 2\n  gain: 3\n", "controller.gain"),
    ("badval.yaml", "airframe:\n  drag: [0.1, 0.1, .nan]\n", "airframe.drag[2]"),
    ("badexp.yaml", "controller:\n  exponent: 4/7\n", "controller.exponent"),
    ("nullsection.yaml", "controller:\n", "controller"),
])
def test_bad_file_exits_2(tmp_path: Path, name: str, text: str, key: str) -> None:
    r = paper(tmp_path, "-c", str(_write(tmp_path, name, text)))
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert key in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_non_utf8_file_exits_2(tmp_path: Path) -> None:
    r = paper(tmp_path, "-c", str(_write(tmp_path, "binary.yaml", b"\xff\xfe\x00controller: 1\n")))
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "binary.yaml" in r.stderr and "Traceback" not in r.stderr


def test_missing_file_exits_2(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-config.yaml"
    r = paper(tmp_path, "-c", str(missing))
    assert r.returncode == 2
    assert "no-such-config.yaml" in r.stderr and "Traceback" not in r.stderr
    r = paper(tmp_path, "-c", str(tmp_path))  # a directory
    assert r.returncode == 2 and "Traceback" not in r.stderr


@pytest.mark.parametrize("args, key", [
    (["--dt", "1"], "--dt"),
    (["--dt", "nan"], "--dt"),
    (["--duration", "0.1"], "--duration"),
    (["--duration", "abc"], "--duration"),
    (["--bogus"], "--bogus"),
])
def test_bad_paper_arguments_exit_2(tmp_path: Path, args: list[str], key: str) -> None:
    r = attctl("paper", "--no-plots", "--out", str(tmp_path / "out"), *args)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert key in r.stderr and "Traceback" not in r.stderr


def test_good_overrides_and_file_take_effect(tmp_path: Path) -> None:
    cfg = _write(tmp_path, "ok.yaml", "controller:\n  k1: 3.0\n  exponent: 3/5\n")
    r = paper(tmp_path, "-c", str(cfg), "--set", "controller.k2=1.5")
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    s = (1 + 3 / 5) / 2
    assert doc["lyapunov"]["k_bar"] == pytest.approx(2**s * 1.5)  # min(k1, k2) = k2 = 1.5
    assert doc["lyapunov"]["M"] == pytest.approx(3.0 * (s * 0.01) ** s * 2.718281828459045 ** (-s))


def test_exponent_notation_number_accepted(tmp_path: Path) -> None:
    r = paper(tmp_path, "--set", "controller.k1=3e0")
    assert r.returncode == 0, r.stderr


def test_default_yaml_equals_embedded_defaults() -> None:
    on_disk = yaml.safe_load((ROOT / "configs" / "default.yaml").read_text())
    assert on_disk == to_dict(AttctlConfig())
    assert load_config(AttctlConfig, ROOT / "configs" / "default.yaml") == AttctlConfig()


def test_set_parsing_in_process() -> None:
    assert parse_set(["a.b=1", "a.c=x", "d=[1, 2]"]) == {"a": {"b": 1, "c": "x"}, "d": [1, 2]}
    cfg = load_config(AttctlConfig, None, ["controller.law=cbsc", "airframe.inertia=[0.01, 0.02, 0.03]"])
    assert cfg.controller.law == "cbsc" and cfg.airframe.inertia == (0.01, 0.02, 0.03)
    for bad in (["=1"], ["a..b=1"], ["noequals"], ["a=1", "a.b=2"]):
        with pytest.raises(ConfigError):
            load_config(AttctlConfig, None, bad)
