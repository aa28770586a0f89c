"""attctl.params.store: the per-vehicle parameter file (format, validation, atomic and background writes)."""

from __future__ import annotations

from pathlib import Path

import pytest

from attctl.params.store import ParamStore, ParamStoreError, default_path, parse, render


def test_default_location_is_per_user_state_keyed_by_sysid() -> None:
    assert default_path(3, {"XDG_STATE_HOME": "/x/state", "HOME": "/home/u"}) == Path("/x/state/attctl/params-3.yaml")
    assert default_path(1, {"HOME": "/home/u"}) == Path("/home/u/.local/state/attctl/params-1.yaml")


def test_round_trip_and_human_readable(tmp_path: Path) -> None:
    st = ParamStore(tmp_path / "sub" / "p.yaml", sysid=2)
    assert st.load() == {}  # no file yet: nothing stored
    st.save({"ATC_K2": 0.5, "ATC_K1": 3.0})
    text = st.path.read_text()
    assert text.startswith("# attctl parameters of vehicle 2")
    assert text.index("ATC_K1") < text.index("ATC_K2")  # the parameter table's order
    assert st.load() == {"ATC_K1": 3.0, "ATC_K2": 0.5}
    assert not list(st.path.parent.glob(".*.tmp"))  # no temporary file left behind


@pytest.mark.parametrize("text,problem", [
    ("", "empty or truncated"),
    ("version: 1\nparams: {ATC_K1: 3.0\n", "not valid YAML"),
    ("version: 2\nparams: {}\n", "version 2"),
    ("version: 1\nparams: {ATC_NOPE: 1.0}\n", "unknown parameter 'ATC_NOPE'"),
    ("version: 1\nparams: {ATC_K1: fast}\n", "ATC_K1: expected a finite number"),
    ("version: 1\nparams: {ATC_K1: .nan}\n", "ATC_K1: expected a finite number"),
    ("version: 1\nparams: [1, 2]\n", "'params' must be a mapping"),
    ("version: 1\nextra: 1\n", "unknown key(s) extra"),
])
def test_broken_files_are_refused_naming_file_and_problem(tmp_path: Path, text: str, problem: str) -> None:
    p = tmp_path / "params-1.yaml"
    p.write_text(text)
    with pytest.raises(ParamStoreError) as exc:
        ParamStore(p, 1).load()
    assert str(p) in str(exc.value) and problem in str(exc.value)


def test_non_utf8_file_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "params-1.yaml"
    p.write_bytes(b"version: 1\nparams: {ATC_K1: \xff}\n")
    with pytest.raises(ParamStoreError, match="not UTF-8"):
        ParamStore(p, 1).load()


def test_background_writes_keep_the_newest_and_close_flushes(tmp_path: Path) -> None:
    st = ParamStore(tmp_path / "p.yaml", 1)
    for k in range(50):
        st.save_async({"ATC_K1": 1.0 + k})
    st.close()
    assert st.load() == {"ATC_K1": 50.0}
    assert 1 <= st.saves <= 50 and not st.errors


def test_a_write_failure_is_recorded_not_raised(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("x")
    st = ParamStore(blocker / "p.yaml", 1)  # its directory cannot be created, even by root
    st.save_async({"ATC_K1": 2.0})
    assert st.flush(5.0)
    assert st.errors and "cannot write" in st.errors[0]
    with pytest.raises(OSError):
        st.check_writable()
    st.close()


def test_render_parse_identity_for_every_parameter() -> None:
    from attctl.params.table import PARAMS

    values = {p.name: float(p.lo) for p in PARAMS}
    assert parse(render(values, 1), "x") == values
