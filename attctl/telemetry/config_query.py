"""The `<prefix>/config` queryable's answer: the provider's document, redacted, or an error reply.

`redact` makes a document fit to publish (no password, no secret file's path, no secret this process
read: `secret_files.mask_secrets`); `answer_config` replies to one zenoh query with it (through the
query's own methods: no zenoh import here).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from attctl.telemetry.encoding import encode_json
from attctl.telemetry.secret_files import mask_secrets
from attctl.telemetry.session import JSON_ENCODING

#: Keys whose values a published document never shows (file paths of secrets, passwords): "<redacted>".
REDACTED_KEYS = frozenset({"password", "password_file", "users_file", "zenoh_config"})
REDACTED = "<redacted>"


def redact(doc: Any, hide: tuple[str, ...] = ()) -> Any:
    """A copy of `doc` fit to publish: the value of every key in REDACTED_KEYS (unless null) and every
    string that contains one of `hide` (the secret files' paths) or a password this process read become
    "<redacted>"."""
    if isinstance(doc, dict):
        return {k: (REDACTED if k in REDACTED_KEYS and v is not None else redact(v, hide)) for k, v in doc.items()}
    if isinstance(doc, (list, tuple)):
        return [redact(v, hide) for v in doc]
    if isinstance(doc, str):
        return REDACTED if any(h in doc for h in hide) or mask_secrets(doc) != doc else doc
    return doc


def answer_config(query: Any, key: str, fn: Callable[[], dict] | None) -> None:
    """Reply to one zenoh query on `key` with the JSON of fn(), or an error reply when there is no
    provider or it fails (its message in {"error": ...}). Raises only if replying itself fails."""
    if fn is None:
        query.reply_err(encode_json({"error": "no config provider"}), encoding=JSON_ENCODING)
        return
    try:
        data = encode_json(fn())
    except Exception as exc:
        query.reply_err(encode_json({"error": f"config provider failed: {exc}"}), encoding=JSON_ENCODING)
        return
    query.reply(key, data, encoding=JSON_ENCODING)
