"""
The old path of ``benchmarks/tqcsvg_vs_tqc.py`` (which see): ``python benchmarks/tqc_svg.py ARGS`` runs
``python -m benchmarks.tqcsvg_vs_tqc ARGS``.
"""

import runpy
import sys
from pathlib import Path

if __name__ == "__main__":
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # the repository root, so that ``benchmarks`` is the package
    runpy.run_module("benchmarks.tqcsvg_vs_tqc", run_name="__main__", alter_sys=True)
