"""
Run claims for the resumable benchmarks: a run whose JSON record is ``path`` is claimed by writing the
claimer's pid to ``path`` with suffix ``.claim`` (git-ignored), so that two processes given the same command
split its runs instead of running each twice. A claim whose process has died is taken over.
"""

import os
from pathlib import Path


def claim(path: Path) -> bool:
    """Claim the run recorded at ``path`` for this process; False when it is recorded or held by a live process."""
    if path.exists():
        return False
    lock = path.with_suffix(".claim")
    lock.parent.mkdir(parents=True, exist_ok=True)
    if lock.exists() and not claimer_alive(lock):
        lock.unlink(missing_ok=True)  # a dead claim: take it over
    try:
        descriptor = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return False  # a live process holds it (or took the dead claim over first)
    with os.fdopen(descriptor, "w") as file:
        file.write(str(os.getpid()))
    if path.exists():  # recorded between the check and the claim
        release(path)
        return False
    return True


def claimer_alive(lock: Path) -> bool:
    """Whether the process whose pid ``lock`` holds still runs (an unreadable or empty claim counts as dead)."""
    try:
        os.kill(int(lock.read_text()), 0)
    except (ProcessLookupError, ValueError, FileNotFoundError):
        return False
    except PermissionError:
        return True  # alive, and another user's
    return True


def release(path: Path) -> None:
    """Drop this process's claim on the run recorded at ``path``."""
    path.with_suffix(".claim").unlink(missing_ok=True)
