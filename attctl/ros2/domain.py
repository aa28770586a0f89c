"""A ROS_DOMAIN_ID that no other process of this host holds (for tests and benchmarks that must never see
another run's DDS traffic, `/clock` included): the first of 0..100, from a starting point, whose lock file
(/tmp/attctl-ros-domain-<id>.lock, flock) this process can take. Held until `release()` (or the process ends).
"""

from __future__ import annotations

import fcntl
import os


class DomainLock:
    """`acquire()` → the domain id held; `release()` lets it go. The constructor does no I/O."""

    def __init__(self, start: int | None = None, lock_dir: str = "/tmp") -> None:
        self.start = os.getpid() if start is None else int(start)
        self.lock_dir = lock_dir
        self.domain: int | None = None
        self._fd: int | None = None

    def acquire(self) -> int:
        for i in range(101):
            domain = (self.start + i) % 101
            fd = os.open(os.path.join(self.lock_dir, f"attctl-ros-domain-{domain}.lock"), os.O_CREAT | os.O_RDWR,
                         0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                continue
            self._fd, self.domain = fd, domain
            return domain
        raise RuntimeError("every ROS_DOMAIN_ID 0-100 is held by another process of this host")

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = self.domain = None

    def env(self) -> dict[str, str]:
        """The environment of a process that must stay in the held domain, on this host only."""
        assert self.domain is not None, "acquire() first"
        return {"ROS_DOMAIN_ID": str(self.domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
