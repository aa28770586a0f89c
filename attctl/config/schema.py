"""Strict configuration machinery: YAML → frozen dataclasses, validated, every error naming its key.

`field_` declares a dataclass field with its bounds / choices / check; `build` makes the dataclass
from a mapping (unknown keys, wrong types, non-finite numbers, out-of-range values → `ConfigError`
naming the dotted key; missing keys take the defaults); `load_config` reads an optional YAML file
(`read_yaml`) and applies `--set dotted.key=value` overrides (`parse_set`, values parsed as YAML
scalars); `to_dict` turns a dataclass tree back into plain values. YAML is read with a safe loader
that also takes `1e-3` as a float. `packaged_config(name)` finds the YAML files shipped as package
data (attctl/configs is a symlink to configs/) through importlib.resources in a source checkout, a
wheel and the Docker image alike.

No attctl section lives here: the daemon's is attctl.config.sections, the plant's sitl/config.py, the
Monte Carlo study's sitl/montecarlo/config.py.

Hostile files: every YAML document attctl reads (the daemon's, the plant's and the Monte Carlo config,
`--set` values, the parameter file of attctl.params.store) goes through `yaml_load`, which refuses
anchors and aliases (`&name`, `*name`: an alias bomb of a few hundred bytes expands to billions of
nodes) and nesting deeper than `MAX_YAML_DEPTH`, naming the line; `read_yaml_text` reads at most
`MAX_YAML_BYTES`. Error messages quote values through `short_repr` (at most `MAX_VALUE_REPR`
characters, computed without building the whole repr) and a `ConfigError` message is clipped to
`MAX_MESSAGE` characters.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import reprlib
import types
import typing
from collections.abc import Callable, Iterable
from dataclasses import field
from importlib.resources import files
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import yaml

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

T = TypeVar("T")

#: Longest quotation of a value in an error message (characters).
MAX_VALUE_REPR = 200
#: Longest `ConfigError` message (characters); longer ones are clipped.
MAX_MESSAGE = 2000
#: Largest YAML file read (bytes): attctl's files are a few kB; parsing 256 KiB of the worst kind (one
#: long flow list) took PyYAML 9-16 s and ~130 MB on a loaded 2-core machine: the bound keeps a hostile
#: file's cost bounded too.
MAX_YAML_BYTES = 256 * 1024
#: Deepest nesting of YAML collections (attctl's files nest four levels at most).
MAX_YAML_DEPTH = 32


def clip(text: str, limit: int = MAX_VALUE_REPR) -> str:
    """`text` cut to at most `limit` characters (the cut marked with '…')."""
    return text if len(text) <= limit else text[:max(0, limit - 1)] + "…"


_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxtuple = _REPR.maxlist = _REPR.maxarray = _REPR.maxset = _REPR.maxfrozenset = _REPR.maxdeque = 8
_REPR.maxdict = 6
_REPR.maxstring = _REPR.maxother = MAX_VALUE_REPR
_REPR.maxlong = 60


def short_repr(value: Any, limit: int = MAX_VALUE_REPR) -> str:
    """A repr() of `value` of at most `limit` characters, for error messages: nested collections are
    abbreviated (reprlib: 3 levels, 8 items each) so the cost is bounded whatever the value's size."""
    try:
        text = _REPR.repr(value)
    except Exception:
        text = f"<{type(value).__name__}>"
    return clip(text, limit)


class ConfigError(ValueError):
    """A configuration problem; the message names the offending key (clipped to `MAX_MESSAGE` characters)."""

    def __init__(self, message: object = "", *args: object) -> None:
        super().__init__(clip(str(message), MAX_MESSAGE), *args)


