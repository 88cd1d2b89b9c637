"""
Model test error of the MLE and the invariant trainer on real replay buffers (the paper's Figures 5 and 4, CPU-sized).

- ``collect``: SB3's SAC on HalfCheetah-v4 for 50k steps (rl-zoo3's ``learning_starts=10000``: 10k random-action
  steps, then the data of an improving policy), buffer saved under ``benchmarks/data/`` (git-ignored).
- ``evaluate``: both trainers fit from scratch on the first 5k, 10k, 20k and 40k transitions, 3 seeds each, scored
  on 1-, 3- and 5-step open-loop error on the last 5k transitions -> ``benchmarks/results/model_error.csv``
  and ``benchmarks/results/model_error_figure.png``.
- ``mask-collect`` and ``mask``: SAC on Humanoid-v4 for 20k steps (10k of them random), then the spurious-correlation
  experiment (left knee, three masking schemes, 3 seeds) -> ``benchmarks/results/model_error_mask.csv``
  and ``..._figure.png``.
- ``report``: the tables -> ``benchmarks/results/model_error.md`` (what they show: ``research/model_error.md``).

Sized for about 60 minutes on one CPU core of a shared 2-core machine (stage times are measured and written to the
report):

    OMP_NUM_THREADS=1 python -m benchmarks.model_error                   # every stage
    OMP_NUM_THREADS=1 python -m benchmarks.model_error --stage evaluate  # one stage
"""

import argparse
import datetime
import shlex
import subprocess
import sys
import time
from pathlib import Path

if not __package__:  # run by its path (python benchmarks/model_error.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

from benchmarks.records import read_record, save_record
from sb3_invariant_mbrl.files import write_atomically
from sb3_invariant_mbrl.offline.report import markdown_table, read_csv

ROOT = Path(__file__).resolve().parent
DATA = ROOT / "data"
RESULTS = ROOT / "results"
TIMINGS = DATA / "timings.json"

ENV = "HalfCheetah-v4"
BUFFER = DATA / "halfcheetah_sac_50k.pkl"
HUMANOID_BUFFER = DATA / "humanoid_sac_20k.pkl"
MODEL = ["--seeds", "0", "1", "2", "--updates", "2000", "--batch-size", "128", "--hidden", "128"]
STAGES = {
    "collect": [
        "collect",
        "--env",
        ENV,
        "--steps",
        "50000",
        "--learning-starts",
        "10000",
        "--seed",
        "0",
        "--output",
        str(BUFFER),
    ],
    "evaluate": [
        "evaluate",
        str(BUFFER),
        "--trainers",
        "mle",
        "invariant",
        "--sizes",
        "5000",
        "10000",
        "20000",
        "40000",
        "--test-size",
        "5000",
        "--horizons",
        "1",
        "3",
        "5",
        *MODEL,
        "--updates-per-model",
        "--max-test-windows",
        "2000",
        "--output",
        str(RESULTS / "model_error.csv"),
        "--figure",
        str(RESULTS / "model_error_figure.png"),
    ],
    "mask-collect": [
        "collect",
        "--env",
        "Humanoid-v4",
        "--steps",
        "20000",
        "--learning-starts",
        "10000",
        "--seed",
        "0",
        "--output",
        str(HUMANOID_BUFFER),
    ],
    "mask": [
        "mask",
        str(HUMANOID_BUFFER),
        "--env",
        "Humanoid-v4",
        "--test-size",
        "2000",
        "--horizons",
        "3",
        "5",
        *MODEL,
        "--output",
        str(RESULTS / "model_error_mask.csv"),
        "--figure",
        str(RESULTS / "model_error_mask_figure.png"),
    ],
}


def run(stage: str) -> None:
    command = [sys.executable, "-m", "sb3_invariant_mbrl.offline", *STAGES[stage], "--threads", "1"]
    print("$", shlex.join(command), flush=True)
    start = time.perf_counter()
    subprocess.run(command, check=True)
    timings = read_record(TIMINGS) or {}
    timings[stage] = time.perf_counter() - start
    save_record(TIMINGS, timings)
    print(f"{stage}: {timings[stage] / 60:.1f} min", flush=True)


def display(stage: str) -> str:
    """The command as a reader would type it, from the repository root."""
    return shlex.join(["python", "-m", "sb3_invariant_mbrl.offline", *STAGES[stage]]).replace(str(ROOT.parent) + "/", "")


def report() -> Path:
    timings = read_record(TIMINGS) or {}
    minutes = ", ".join(f"{stage} {seconds / 60:.0f} min" for stage, seconds in timings.items())
    rows = read_csv(RESULTS / "model_error.csv")
    lines = [
        f"### Test error against number of samples: {ENV}, SAC buffer of 50k steps",
        "",
        "k-step open-loop MSE on the last 5k transitions of the buffer (data of the newest policy), mean ± standard error "
        "over",
        "3 seeds; columns: number of training transitions (the oldest ones). Lower is better. Normalized error (each fit's",
        "own training statistics, so compare trainers within a column):",
        "",
        markdown_table(rows, ("horizon", "trainer"), "size", "error"),
        "",
        "Raw units (one scale for every column):",
        "",
        markdown_table(rows, ("horizon", "trainer"), "size", "raw_error"),
        "",
    ]
    mask_csv = RESULTS / "model_error_mask.csv"
    if mask_csv.exists():
        rows = read_csv(mask_csv)
        final = [row for row in rows if row["updates"] == max(r["updates"] for r in rows)]
        lines += [
            "### Spurious correlations: Humanoid-v4, SAC buffer of 20k steps (10k random)",
            "",
            "Normalized error of the left knee's position on the last 2k transitions after 2000 updates, mean ± standard "
            "error",
            "over 3 seeds. Lower is better.",
            "",
            markdown_table(final, ("scheme",), "horizon", "error"),
            "",
        ]
    lines += [
        f"Produced on a 2-core CPU machine, one thread ({minutes}; {datetime.date.today().isoformat()}) by",
        "`OMP_NUM_THREADS=1 python benchmarks/model_error.py`, which runs:",
        "",
        *(f"    {display(stage)}" for stage in STAGES if stage in timings),
        "",
    ]
    path = RESULTS / "model_error.md"
    write_atomically(path, "\n".join(lines))
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--stage", choices=[*STAGES, "report", "all"], default="all")
    args = parser.parse_args()
    DATA.mkdir(exist_ok=True)
    RESULTS.mkdir(exist_ok=True)
    stages = list(STAGES) if args.stage == "all" else [] if args.stage == "report" else [args.stage]
    for stage in stages:
        run(stage)
    print(report().read_text())


if __name__ == "__main__":
    main()
