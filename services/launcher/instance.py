"""One ``mimic up`` per data folder: a lock file it holds while it runs, which also says what it serves.

    with UpLock(Path("data"), {"endpoint": ..., "trainer_url": ...}):   # DataFolderInUse if another holds it
        ...
    running_up(Path("data"))        # {"pid": ..., "endpoint": ..., "trainer_url": ...} or None

The lock is ``fcntl.flock`` on ``<data>/mimic-up.lock``: the kernel releases it when the holder dies, SIGKILL
included, so a stale file never blocks the next start. Children never hold it (they are started with
``close_fds``). Other commands (``mimic evaluate``) read the state to find the trainer of the running ``mimic up``.
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path

#: the lock file's name in a data folder
LOCK_NAME = "mimic-up.lock"


class DataFolderInUse(RuntimeError):
    """Another running ``mimic up`` holds the data folder."""


def _state_of(handle) -> dict:
    handle.seek(0)
    try:
        state = json.loads(handle.read() or "{}")
    except ValueError:
        return {}
    return state if isinstance(state, dict) else {}


class UpLock:
    """Holds ``<data_dir>/mimic-up.lock`` with ``state`` (plus this pid) written in it, from enter to exit."""

    def __init__(self, data_dir: Path, state: dict):
        self.path = Path(data_dir) / LOCK_NAME
        self.state = {"pid": os.getpid(), **state}
        self._handle = None

    def __enter__(self) -> UpLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(self.path, "a+")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = _state_of(handle)
            handle.close()
            raise DataFolderInUse(
                f"the data folder {self.path.parent} is in use by another `mimic up` (pid {other.get('pid', '?')}, "
                f"router {other.get('endpoint', '?')}, trainer {other.get('trainer_url', '?')}): stop it first, or "
                "give this one another --data") from None
        handle.truncate(0)
        handle.write(json.dumps(self.state))
        handle.flush()
        self._handle = handle
        return self

    def __exit__(self, *exc) -> None:
        if self._handle is not None:
            self._handle.close()  # closing releases the lock; the file stays (removing it would race a new start)
            self._handle = None


def running_up(data_dir: Path) -> dict | None:
    """The state of the ``mimic up`` running on ``data_dir`` (its lock is held), None when none runs."""
    try:
        handle = open(Path(data_dir) / LOCK_NAME)
    except OSError:
        return None
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _state_of(handle)
        return None  # nobody holds it: a file left by a `mimic up` that has ended


def default_trainer_port() -> int:
    """The trainer port ``mimic up`` takes without ``--trainer-port``: ``$MIMIC_PORT``, else 8000."""
    return int(os.environ.get("MIMIC_PORT", "8000"))


def trainer_url(port: int) -> str:
    """The base URL of the trainer ``mimic up`` starts on ``port``."""
    return f"http://127.0.0.1:{port}"


def running_trainer_url(data_dir: Path) -> str:
    """The trainer of the ``mimic up`` running on ``data_dir``, else the one it starts by default."""
    state = running_up(data_dir) or {}
    return state.get("trainer_url") or trainer_url(default_trainer_port())
