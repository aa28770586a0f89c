"""attctl.config.schema against hostile YAML (issue 24, finding 5): alias bombs, anchors, deep nesting, huge
values and files are refused at once with a short message naming the file and the line; shipped files load."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from attctl.config import schema
from attctl.config.schema import ConfigError, load_config, parse_set, read_yaml
from attctl.config.sections import AttctlConfig

#: The message bound these tests hold every error to (schema clips at 2000; values at 200).
SHORT = 2000


def alias_bomb(key: str = "mode", levels: int = 9) -> str:
    """A billion-laughs document of a few hundred bytes: 9 levels of 9 aliases → 9^9 leaves if expanded,
    placed under `key` where a string is expected (so a repr() of it ends up in the message)."""
    names = "abcdefghijklmnopqrstuvwxyz"[:levels]
    items = ['&a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    items += [f"&{c} [" + ",".join([f"*{p}"] * 9) + "]" for p, c in zip(names, names[1:], strict=False)]
    return f"{key}: [" + ",\n  ".join(items) + "]\n"


def _bounded(fn, timeout: float = 30.0) -> BaseException | object:
    """fn()'s result or exception, failing the test if it has not returned within `timeout` s (a hang)."""
    out: list[object] = []

    def run() -> None:
        try:
            out.append(fn())
        except BaseException as exc:
            out.append(exc)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), f"still running after {timeout} s"
    return out[0]


def test_alias_bomb_in_a_config_file_is_refused_at_once(tmp_path: Path) -> None:
    p = tmp_path / "bomb.yaml"
    p.write_text(alias_bomb())
    assert len(p.read_bytes()) < 500
    exc = _bounded(lambda: load_config(AttctlConfig, p))
    assert isinstance(exc, ConfigError), exc
    msg = str(exc)
    assert len(msg) < 400, msg
    assert f"config file {p}" in msg and "line 1, column 8" in msg and "anchor &a" in msg, msg
    assert "write the value out" in msg


@pytest.mark.parametrize("text,line,what", [
    ("controller: &c {k1: 2}\n", 1, "anchor &c"),
    ("controller:\n  k1: *undefined\n", 2, "alias *undefined"),
    ("base: &b {k1: 2}\ncontroller:\n  <<: *b\n", 1, "anchor &b"),  # merge keys need anchors: refused too
    ("controller:\n  k1: !!float &x 2\n", 2, "anchor &x"),
])
def test_anchors_and_aliases_are_refused_naming_the_line(tmp_path: Path, text: str, line: int, what: str) -> None:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        read_yaml(p)
    assert str(p) in str(exc.value) and f"line {line}," in str(exc.value) and what in str(exc.value), exc.value


def test_alias_in_a_set_value_is_refused() -> None:
    with pytest.raises(ConfigError, match="controller.k1: cannot parse value '\\*x'.*alias"):
        parse_set(["controller.k1=*x"])


def test_deep_nesting_is_refused_not_a_recursion_error(tmp_path: Path) -> None:
    p = tmp_path / "deep.yaml"
    p.write_text("mode: " + "[" * 50_000 + "]" * 50_000 + "\n")
    with pytest.raises(ConfigError, match=f"line 1, column .*: nested more than {schema.MAX_YAML_DEPTH} levels"):
        read_yaml(p)


def test_a_value_yaml_cannot_build_is_a_config_error(tmp_path: Path) -> None:
    """PyYAML raises plain ValueError for an int of > 4300 digits or an impossible date: still exit 2."""
    for text in ("controller:\n  k1: " + "9" * 5000 + "\n", "controller:\n  k1: 2001-13-45\n"):
        p = tmp_path / "v.yaml"
        p.write_text(text)
        with pytest.raises(ConfigError, match="cannot read a value") as exc:
            load_config(AttctlConfig, p)
        assert len(str(exc.value)) < SHORT


def test_huge_values_give_short_messages(tmp_path: Path) -> None:
    """No alias needed: a 50 000-item list or a 200 kB string where a string / number is expected."""
    cases = {
        "list": ("mode: [" + ", ".join(["x"] * 50_000) + "]\n", "mode: expected a string, got ['x', 'x'"),
        "string": ("controller:\n  k1: '" + "y" * 200_000 + "'\n", "controller.k1: expected a number, got 'yyy"),
        "key": ("? '" + "k" * 200_000 + "'\n: 1\n", "kkkk"),  # a long key needs the explicit form
        "nested": ("controller:\n  k1: " + "[" * 20 + "1" + "]" * 20 + "\n", "controller.k1: expected a number"),
    }
    for name, (text, start) in cases.items():
        p = tmp_path / f"{name}.yaml"
        p.write_text(text)
        with pytest.raises(ConfigError) as exc:
            load_config(AttctlConfig, p)
        assert start in str(exc.value) and len(str(exc.value)) < SHORT, (name, str(exc.value)[:300])


def test_oversized_file_is_refused_without_parsing(tmp_path: Path) -> None:
    p = tmp_path / "big.yaml"
    p.write_text("# " + "x" * schema.MAX_YAML_BYTES + "\n")
    with pytest.raises(ConfigError, match=f"config file {p}: larger than {schema.MAX_YAML_BYTES} bytes"):
        read_yaml(p)
    with pytest.raises(ConfigError, match="larger than"):  # an endless file (a device) is cut off as well
        read_yaml("/dev/zero")


def test_short_repr_is_bounded_and_cheap_on_a_shared_structure() -> None:
    """The structure an alias bomb builds (9^9 leaves through shared lists) is quoted in a few hundred chars
    and at once; a plain repr() would take minutes and gigabytes."""
    leaf: list = ["lol"] * 9
    for _ in range(9):
        leaf = [leaf] * 9
    text = _bounded(lambda: schema.short_repr(leaf))
    assert isinstance(text, str) and text.startswith("[[[") and len(text) <= schema.MAX_VALUE_REPR
    assert schema.short_repr("z" * 10_000).startswith("'zzz") and len(schema.short_repr("z" * 10_000)) <= 200


def test_config_error_messages_are_clipped() -> None:
    assert len(str(ConfigError("k: " + "x" * 100_000))) == schema.MAX_MESSAGE


def test_every_shipped_yaml_file_still_loads() -> None:
    """The shipped configs take no anchors or aliases, so refusing them costs nothing."""
    names = [t.name for t in schema.packaged_configs().iterdir() if t.name.endswith(".yaml")]
    assert "default.yaml" in names and "montecarlo.yaml" in names
    for name in names:
        assert isinstance(read_yaml(schema.packaged_config(name)), dict), name
