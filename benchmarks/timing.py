"""
The old path of ``benchmarks/step_timing.py`` (which see): ``python benchmarks/timing.py ARGS`` runs
``python -m benchmarks.step_timing ARGS``.
"""

import runpy
import sys
from pathlib import Path

if __name__ == "__main__":
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # the repository root, so that ``benchmarks`` is the package
    runpy.run_module("benchmarks.step_timing", run_name="__main__", alter_sys=True)
