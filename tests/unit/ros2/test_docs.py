"""The README's rclpy example is the code docs/ros2.md runs (its ```sh block, run by
tests/integration/test_readme.py against the SITL, the daemon and `attctl ros2`), and it is at most 10 lines."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def test_readme_example_is_the_tested_one() -> None:
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## ROS 2", 1)[1]
    [example] = re.findall(r"```python\n(.*?)```", section.split("\n## ", 1)[0], flags=re.S)
    docs = (ROOT / "docs" / "ros2.md").read_text()
    [block] = re.findall(r"```sh\n(.*?)```", docs, flags=re.S)
    [script] = re.findall(r"<<'EOF'\n(.*?)^EOF$", block, flags=re.S | re.M)
    assert example == script
    assert len(example.strip().splitlines()) <= 10
