"""
Run claims for the resumable benchmarks: a process claims the run recorded at ``path`` by holding an exclusive
``fcntl`` lock on ``path`` with suffix ``.claim`` (git-ignored) for as long as the run lasts, so that two processes
given the same command split its runs instead of running each twice.

The lock belongs to the open file, so it dies with its holder however that ends (an exception, ``kill -9``, a
crash): a restart takes the run at once. The pid written into the file is for a reader only; nothing trusts it
(a pid can belong to a zombie or, later, to an unrelated process).
"""

import fcntl
import os
from pathlib import Path

from benchmarks.records import is_recorded

#: The claims this process holds: record path -> the open descriptor that holds the lock.
_held: dict[Path, int] = {}


def claim_path(path: Path) -> Path:
    return Path(path).with_suffix(".claim")


def claim(path: Path) -> bool:
    """
    Claim the run recorded at ``path`` for this process.

    :return: True when this process now holds it; False when the run is recorded, or another claim holds it.
    """
    path = Path(path)
    if path in _held or is_recorded(path):
        return False
    lock = claim_path(path)
    lock.parent.mkdir(parents=True, exist_ok=True)
    while True:
        descriptor = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(descriptor)
            return False  # a live process holds it
        try:
            same_file = os.stat(lock).st_ino == os.fstat(descriptor).st_ino
        except FileNotFoundError:
            same_file = False
        if same_file:
            break
        os.close(descriptor)  # the holder released (and removed) the file between our open and our lock: again
    os.ftruncate(descriptor, 0)
    os.write(descriptor, str(os.getpid()).encode())
    _held[path] = descriptor
    if is_recorded(path):  # recorded between the check and the claim
        release(path)
        return False
    return True


def release(path: Path) -> None:
    """Drop this process's claim on the run recorded at ``path`` (nothing when it holds none)."""
    descriptor = _held.pop(Path(path), None)
    if descriptor is None:
        return
    claim_path(path).unlink(missing_ok=True)  # removed while still locked, so no one locks a file about to go
    os.close(descriptor)