def field_(
    default: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    choices: Iterable[Any] | None = None,
    check: Callable[[Any], Any] | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with validation metadata.

    lo/hi bound numbers (inclusive; lo_open makes the lower bound exclusive),
    choices restricts values, check(value) may raise ValueError.
    """
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": tuple(choices) if choices else None,
            "check": check, "doc": doc}
    if isinstance(default, list | dict):
        return field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    if dataclasses.is_dataclass(default):
        return field(default_factory=lambda d=default: d, metadata=meta)
    return field(default=default, metadata=meta)


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _as_bool(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{key}: expected true or false, got {short_repr(value)}")
    return value


def _as_int(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ConfigError(f"{key}: expected an integer, got {short_repr(value)}")
    return value


def _as_float(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{key}: expected a number, got {short_repr(value)}")
    if not math.isfinite(float(value)):
        raise ConfigError(f"{key}: must be finite, got {short_repr(value)}")
    return float(value)


def _as_str(value: Any, key: str) -> str:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return str(value)
    if not isinstance(value, str):
        raise ConfigError(f"{key}: expected a string, got {short_repr(value)}")
    return value


_SCALARS: dict[Any, Callable[[Any, str], Any]] = {bool: _as_bool, int: _as_int, float: _as_float, str: _as_str}


def _coerce_sequence(value: Any, origin: Any, args: tuple, key: str) -> Any:
    if origin is list:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {short_repr(value)}")
        return [_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value)]
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{key}: expected a list of {len(args)} values, got {short_repr(value)}")
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
    return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Convert a YAML value to type `tp` or raise ConfigError naming `key`."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], key)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping, got {type(value).__name__}")
        return build(tp, value, key)
    if tp in _SCALARS:
        return _SCALARS[tp](value, key)
    if origin in (tuple, list):
        return _coerce_sequence(value, origin, args, key)
    raise ConfigError(f"{key}: unsupported type {_type_name(tp)}")


def _validate(value: Any, meta: typing.Mapping[str, Any], key: str) -> None:
    vals = value if isinstance(value, tuple | list) else (value,)
    for v in vals:
        if v is None:
            continue
        if meta.get("choices") and v not in meta["choices"]:
            opts = ", ".join(map(str, meta["choices"]))
            raise ConfigError(f"{key}: {short_repr(v)} is not one of {opts}")
        if isinstance(v, int | float) and not isinstance(v, bool):
            lo, hi = meta.get("lo"), meta.get("hi")
            if lo is not None and (v < lo or (meta.get("lo_open") and v == lo)):
                rel = ">" if meta.get("lo_open") else ">="
                raise ConfigError(f"{key}: {short_repr(v)} out of range (must be {rel} {lo})")
            if hi is not None and v > hi:
                raise ConfigError(f"{key}: {short_repr(v)} out of range (must be <= {hi})")
    check = meta.get("check")
    if check is not None and value is not None:
        try:
            check(value)
        except ValueError as exc:
            raise ConfigError(f"{key}: {exc}") from exc


def build(cls: type[T], data: dict[str, Any] | None, prefix: str = "") -> T:
    """Build dataclass `cls` from a mapping, strictly. Missing keys take defaults."""
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or 'config'}: expected a mapping")
    preset_defaults = getattr(cls, "preset_defaults", None)
    if callable(preset_defaults):  # a preset's values fill the keys `data` does not set
        data = {**preset_defaults(data), **data}
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            full = clip(f"{prefix}.{k}" if prefix else str(k))
            raise ConfigError(f"{full}: unknown key (known: {', '.join(sorted(names))})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}" if prefix else f.name
        if f.name in data:
            val = _coerce(data[f.name], hints[f.name], key)
        elif dataclasses.is_dataclass(hints[f.name]):
            val = build(hints[f.name], {}, key)
        else:
            continue
        _validate(val, f.metadata, key)
        kwargs[f.name] = val
    obj = cls(**kwargs)
    post = getattr(obj, "validate", None)
    if callable(post):
        try:
            post()
        except ValueError as exc:
            raise ConfigError(f"{prefix or 'config'}: {exc}") from exc
    return obj


def to_dict(obj: Any) -> Any:
    """A dataclass tree as plain YAML/JSON-able values."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    return obj


def parse_set(items: Iterable[str]) -> dict[str, Any]:
    """`--set a.b=v` strings → nested dict; values parsed as YAML scalars."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {short_repr(item)}: expected KEY=VALUE")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key or any(not part for part in key.split(".")):
            raise ConfigError(f"--set {short_repr(item)}: bad key")
        try:
            value = yaml_load(raw) if raw.strip() else ""
        except yaml.YAMLError as exc:
            raise ConfigError(f"{clip(key)}: cannot parse value {short_repr(raw)}: {describe_yaml_error(exc)}") \
                from exc
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{key}: conflicts with another --set")
            node = nxt
        node[parts[-1]] = value
    return out


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict merge, `over` winning."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


class YAMLRefused(yaml.MarkedYAMLError):
    """A YAML document attctl does not read (anchors or aliases, too deep, a value that cannot be built)."""


class _Loader(yaml.SafeLoader):
    """YAML 1.1 safe loader that also reads `1e-3` / `3e0` as floats (YAML 1.2 does; PyYAML alone would
    return the string '1e-3'), and refuses anchors and aliases and nesting deeper than MAX_YAML_DEPTH
    (`YAMLRefused` at the offending node): no alias bomb is ever expanded."""

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        """Compose one node (PyYAML's Composer), after checking it is neither an alias nor anchored and is
        not nested too deeply."""
        event = self.peek_event()
        mark: Any = event.start_mark
        refusal = "attctl files take no anchors (&name) or aliases (*name); write the value out in full"
        if isinstance(event, yaml.AliasEvent):
            raise YAMLRefused(None, None, f"YAML alias *{clip(str(event.anchor), 40)} refused: {refusal}", mark)
        anchor = getattr(event, "anchor", None)
        if anchor is not None:
            raise YAMLRefused(None, None, f"YAML anchor &{clip(str(anchor), 40)} refused: {refusal}", mark)
        if isinstance(event, yaml.SequenceStartEvent | yaml.MappingStartEvent):
            if self._depth >= MAX_YAML_DEPTH:
                raise YAMLRefused(None, None, f"nested more than {MAX_YAML_DEPTH} levels deep", mark)
            self._depth += 1
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1
        return super().compose_node(parent, index)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"""),
    list("-+0123456789"),
)


