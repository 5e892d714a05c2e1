"""One process per run directory: `<dir>/.lock` holds pid@host while a `train` or `tune` works on it.

A second process (a `--resume` while the first still runs, or two starts on one `--out`) is refused
with a message naming the holder. The lock is an `fcntl.flock` on the file, so taking it is atomic
(no check-then-write window) and the kernel releases it when its process dies: a lock file left by
a killed process never blocks a resume.
"""

from __future__ import annotations

import fcntl
import os
import socket
from pathlib import Path


class RunLock:
    def __init__(self, run_dir: str | Path, error: type[Exception] = RuntimeError):
        self.path = Path(run_dir) / ".lock"
        self.error = error
        self.me = f"{os.getpid()}@{socket.gethostname()}"
        self.fd: int | None = None

    def __enter__(self) -> "RunLock":
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 200).decode(errors="replace").strip()
                os.close(fd)
                pid = holder.partition("@")[0] or "unknown"
                raise self.error(f"{self.path.parent} is in use by process {pid}; wait for it or stop it first"
                                 ) from None
            # the holder before us may have unlinked the file after we opened it: then we hold a lock on a
            # name nobody else can find, and must take the one now at the path
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, (self.me + "\n").encode())
        self.fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self.fd is not None:
            self.path.unlink(missing_ok=True)  # while still holding it, so no one locks the old file in between
            os.close(self.fd)
            self.fd = None
