"""The README cannot rot: every ```sh block in it runs here, from the repository root, as a user
would type it (with the project's .venv/bin first on PATH), each bounded in time.

The blocks use the default ports (4560, 14550, 18570, 14540/14580, 7447); the other tests use
ephemeral ports, so they do not collide.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
BLOCKS = re.findall(r"```sh\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_the_two_commands() -> None:
    text = README.read_text()
    assert "make demo" in text and "make test" in text
    quick = text.split("## Quick start", 1)[1].split("##", 1)[0]
    assert "make demo" in quick and "make test" in quick


def test_readme_mavproxy_commands_are_the_e2e_ones() -> None:
    e2e = (ROOT / "tests" / "e2e" / "test_mavproxy.py").read_text()
    head = "mavproxy.py --master=udpin:127.0.0.1:14550 --default-modules=param,mode,arm,link,cmdlong\n"
    assert head.strip().split(" ", 1)[1].split(" ")[1] in e2e  # the same module list
    block = README.read_text().split(head, 1)[1].split("```", 1)[0]
    for line in block.strip().splitlines():
        cmd = line.split("#", 1)[0].strip()
        if cmd:
            assert f'c.sendline("{cmd}")' in e2e, cmd


@pytest.mark.parametrize("i", range(len(BLOCKS)))
def test_readme_sh_block_runs(i: int, tmp_path: Path) -> None:
    block = BLOCKS[i]
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    out = subprocess.run(["bash", "-c", block], cwd=ROOT, env=env, capture_output=True, text=True, timeout=180,
                         start_new_session=True)
    text = out.stdout + out.stderr
    assert out.returncode == 0, f"block {i} exited {out.returncode}:\n{block}\n--- output ---\n{text[-3000:]}"
    assert "Traceback" not in text, f"block {i}:\n{block}\n--- output ---\n{text[-3000:]}"
