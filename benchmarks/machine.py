"""
What a benchmark record was measured on: the CPU model, the core count and the versions of the libraries that decide
a run's numbers. A run repeats exactly on one machine and software, but not across them (the learning curves'
records of 2026-12-18 are not reproduced by the same commit on a later machine), so every record says which it had,
and from which commit of this repository.
"""

import datetime
import hashlib
import json
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

#: The repository's root, where :func:`git_commit` asks git.
REPO = Path(__file__).resolve().parent.parent

#: The distributions whose versions change a run's floating point or physics.
VERSIONED = ("torch", "numpy", "mujoco", "gymnasium", "stable_baselines3", "sb3_contrib")


def cpu_model(cpuinfo: str | Path = "/proc/cpuinfo") -> str:
    """The CPU's model name (Linux's ``cpuinfo``; ``platform.processor()`` elsewhere, "unknown" if empty)."""
    try:
        with open(cpuinfo) as file:
            for line in file:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def version_of(distribution: str) -> str | None:
    """The installed version of ``distribution``; None when it is not installed."""
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


#: Where the benchmarks write their tables: a rewritten table does not make the code differ from the commit.
RESULTS_PATH = "benchmarks/results"


def git_commit(repo: Path = REPO) -> str:
    """
    The short commit of ``repo``'s code: the newest commit that changed a file outside :data:`RESULTS_PATH` (so a
    record committed as it lands does not give the next run another commit), with ``+dirty`` when tracked files
    outside it differ from HEAD; "unknown" outside a git checkout.
    """
    outside_results = ["--", ".", f":(exclude){RESULTS_PATH}"]
    status = ["status", "--porcelain", "--untracked-files=no", *outside_results]
    try:
        head, dirty = (
            subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True)
            for args in (["log", "-1", "--format=%h", *outside_results], status)
        )
    except OSError:
        return "unknown"
    if head.returncode != 0 or not head.stdout.strip():
        return "unknown"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def library_set(versions: dict[str, str | None], python: str) -> str:
    """
    A short name of one library set: the Python version and ``versions`` (those of :data:`VERSIONED`), hashed. Runs
    compare only within one set: on another, MuJoCo's chaos turns the same seed into a new draw.
    """
    text = json.dumps(dict(python=python, **versions), sort_keys=True)
    return "set-" + hashlib.sha256(text.encode()).hexdigest()[:8]


def machine_stamp() -> dict[str, Any]:
    """
    ``{"commit", "cpu", "cores", "python", "versions", "library_set", "date"}``: the record's code, machine, software
    (:func:`library_set` names it) and the time it was stamped (UTC, ISO 8601); no host name.
    """
    python = platform.python_version()
    versions = {name: version_of(name) for name in VERSIONED}
    return dict(
        commit=git_commit(),
        cpu=cpu_model(),
        cores=os.cpu_count(),
        python=python,
        versions=versions,
        library_set=library_set(versions, python),
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    )


def record_sets_note(records: list[dict[str, Any]]) -> list[str]:
    """
    The lines an older learning table carries about the sets its records come from (issue 39): how many records
    each library set has, "unstamped" for those made before stamps existed, and what that means for comparing them.
    """
    counts: dict[str, int] = {}
    for record in records:
        name = record.get("machine", {}).get("library_set") or "unstamped"
        counts[name] = counts.get(name, 0) + 1
    if not counts:
        return []
    sets = ", ".join(f"{count} {name}" for name, count in sorted(counts.items()))
    mixed = "mixes record sets" if len(counts) > 1 or "unstamped" in counts else "comes from one record set"
    return [
        f"> **Record sets**: this table {mixed} ({sets}; an unstamped record's library set is unknown). A rerun on "
        "another library set is a new seed (`benchmarks/results/chaos.md`), and 3 seeds with one 5-episode evaluation "
        "decide nothing: differences here are anecdotes. The 10-seed comparison is `benchmarks/results/evidence.md`.",
        "",
    ]
