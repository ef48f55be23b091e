"""One writer per target folder: a lock beside the folder that names the run holding it.

``limo-convert`` (one process, ``--overwrite=true`` and the ``--executor`` scale-out) takes the lock of its
``--root`` before it writes anything: a second run on the same folder stops at once with one line naming
the first (pid, host, start time, command) instead of failing later on the first run's partial folder.

The lock is ``.<name>.lock`` beside the folder, held with ``flock``: the kernel releases it whenever the
holding process ends, however it ends (an exception, a signal, SIGKILL, a crash), so a lock never outlives
its run. On a normal exit the file is removed too. A file left behind by a run that died is taken over
with a note naming that run. Within one process the lock is re-entrant (the executor's merge runs under the
lock its command took).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import socket
import sys
import threading
from datetime import UTC, datetime
from pathlib import Path

logger = logging.getLogger(__name__)

_HELD: dict[Path, TargetLock] = {}  # lock file -> the lock this process holds on it
_HELD_GUARD = threading.Lock()


class TargetLockedError(FileExistsError):
    """Another live run holds the target's lock; the message names it."""


def lock_path(target: str | Path) -> Path:
    """Where the lock of ``target`` lives: ``.<name>.lock`` beside it (the target itself may not exist yet
    and is replaced by a rename when complete)."""
    target = Path(target).absolute()
    return target.parent / f".{target.name}.lock"


def _describe(owner: dict) -> str:
    parts = [f"pid {owner.get('pid', '?')}"]
    if owner.get("host"):
        parts.append(f"on {owner['host']}")
    if owner.get("started"):
        parts.append(f"started {owner['started']}")
    text = ", ".join(parts)
    if owner.get("command"):
        text += f" ({owner['command']})"
    return text


def _read_owner(fd: int) -> dict:
    os.lseek(fd, 0, os.SEEK_SET)
    raw = b""
    while chunk := os.read(fd, 65536):
        raw += chunk
    try:
        owner = json.loads(raw.decode("utf-8")) if raw.strip() else {}
    except (UnicodeDecodeError, ValueError):
        return {"command": "unreadable lock file"}
    return owner if isinstance(owner, dict) else {}


class TargetLock:
    """The lock of one target folder (see the module docstring); use `lock_target`."""

    def __init__(self, target: str | Path, purpose: str = ""):
        self.target = Path(target).absolute()
        self.path = lock_path(self.target)
        self.purpose = purpose
        self._fd: int | None = None
        self._depth = 0

    def _open_locked(self) -> tuple[int, dict]:
        """Open and flock the lock file; returns the descriptor and the previous owner's record."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(10):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = _read_owner(fd)
                os.close(fd)
                raise TargetLockedError(
                    f"{self.target} is being written by another run: {_describe(owner)}; wait for it to end "
                    f"or stop it (lock file {self.path})"
                ) from None
            except OSError:
                os.close(fd)
                raise
            # The file may have been removed (its holder released it) between open and flock: then this
            # descriptor locks a deleted file, and a newcomer could lock a new one. Start again.
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                return fd, _read_owner(fd)
            os.close(fd)
        raise TargetLockedError(f"{self.target}: could not take the lock {self.path} (it keeps changing)")

    def acquire(self) -> TargetLock:
        if self._fd is not None:
            self._depth += 1
            return self
        fd, previous = self._open_locked()
        if previous:
            logger.warning(
                "note: taking over the lock of %s left by %s, which is no longer running",
                self.target,
                _describe(previous),
            )
        record = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": datetime.now(UTC).isoformat(timespec="seconds"),
            "command": self.purpose or " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])[:500],
            "target": str(self.target),
        }
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps(record).encode("utf-8"))
        os.fsync(fd)
        self._fd, self._depth, self.owner = fd, 1, record
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        self._depth -= 1
        if self._depth > 0:
            return
        fd, self._fd = self._fd, None
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)  # still locked: nobody can take it between unlink and close
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)

    @property
    def held(self) -> bool:
        return self._fd is not None


@contextlib.contextmanager
def lock_target(target: str | Path, purpose: str = ""):
    """Hold the lock of ``target`` for the ``with`` block (re-entrant within a process).

    Raises `TargetLockedError` (a ``FileExistsError``) naming the other run when a live process holds it.
    """
    path = lock_path(target)
    with _HELD_GUARD:
        lock = _HELD.get(path)
        if lock is None or not lock.held:
            lock = TargetLock(target, purpose)
        lock.acquire()
        _HELD[path] = lock
    try:
        yield lock
    finally:
        with _HELD_GUARD:
            lock.release()
            if not lock.held:
                _HELD.pop(path, None)
