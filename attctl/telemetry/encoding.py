"""Strict JSON for telemetry payloads: non-finite floats → null, numpy arrays/scalars → lists/numbers.

Pure (json, numpy): no zenoh, no I/O. Used on the publisher's thread and for snapshots on the caller.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import numbers
from typing import Any

import numpy as np


def _dict(obj: dict) -> dict:
    return {k if isinstance(k, str) else str(to_jsonable(k)): to_jsonable(v) for k, v in obj.items()}


def _dataclass(obj: Any) -> Any:
    if isinstance(obj, type):  # a dataclass *class*: its name
        return str(obj)
    return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}


#: (test, conversion) in order; the first that matches converts (`to_jsonable`).
_RULES: tuple[tuple[Any, Any], ...] = (
    (lambda o: o is None or isinstance(o, (bool, str)), lambda o: o),
    (lambda o: isinstance(o, int), int),
    (lambda o: isinstance(o, float), lambda o: o if math.isfinite(o) else None),
    (lambda o: isinstance(o, dict), _dict),
    (lambda o: isinstance(o, (list, tuple)), lambda o: [to_jsonable(v) for v in o]),
    (lambda o: isinstance(o, np.ndarray), lambda o: to_jsonable(o.tolist())),
    (lambda o: isinstance(o, np.generic), lambda o: to_jsonable(o.item())),
    (lambda o: isinstance(o, enum.Enum), lambda o: o.name),
    (dataclasses.is_dataclass, _dataclass),
    (lambda o: isinstance(o, numbers.Integral), int),
    (lambda o: isinstance(o, numbers.Rational), str),  # e.g. the exponent 1/7, exact
    (lambda o: isinstance(o, numbers.Real), lambda o: to_jsonable(float(o))),
    (lambda o: isinstance(o, (set, frozenset)), lambda o: [to_jsonable(v) for v in sorted(o, key=str)]),
    (lambda o: isinstance(o, (bytes, bytearray)), lambda o: o.decode("utf-8", "replace")),
)


def to_jsonable(obj: Any) -> Any:
    """A strict-JSON-ready copy of `obj`: non-finite floats → None, numpy → lists/numbers, tuples → lists.

    Dict keys become strings; Fractions and Paths become strings; dataclasses become dicts; enums their
    name; anything else its str().
    """
    for test, convert in _RULES:
        if test(obj):
            return convert(obj)
    return str(obj)  # PurePath and anything else


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    return to_jsonable(obj)


def encode_json(obj: Any) -> bytes:
    """Strict compact JSON (UTF-8) of `obj`; never emits NaN/Infinity (see `to_jsonable`)."""
    try:
        text = json.dumps(obj, allow_nan=False, separators=(",", ":"), default=_default)
    except (ValueError, TypeError):  # a non-finite float or a non-string key: take the slow, safe path
        text = json.dumps(to_jsonable(obj), allow_nan=False, separators=(",", ":"))
    return text.encode()
