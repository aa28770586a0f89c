"""`attctl ros2`'s command line: usage errors (exit 2, naming the option) before anything is opened, and the
missing-extra error (exit 2, naming `pip install 'attctl[ros2]'`) where rclpy cannot be imported."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from attctl.cli import main

ROOT = Path(__file__).resolve().parents[3]


@pytest.mark.parametrize("argv, says", [
    (["--sysid", "0"], "--sysid"),
    (["--sysid", "256"], "--sysid"),
    (["--namespace", "no-slash"], "--namespace"),
    (["--namespace", "/a b"], "--namespace"),
    (["--mavlink", "udpin:0.0.0.0:14540"], "loopback only"),
    (["--duration", "-1"], "--duration"),
    (["--duration", "nan"], "--duration"),
])
def test_usage_errors_exit_2(argv: list[str], says: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["ros2", *argv]) == 2
    assert says in capsys.readouterr().err


def test_missing_rclpy_is_a_clear_error() -> None:
    """rclpy that cannot load (here: the PyPI wheels without their library path, the bootstrapper told it is
    done; or no rclpy at all) → exit 2 with the install command."""
    env = {k: v for k, v in os.environ.items() if k not in ("LD_LIBRARY_PATH", "AMENT_PREFIX_PATH", "PYTHONPATH")}
    env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"
    probe = subprocess.run([sys.executable, "-c", "import rclpy"], env=env, capture_output=True, timeout=120)
    if probe.returncode == 0:
        pytest.skip("rclpy loads here without any library path: the missing-extra error cannot be provoked")
    p = subprocess.run([sys.executable, "-m", "attctl", "ros2", "--duration", "1"], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert "pip install 'attctl[ros2]'" in p.stderr and "rclpy cannot be imported" in p.stderr
