"""Mode checks of the files a configuration names, ssh's rules: one place for the daemon's config, the
telemetry session and anything else that reads a secret or an access-control file.

`check_private(path)`: a regular file that group and others have no access to (it holds a secret);
`check_trusted(path)`: a regular file that group and others cannot write (it says who may do what). Both
return the file's stat, or raise ValueError naming the file and the fix (never its content).
"""

from __future__ import annotations

import os
import stat


def _regular(path: str) -> os.stat_result:
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{path} is not a regular file")
    return st


def check_private(path: str) -> os.stat_result:
    """The stat of `path` if it may hold a secret: group and others may not read, write or execute it."""
    st = _regular(path)
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise ValueError(f"permissions {mode:04o} for {path} are too open: it holds a secret, so group and "
                         f"others must have no access to it; run: chmod 600 {path}")
    return st


def check_trusted(path: str) -> os.stat_result:
    """The stat of `path` if it may say who may do what: group and others may not write it."""
    st = _regular(path)
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o022:
        raise ValueError(f"permissions {mode:04o} for {path} are too open: group or others may change the "
                         f"access control; run: chmod go-w {path}")
    return st
