"""
What a benchmark record was measured on: the CPU model, the core count and the versions of the libraries that decide
a run's numbers. A run repeats exactly on one machine and software, but not across them (the learning curves'
records of 2026-12-18 are not reproduced by the same commit on a later machine), so every record says which it had.
"""

import os
import platform
from importlib import metadata
from typing import Any

#: The distributions whose versions change a run's floating point or physics.
VERSIONED = ("torch", "numpy", "mujoco", "gymnasium", "stable_baselines3", "sb3_contrib")


def cpu_model() -> str:
    """The CPU's model name (Linux's ``/proc/cpuinfo``; ``platform.processor()`` elsewhere, "unknown" if empty)."""
    try:
        with open("/proc/cpuinfo") as file:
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


def machine_stamp() -> dict[str, Any]:
    """``{"cpu", "cores", "python", "versions"}``: the record's machine and software (no host name)."""
    return dict(
        cpu=cpu_model(),
        cores=os.cpu_count(),
        python=platform.python_version(),
        versions={name: version_of(name) for name in VERSIONED},
    )
