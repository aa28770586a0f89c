"""Parameter storage: the per-vehicle parameter file (PX4 SITL keeps one per instance).

The file is YAML, written by the daemon and readable (and editable) by people:

    # attctl parameters of vehicle 1: the values that differ from the defaults
    version: 1
    sysid: 1
    params:
      ATC_K1: 3.0

Only values that differ from the defaults (the configuration's) are stored. Writes are atomic
(a temporary file in the same directory, fsync, rename, fsync of the directory), so a crash or a
SIGKILL leaves either the old file or the new one, never a torn one. The temporary file is made by
`tempfile.mkstemp` (a random name, O_CREAT | O_EXCL | O_NOFOLLOW): a link planted at a name the
daemon might use is never followed; the rename replaces whatever is at the final path (a planted
symlink is replaced, its target untouched). The file keeps the mode of the file it replaces; a new
file gets 0644 less the umask (parameters are not secret), as before. Writes run on a background
thread (`save_async`): the control loop never waits for the disk; `close()` writes what is pending.
A file that cannot be read — not YAML, truncated, a wrong version, an unknown parameter, a value
out of range, YAML anchors or aliases, larger than 256 KiB (the YAML is read by attctl.config.schema,
error messages bounded) — is a `ParamStoreError` naming the file and the problem (exit 2 at start-up: a vehicle
never flies silently on defaults it was not meant to fly on).

Default location: `$XDG_STATE_HOME/attctl/params-<sysid>.yaml` (`~/.local/state/attctl/...` when
XDG_STATE_HOME is unset); `attctl run --params FILE` or `params.file` choose another,
`--no-params` / `params.store: false` run without storage.
"""

from __future__ import annotations

import contextlib
import math
import os
import stat
import tempfile
import threading
from collections.abc import Mapping
from pathlib import Path

import yaml

from attctl.config.schema import ConfigError, clip, parse_yaml, read_yaml_text, short_repr
from attctl.params.table import PARAM_INDEX

FILE_VERSION = 1


class ParamStoreError(ConfigError):
    """The parameter file cannot be used (the message names the file and the problem)."""


def default_path(sysid: int, env: Mapping[str, str] | None = None) -> Path:
    """$XDG_STATE_HOME/attctl/params-<sysid>.yaml, or ~/.local/state/attctl/params-<sysid>.yaml."""
    env = os.environ if env is None else env
    base = env.get("XDG_STATE_HOME") or str(Path(env.get("HOME") or Path.home()) / ".local" / "state")
    return Path(base) / "attctl" / f"params-{sysid}.yaml"


def parse(text: str, where: str) -> dict[str, float]:
    """The stored values of a parameter file's text ({name: value}); ParamStoreError naming `where`."""
    doc = parse_yaml(text, f"parameter file {where}", ParamStoreError)
    if not isinstance(doc, dict):
        raise ParamStoreError(f"parameter file {where}: expected a mapping with 'version' and 'params' "
                              f"(empty or truncated file?)")
    if doc.get("version") != FILE_VERSION:
        raise ParamStoreError(f"parameter file {where}: version {short_repr(doc.get('version'))}, "
                              f"expected {FILE_VERSION}")
    params = doc.get("params")
    if params is None:
        params = {}
    if not isinstance(params, dict):
        raise ParamStoreError(f"parameter file {where}: 'params' must be a mapping NAME: value")
    unknown = sorted(map(str, set(doc) - {"version", "sysid", "params"}))
    if unknown:
        raise ParamStoreError(f"parameter file {where}: unknown key(s) {clip(', '.join(unknown))}")
    out: dict[str, float] = {}
    for name, value in params.items():
        if name not in PARAM_INDEX:
            raise ParamStoreError(f"parameter file {where}: unknown parameter {short_repr(name)}")
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(float(value)):
            raise ParamStoreError(f"parameter file {where}: {name}: expected a finite number, "
                                  f"got {short_repr(value)}")
        out[str(name)] = float(value)
    return out


def render(values: Mapping[str, float], sysid: int) -> str:
    """The file text for these values (sorted by the parameter table's order)."""
    ordered = {n: float(values[n]) for n in sorted(values, key=lambda n: PARAM_INDEX[n])}
    head = f"# attctl parameters of vehicle {sysid}: the values that differ from the defaults\n"
    return head + yaml.safe_dump({"version": FILE_VERSION, "sysid": sysid, "params": ordered}, sort_keys=False)


def _umask() -> int:
    """The process's umask, read without changing it (Linux: /proc/self/status); 0o077 when unknown."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return 0o077


def _mode_for(path: Path) -> int:
    """The permission bits of the file `path` replaces: those of the regular file there now (not
    followed if it is a link), else 0o644 less the umask."""
    try:
        st = os.lstat(path)
    except OSError:
        st = None
    if st is not None and stat.S_ISREG(st.st_mode):
        return stat.S_IMODE(st.st_mode) & 0o666
    return 0o644 & ~_umask()


def write_atomic(path: Path, text: str) -> None:
    """Replace `path` by `text` atomically: a temporary file from `tempfile.mkstemp` in the same directory
    (random name, O_EXCL | O_NOFOLLOW: nothing planted is followed), written, chmod-ed to `_mode_for`,
    fsync-ed, renamed over `path` (a link at `path` is replaced, not followed), then the directory
    fsync-ed. On failure the temporary file is removed and OSError raised; `path` is unchanged."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            os.fchmod(f.fileno(), _mode_for(path))
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    dfd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


class ParamStore:
    """One vehicle's parameter file. Constructor: no I/O; `load()` reads, `save_async()` / `save()` write."""

    def __init__(self, path: str | Path, sysid: int) -> None:
        self.path = Path(path)
        self.sysid = sysid
        self.saves = 0
        self.errors: list[str] = []
        self._pending: dict[str, float] | None = None
        self._busy = False
        self._cv = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closed = False

    def load(self) -> dict[str, float]:
        """The stored values ({} when there is no file yet); ParamStoreError when it is unusable."""
        try:
            text = read_yaml_text(self.path, f"parameter file {self.path}", ParamStoreError)
        except FileNotFoundError:
            return {}
        return parse(text, str(self.path))

    def check_writable(self) -> None:
        """Create the directory if needed and make sure a file can be written there (OSError if not)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if not os.access(self.path.parent, os.W_OK):
            raise PermissionError(f"directory {self.path.parent} is not writable")

    def save(self, values: Mapping[str, float]) -> None:
        """Write now (atomic); OSError on failure."""
        write_atomic(self.path, render(values, self.sysid))
        self.saves += 1

    def save_async(self, values: Mapping[str, float]) -> None:
        """Write these values on the writer thread (the newest pending set wins)."""
        with self._cv:
            self._pending = dict(values)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="param-store", daemon=True)
                self._thread.start()
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._closed:
                    self._cv.wait()
                if self._pending is None:
                    return
                values, self._pending, self._busy = self._pending, None, True
            try:
                self.save(values)
            except OSError as exc:
                self.errors.append(f"cannot write {self.path}: {exc.strerror or exc}")
            with self._cv:
                self._busy = False
                self._cv.notify_all()

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait (≤ timeout s) until nothing is pending; True when everything was written."""
        with self._cv:
            return self._cv.wait_for(lambda: self._pending is None and not self._busy, timeout)

    def close(self, timeout: float = 5.0) -> None:
        """Write what is pending, then stop the writer thread."""
        self.flush(timeout)
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
