"""
What a benchmark record was measured on: the CPU model, the core count and the versions of the libraries that decide
a run's numbers. A run repeats exactly on one machine and software, but not across them (the learning curves'
records of 2026-12-18 are not reproduced by the same commit on a later machine), so every record says which it had,
and from which commit of this repository.
"""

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
    ``repo``'s short commit, with ``+dirty`` when tracked files outside :data:`RESULTS_PATH` differ from it;
    "unknown" outside a git checkout.
    """
    status = ["status", "--porcelain", "--untracked-files=no", "--", ".", f":(exclude){RESULTS_PATH}"]
    try:
        head, dirty = (
            subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True)
            for args in (["rev-parse", "--short", "HEAD"], status)
        )
    except OSError:
        return "unknown"
    if head.returncode != 0 or not head.stdout.strip():
        return "unknown"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def machine_stamp() -> dict[str, Any]:
    """``{"commit", "cpu", "cores", "python", "versions"}``: the record's code, machine and software (no host name)."""
    return dict(
        commit=git_commit(),
        cpu=cpu_model(),
        cores=os.cpu_count(),
        python=platform.python_version(),
        versions={name: version_of(name) for name in VERSIONED},
    )
