"""The README and the docs cannot rot: every ```sh block in README.md and in docs/*.md runs here, from the
repository root, as a user would type it (with the project's .venv/bin first on PATH), each bounded in time;
every relative link points at a file that exists; the README stays short enough for a newcomer.

The blocks use the default ports (4560, 14550, 18570, 14540/14580, 7447); the other tests use
ephemeral ports, so they do not collide. Blocks run in page order (README.md, then docs/*.md sorted), and
in their order within a page.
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
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
README_MAX_LINES = 300


def _blocks() -> list[tuple[str, str]]:
    """(id, block) for every ```sh block: id is "README.md#1", "docs/telemetry.md#2", ... (1-based per page)."""
    out = []
    for page in PAGES:
        rel = page.relative_to(ROOT).as_posix()
        for n, block in enumerate(re.findall(r"```sh\n(.*?)```", page.read_text(), flags=re.S), start=1):
            out.append((f"{rel}#{n}", block))
    return out


BLOCKS = _blocks()


def test_readme_has_the_two_commands() -> None:
    text = README.read_text()
    assert "make demo" in text and "make test" in text
    quick = text.split("## Quick start", 1)[1].split("##", 1)[0]
    assert "make demo" in quick and "make test" in quick


def test_readme_mavproxy_commands_are_the_e2e_ones() -> None:
    e2e = (ROOT / "tests" / "e2e" / "test_mavproxy.py").read_text()
    head = "mavproxy.py --master=udpin:127.0.0.1:14550 --default-modules=param,mode,arm,link,cmdlong\n"
    assert head.strip().split(" ", 1)[1].split(" ")[1] in e2e  # the same module list
    holders = [page for page in PAGES if head in page.read_text()]
    assert holders, "no page shows the MAVProxy command block"
    for page in holders:
        block = page.read_text().split(head, 1)[1].split("```", 1)[0]
        for line in block.strip().splitlines():
            cmd = line.split("#", 1)[0].strip()
            if cmd:
                assert f'c.sendline("{cmd}")' in e2e, f"{page.name}: {cmd}"


def test_readme_is_short() -> None:
    n = len(README.read_text().splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}): move reference to docs/"


def _links(text: str) -> list[str]:
    """Targets of the Markdown links and images in text, outside code (fenced blocks and inline spans)."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    text = re.sub(r"`[^`\n]*`", "code", text)
    return re.findall(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", text)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_readme_relative_links_resolve(page: Path) -> None:
    missing = []
    for target in _links(page.read_text()):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # http(s), mailto, ...; an anchor within the page
        path = target.split("#", 1)[0]
        if not (page.parent / path).exists():
            missing.append(target)
    assert not missing, f"{page.relative_to(ROOT)}: links to missing files: {missing}"


def test_readme_links_checker_finds_links() -> None:
    """The checker itself: it sees links and images, and not what is inside code."""
    text = "[a](docs/x.md) ![](docs/p.png) `[c](not/a/link)`\n```sh\n[d](nor/this)\n```\n[e](https://x.org)"
    assert _links(text) == ["docs/x.md", "docs/p.png", "https://x.org"]
    assert any("docs/" in t for t in _links(README.read_text()))


@pytest.mark.parametrize("block_id", [b[0] for b in BLOCKS])
def test_readme_sh_block_runs(block_id: str, tmp_path: Path) -> None:
    block = dict(BLOCKS)[block_id]
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    out = subprocess.run(["bash", "-c", block], cwd=ROOT, env=env, capture_output=True, text=True, timeout=180,
                         start_new_session=True)
    text = out.stdout + out.stderr
    assert out.returncode == 0, f"block {block_id} exited {out.returncode}:\n{block}\n--- output ---\n{text[-3000:]}"
    assert "Traceback" not in text, f"block {block_id}:\n{block}\n--- output ---\n{text[-3000:]}"
