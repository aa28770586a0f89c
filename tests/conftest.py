"""Shared fixtures. Helpers that are not fixtures live in tests/testkit.py (`import testkit` works from
every test: pytest puts this directory on sys.path when it loads this file)."""

from __future__ import annotations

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
