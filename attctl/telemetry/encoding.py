"""Strict JSON for telemetry payloads: non-finite floats → null, numpy arrays/scalars → lists/numbers.

Pure (json, numpy): no zenoh, no I/O. Used on the publisher's thread and for snapshots on the caller.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import numbers
from pathlib import PurePath
from typing import Any

import numpy as np


def to_jsonable(obj: Any) -> Any:
    """A strict-JSON-ready copy of `obj`: non-finite floats → None, numpy → lists/numbers, tuples → lists.

    Dict keys become strings; Fractions and Paths become strings; dataclasses become dicts; enums their
    name; anything else its str().
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(to_jsonable(k)) if not isinstance(k, str) else k: to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, enum.Enum):
        return obj.name
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, numbers.Integral):
        return int(obj)
    if isinstance(obj, numbers.Rational):
        return str(obj)  # e.g. the exponent 1/7, exact
    if isinstance(obj, numbers.Real):
        return to_jsonable(float(obj))
    if isinstance(obj, (set, frozenset)):
        return [to_jsonable(v) for v in sorted(obj, key=str)]
    if isinstance(obj, (bytes, bytearray)):
        return obj.decode("utf-8", "replace")
    if isinstance(obj, PurePath):
        return str(obj)
    return str(obj)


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
