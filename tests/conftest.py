"""Shared fixtures. Helpers that are not fixtures live in tests/testkit.py (`import testkit` works from
every test: pytest puts this directory on sys.path when it loads this file)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from testkit import Harness


@pytest.fixture
def harness(tmp_path: Path) -> Iterator[Harness]:
    """Starts the SITL / daemon / ground stations of one test (attctl.procs underneath); at teardown
    every child is stopped (SIGINT, bounded wait, SIGKILL of its group) and every socket closed."""
    h = Harness(tmp_path)
    try:
        yield h
    finally:
        h.close()


@pytest.fixture(autouse=True, scope="session")
def _private_state_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Every daemon a test starts keeps its parameter file in a private directory (never the user's
    ~/.local/state/attctl, never shared between tests that do not ask for it)."""
    old = os.environ.get("XDG_STATE_HOME")
    path = tmp_path_factory.mktemp("xdg-state")
    os.environ["XDG_STATE_HOME"] = str(path)
    yield path
    if old is None:
        os.environ.pop("XDG_STATE_HOME", None)
    else:
        os.environ["XDG_STATE_HOME"] = old


@pytest.fixture(autouse=True)
def _fresh_params(_private_state_dir: Path) -> Iterator[None]:
    """Parameter files written by one test's daemons are gone before the next test."""
    yield
    for f in (_private_state_dir / "attctl").glob("params-*.yaml"):
        f.unlink()
