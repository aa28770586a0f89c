"""attctl.params.store against hostile files and directories (issue 24, findings 5 and 9): an alias bomb in the
parameter file is refused at once; a write never follows a link planted at a temporary name or the final path;
the file keeps its mode (a new one: 0644 less the umask); nothing is left behind on failure."""

from __future__ import annotations

import os
import stat
import threading
from pathlib import Path

import pytest

from attctl.params.store import ParamStore, ParamStoreError, write_atomic

BOMB = ("version: 1\nsysid: 1\nparams:\n  ATC_K1: [&a [lol,lol,lol,lol,lol,lol,lol,lol,lol],\n" +
        "".join(f"    &{c} [{','.join([f'*{p}'] * 9)}],\n" for p, c in zip("abcdefgh", "bcdefghi", strict=True)) +
        "    *i]\n")


def _load_bounded(st: ParamStore, timeout: float = 30.0) -> BaseException | object:
    out: list[object] = []

    def run() -> None:
        try:
            out.append(st.load())
        except BaseException as exc:
            out.append(exc)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), f"load() still running after {timeout} s"
    return out[0]


def test_alias_bomb_in_the_parameter_file_is_refused_at_once(tmp_path: Path) -> None:
    p = tmp_path / "params-1.yaml"
    p.write_text(BOMB)
    assert len(BOMB) < 500
    exc = _load_bounded(ParamStore(p, 1))
    assert isinstance(exc, ParamStoreError), exc
    msg = str(exc)
    assert f"parameter file {p}: line 4, column 12: YAML anchor &a refused" in msg and len(msg) < 400, msg


def test_huge_values_in_the_parameter_file_give_short_messages(tmp_path: Path) -> None:
    p = tmp_path / "params-1.yaml"
    for text, start in [
        ("version: 1\nparams:\n  ATC_K1: [" + ",".join(["1"] * 50_000) + "]\n", "ATC_K1: expected a finite number"),
        ("version: [" + ",".join(["2"] * 50_000) + "]\n", "version [2, 2"),
        ("version: 1\nparams:\n  ? '" + "N" * 100_000 + "'\n  : 1\n", "unknown parameter 'NNN"),
    ]:
        p.write_text(text)
        with pytest.raises(ParamStoreError) as exc:
            ParamStore(p, 1).load()
        assert start in str(exc.value) and len(str(exc.value)) < 600, str(exc.value)[:300]


def test_planted_link_at_the_old_predictable_temp_name_is_not_followed(tmp_path: Path) -> None:
    """The old writer opened `.NAME.<pid>.tmp` with O_CREAT | O_TRUNC: a link planted there had its target
    overwritten. Now the temporary name is random and opened O_EXCL | O_NOFOLLOW."""
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    p = tmp_path / "params-1.yaml"
    planted = tmp_path / f".{p.name}.{os.getpid()}.tmp"
    planted.symlink_to(victim)
    ParamStore(p, 1).save({"ATC_K1": 3.0})
    assert victim.read_text() == "precious\n"
    assert planted.is_symlink() and os.readlink(planted) == str(victim)  # left as it was
    assert not p.is_symlink() and ParamStore(p, 1).load() == {"ATC_K1": 3.0}


def test_planted_link_at_the_final_path_is_replaced_not_followed(tmp_path: Path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    p = tmp_path / "params-1.yaml"
    p.symlink_to(victim)
    write_atomic(p, "version: 1\nparams: {}\n")
    assert victim.read_text() == "precious\n"
    assert not p.is_symlink() and p.read_text() == "version: 1\nparams: {}\n"


def test_new_file_is_0644_less_the_umask_and_an_existing_mode_is_kept(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        p = tmp_path / "a.yaml"
        write_atomic(p, "x: 1\n")
        assert stat.S_IMODE(p.stat().st_mode) == 0o644  # parameters are not secret: as before the change
        os.umask(0o077)
        q = tmp_path / "b.yaml"
        write_atomic(q, "x: 1\n")
        assert stat.S_IMODE(q.stat().st_mode) == 0o600  # a private umask is honoured
    finally:
        os.umask(old)
    os.chmod(p, 0o600)
    write_atomic(p, "x: 2\n")
    assert stat.S_IMODE(p.stat().st_mode) == 0o600 and p.read_text() == "x: 2\n"  # a chmod by the user stays


def test_failed_write_leaves_the_file_and_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "params-1.yaml"
    target.mkdir()  # the rename cannot replace a directory
    with pytest.raises(OSError):
        write_atomic(target, "version: 1\n")
    assert target.is_dir() and sorted(x.name for x in tmp_path.iterdir()) == ["params-1.yaml"]
