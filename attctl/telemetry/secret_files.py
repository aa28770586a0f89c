"""Files that hold secrets, and keeping the secrets read from them out of texts (no zenoh here).

A file that holds a secret (a password, a dictionary of users, a private key) must be a regular file
that neither group nor others may access, as ssh refuses such a key: `check_private_file` raises
`SecretFileError`, naming the file and the `chmod` that fixes it, never its content. `read_password`
and `check_users_file` read and validate the two kinds attctl reads itself (zenoh reads the others);
every password they read is remembered so that `mask_secrets` replaces it in error texts and published
documents. Used by `session` (`ZenohSecurity`, `secure_base`, `error_text`) and by the publisher's
redaction (`config_query.redact`).
"""

from __future__ import annotations

import os
import re

from attctl.config.files import check_private

#: Upper bounds on the files read here, bytes (a password, a dictionary of users, a zenoh configuration).
PASSWORD_FILE_MAX = 4096
USERS_FILE_MAX = 1 << 20
ZENOH_CONFIG_MAX = 1 << 20
#: What replaces a secret in an error text.
MASK = "***"
#: A zenoh user name: 1-64 characters, no blanks, ':', ';', ',', '=', '#' or control characters.
USER_RE = re.compile(r"[^\s:;,=#\x00-\x1f\x7f]{1,64}")
#: Shortest password accepted for this process's own user (zenoh's challenge can be guessed offline).
PASSWORD_MIN = 8
#: Every password read by this process (`read_password`, `check_users_file`; PASSWORD_MIN characters or
#: more, so that masking never eats common words): masked in error texts and published documents.
_SECRETS: set[str] = set()


class SecretFileError(ValueError):
    """A file that should hold a secret is missing, unreadable, malformed or readable by others; the
    message names the file (never its content) and what fixes it."""


def check_private_file(path: str, what: str, limit: int) -> os.stat_result:
    """The stat of `path` if it may hold a secret: a regular file of at most `limit` bytes that neither
    group nor others may read, write or execute (as ssh requires of a private key). SecretFileError
    otherwise, naming the file and the fix."""
    try:
        st = check_private(path)
    except ValueError as exc:
        raise SecretFileError(f"{what}: {exc}") from None
    if st.st_size > limit:
        raise SecretFileError(f"{what}: {path} is larger than {limit} bytes")
    return st


def read_limited(path: str, what: str, limit: int) -> bytes:
    """The bytes of `path`, at most `limit` of them (SecretFileError when it cannot be read or is larger)."""
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise SecretFileError(f"{what}: cannot read {path}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise SecretFileError(f"{what}: {path} is larger than {limit} bytes")
    return data


def read_text(path: str, what: str, limit: int) -> str:
    """The UTF-8 text of `path` (see `read_limited`; SecretFileError when it is not UTF-8)."""
    try:
        return read_limited(path, what, limit).decode("utf-8")
    except UnicodeDecodeError:
        raise SecretFileError(f"{what}: {path} is not UTF-8 text") from None


def read_password(path: str, what: str = "telemetry.password_file") -> str:
    """The password held by the private file `path` (its first line, without the line end). Refused
    (SecretFileError, naming the file, never the content): a file group or others may access, an empty
    first line, leading or trailing blanks (zenoh's dictionaries trim them), control characters, fewer
    than PASSWORD_MIN characters. The password is remembered so that `mask_secrets` masks it."""
    check_private_file(path, what, PASSWORD_FILE_MAX)
    text = read_text(path, what, PASSWORD_FILE_MAX)
    line = text.split("\n", 1)[0].rstrip("\r")
    if not line:
        raise SecretFileError(f"{what}: the first line of {path} is empty (it must hold the password)")
    if line != line.strip():
        raise SecretFileError(f"{what}: the password in {path} starts or ends with a blank (zenoh trims them)")
    if any(ord(c) < 32 or 0x7F <= ord(c) <= 0x9F for c in line):
        raise SecretFileError(f"{what}: the password in {path} holds a control character")
    if len(line) < PASSWORD_MIN:
        raise SecretFileError(f"{what}: the password in {path} is shorter than {PASSWORD_MIN} characters (make "
                              "one with: openssl rand -hex 16)")
    _SECRETS.add(line)
    return line


def check_users_file(path: str, what: str = "telemetry.users_file") -> int:
    """The number of users in the private dictionary file `path` (`user:password` per non-blank line, as
    zenoh reads its `dictionary_file`). SecretFileError for a file others may access, or a line that is not
    `user:password` (named by its number, never its content)."""
    check_private_file(path, what, USERS_FILE_MAX)
    text = read_text(path, what, USERS_FILE_MAX)
    users = 0
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        user, colon, password = line.partition(":")
        if not colon or not USER_RE.fullmatch(user.strip()) or not password.strip():
            raise SecretFileError(f"{what}: line {n} of {path} is not 'user:password'")
        if len(password.strip()) >= PASSWORD_MIN:
            _SECRETS.add(password.strip())
        users += 1
    if not users:
        raise SecretFileError(f"{what}: {path} names no user (one 'user:password' per line)")
    return users


def mask_secrets(text: str) -> str:
    """`text` with every password this process read replaced by "***"."""
    for secret in sorted(_SECRETS, key=len, reverse=True):
        if secret and secret in text:
            text = text.replace(secret, MASK)
    return text