def yaml_load(text: str) -> Any:
    """Parse one YAML document with the project's loader (`_Loader`: safe, exponent floats, no anchors or
    aliases, bounded depth). Every failure is a `yaml.YAMLError` (a value PyYAML cannot build, e.g. an
    integer of more than 4300 digits or a bad date, is a `YAMLRefused` too)."""
    loader = _Loader(text)
    try:
        return loader.get_single_data()
    except yaml.YAMLError:
        raise
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        raise YAMLRefused(None, None, f"cannot read a value: {clip(str(exc))}", None) from exc
    finally:
        loader.dispose()


def describe_yaml_error(exc: yaml.YAMLError) -> str:
    """One bounded line for a YAML error: 'line L, column C: problem (context …)'."""
    if isinstance(exc, yaml.MarkedYAMLError):
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        what = clip(str(exc.problem or exc.context or "cannot be parsed"))
        if exc.context and exc.problem and exc.context_mark is not None:
            what += f" ({clip(str(exc.context), 80)} at line {exc.context_mark.line + 1})"
        return where + what
    return clip(str(exc) or type(exc).__name__)


def parse_yaml(text: str, where: str, error: type[ConfigError] = ConfigError) -> Any:
    """The YAML document in `text` (via `yaml_load`), or `error` naming `where` (e.g. 'config file x.yaml')
    and the line: 'not valid YAML: …' for a syntax error, '… refused …' for anchors, aliases, depth."""
    try:
        return yaml_load(text)
    except YAMLRefused as exc:
        raise error(f"{where}: {describe_yaml_error(exc)}") from None
    except yaml.YAMLError as exc:
        raise error(f"{where}: not valid YAML: {describe_yaml_error(exc)}") from None


def read_yaml_text(path: str | Path | Traversable, where: str, error: type[ConfigError] = ConfigError,
                   limit: int = MAX_YAML_BYTES) -> str:
    """The UTF-8 text of a YAML file, at most `limit` bytes, or `error` naming `where` (unreadable, too
    large, not UTF-8). FileNotFoundError propagates for callers to whom a missing file means something."""
    p = Path(path) if isinstance(path, str | os.PathLike) else path
    try:
        with p.open("rb") as f:
            data = f.read(limit + 1)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise error(f"{where}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise error(f"{where}: larger than {limit} bytes; attctl's files are a few kB (is it the right file?)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{where}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None


def packaged_configs() -> Traversable:
    """The directory of the configuration files shipped with attctl (package data `attctl/configs/`, the
    repository's configs/): a `pathlib.Path` for an installed or checked-out package."""
    return files("attctl") / "configs"


def packaged_config(name: str) -> Traversable:
    """One shipped configuration file, e.g. `packaged_config("montecarlo.yaml")` (see `packaged_configs`);
    `load_config` and `read_yaml` take it as they take a path."""
    return packaged_configs() / name


def read_yaml(path: str | Path | Traversable) -> dict[str, Any]:
    """Read a YAML mapping (`read_yaml_text`, `parse_yaml`), raising ConfigError naming the file for an
    unreadable, too large, malformed or refused file."""
    where = f"config file {path}"
    try:
        text = read_yaml_text(path, where)
    except FileNotFoundError as exc:
        raise ConfigError(f"{where}: {exc.strerror or exc}") from None
    data = parse_yaml(text, where)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: top level must be a mapping")
    return data


def load_config(cls: type[T], path: str | Path | Traversable | None = None, sets: Iterable[str] = ()) -> T:
    """Load `cls` from an optional YAML file plus `--set` overrides."""
    data = read_yaml(path) if path else {}
    data = merge(data, parse_set(sets))
    return build(cls, data)
