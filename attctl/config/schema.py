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
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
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


class ConfigError(ValueError):
    """A configuration problem; the message names the offending key."""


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
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    return value


def _as_int(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    return value


def _as_float(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{key}: expected a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise ConfigError(f"{key}: must be finite, got {value!r}")
    return float(value)


def _as_str(value: Any, key: str) -> str:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return str(value)
    if not isinstance(value, str):
        raise ConfigError(f"{key}: expected a string, got {value!r}")
    return value


_SCALARS: dict[Any, Callable[[Any, str], Any]] = {bool: _as_bool, int: _as_int, float: _as_float, str: _as_str}


def _coerce_sequence(value: Any, origin: Any, args: tuple, key: str) -> Any:
    if origin is list:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        return [_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value)]
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{key}: expected a list of {len(args)} values, got {value!r}")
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
            raise ConfigError(f"{key}: {v!r} is not one of {opts}")
        if isinstance(v, int | float) and not isinstance(v, bool):
            lo, hi = meta.get("lo"), meta.get("hi")
            if lo is not None and (v < lo or (meta.get("lo_open") and v == lo)):
                rel = ">" if meta.get("lo_open") else ">="
                raise ConfigError(f"{key}: {v!r} out of range (must be {rel} {lo})")
            if hi is not None and v > hi:
                raise ConfigError(f"{key}: {v!r} out of range (must be <= {hi})")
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
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            full = f"{prefix}.{k}" if prefix else str(k)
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
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key or any(not part for part in key.split(".")):
            raise ConfigError(f"--set {item!r}: bad key")
        try:
            value = yaml_load(raw) if raw.strip() else ""
        except yaml.YAMLError as exc:
            raise ConfigError(f"{key}: cannot parse value {raw!r}: {exc}") from exc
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


class _Loader(yaml.SafeLoader):
    """YAML 1.1 safe loader that also reads `1e-3` / `3e0` as floats (YAML 1.2 does; PyYAML
    alone would return the string '1e-3')."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"""),
    list("-+0123456789"),
)


def yaml_load(text: str) -> Any:
    """Parse YAML with the project's loader (safe, with exponent floats)."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 — a SafeLoader subclass


def packaged_configs() -> Traversable:
    """The directory of the configuration files shipped with attctl (package data `attctl/configs/`, the
    repository's configs/): a `pathlib.Path` for an installed or checked-out package."""
    return files("attctl") / "configs"


def packaged_config(name: str) -> Traversable:
    """One shipped configuration file, e.g. `packaged_config("montecarlo.yaml")` (see `packaged_configs`);
    `load_config` and `read_yaml` take it as they take a path."""
    return packaged_configs() / name


def read_yaml(path: str | Path | Traversable) -> dict[str, Any]:
    """Read a YAML mapping, raising ConfigError for unreadable or malformed files."""
    p = Path(path) if isinstance(path, str | os.PathLike) else path
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"config file {p}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    try:
        data = yaml_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {p}: not valid YAML: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {p}: top level must be a mapping")
    return data


def load_config(cls: type[T], path: str | Path | Traversable | None = None, sets: Iterable[str] = ()) -> T:
    """Load `cls` from an optional YAML file plus `--set` overrides."""
    data = read_yaml(path) if path else {}
    data = merge(data, parse_set(sets))
    return build(cls, data)
