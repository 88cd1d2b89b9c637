"""
The old path of ``benchmarks/presets_vs_sac.py`` (which see): ``python benchmarks/presets.py ARGS`` runs
``python -m benchmarks.presets_vs_sac ARGS``.
"""

import runpy
import sys
from pathlib import Path

if __name__ == "__main__":
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # the repository root, so that ``benchmarks`` is the package
    runpy.run_module("benchmarks.presets_vs_sac", run_name="__main__", alter_sys=True)
