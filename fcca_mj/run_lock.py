"""One process per run directory: `<dir>/.lock` holds pid@host while a `train` or `tune` works on it.

A second process (a `--resume` while the first still runs, or two starts on one `--out`) is refused
with a message; a lock left by a killed process is taken over, so a crash never blocks a resume.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path


class RunLock:
    def __init__(self, run_dir: str | Path, error: type[Exception] = RuntimeError):
        self.path = Path(run_dir) / ".lock"
        self.error = error
        self.me = f"{os.getpid()}@{socket.gethostname()}"

    def __enter__(self) -> "RunLock":
        if self.path.exists():
            pid, _, host = self.path.read_text().strip().partition("@")
            if host == socket.gethostname() and pid.isdigit() and _alive(int(pid)):
                raise self.error(f"{self.path.parent} is in use by process {pid}; wait for it or stop it first "
                                 f"(if no such process runs, delete {self.path})")
        # a rename, so a reader never sees half a pid; the temporary name is per process (unlike
        # tune.write_text_atomic's), so two processes starting at once never write the same file
        tmp = self.path.with_name(f".lock.{os.getpid()}.tmp")
        tmp.write_text(self.me + "\n")
        os.replace(tmp, self.path)
        return self

    def __exit__(self, *exc) -> None:
        if self.path.exists() and self.path.read_text().strip() == self.me:
            self.path.unlink()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by another user
        return True
    return True
