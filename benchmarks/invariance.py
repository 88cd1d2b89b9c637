"""
Is the invariance term alive, and what does it do under a policy shift? (issue: "bring the invariance term to life")

Stages, each resumable (one small JSON record per run under ``benchmarks/results/invariance/runs/<stage>/``: commit
them, the report is rebuilt from them; runs already recorded are skipped), each writing its tables to
``benchmarks/results/invariance.md`` and its rows to ``benchmarks/results/invariance_<stage>.csv``. A stage without
all its records (a rerun in progress) keeps its section of the earlier ``invariance.md`` and its CSVs, marked as not
rebuilt from records:

- ``select``: candidate designs on the testbed ``SpuriousCorrelation-v0`` at the smallest size, on selection seeds
  (100, 101) that the report stages never use. The selection rule is fixed in :func:`select_default` and printed.
- ``testbed``: MLE, the literal pseudocode, the default invariant trainer and the best living design on the testbed, sizes 1000
  and 4000,
  seeds 0-4: k-step error in distribution and under the shifted policy, reliance on non-parents, and the
  gradient ratio through training.
- ``cheetah``: the same three on a HalfCheetah-v4 SAC buffer (``offline collect``, 30k steps): fit on the first
  10k transitions, score on the next 5k (in distribution) and on the last 5k (a later policy), seeds 0-4.

Every model of every trainer takes the same number of gradient steps (``--updates``, counted per model).

    OMP_NUM_THREADS=1 python -m benchmarks.invariance --stage alive
    OMP_NUM_THREADS=1 python -m benchmarks.invariance --stage select
    OMP_NUM_THREADS=1 python -m benchmarks.invariance --stage testbed
    OMP_NUM_THREADS=1 python -m benchmarks.invariance --stage cheetah   # after: offline collect (see CHEETAH_COLLECT)
    python -m benchmarks.invariance --stage report                      # tables from the records only
"""

import argparse
import re
import sys
import time
from pathlib import Path
from typing import Any

if not __package__:  # run by its path (python benchmarks/invariance.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np
import torch as th
from tqdm import tqdm

from benchmarks.records import is_recorded, load_records, save_record
from sb3_invariant_mbrl.files import write_atomically
from sb3_invariant_mbrl.offline.evaluate import FitConfig
from sb3_invariant_mbrl.offline.minari_io import load_offline_data
from sb3_invariant_mbrl.offline.report import markdown_table, plot_error_curves, write_csv
from sb3_invariant_mbrl.offline.shift import RELIANCE_FIELDS, SHIFT_FIELDS, buffer_data, shift_run, testbed_data
from sb3_invariant_mbrl.research.trainers import LIVING_OPTIONS
from sb3_invariant_mbrl.summary import mean_std_sem
from sb3_invariant_mbrl.trainers.invariant import InvariantModelTrainer

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"
RECORDS = RESULTS / "invariance" / "runs"
HORIZONS = (1, 3, 5)
#: The testbed stages fit every seed on the same data (``testbed_data``'s data seed 0): their records were measured
#: so, and seeds vary only the models' initialisation and minibatches. Data varied per seed means rerunning them all.
TESTBED_DATA_SEED = 0
TESTBED = "SpuriousCorrelation-v0"
CHEETAH_BUFFER = ROOT / "data" / "halfcheetah_sac_30k.pkl"
CHEETAH_COLLECT = (
    "python -m sb3_invariant_mbrl.offline collect --env HalfCheetah-v4 --steps 30000 --learning-starts 1000 "
    "--output benchmarks/data/halfcheetah_sac_30k.pkl"
)

#: The critic g of every invariant trainer here: one hidden layer of 64, not the paper's 512, so that the runs fit
#: this CPU machine (the testbed's states have 4 variables; HalfCheetah's 17).
SMALL_CRITIC = dict(critic_hidden=(64,))
#: Candidate designs for the default (``select``); each is (trainer name, options).
CANDIDATES: dict[str, tuple[str, dict[str, Any]]] = {
    "mle": ("mle", {}),
    "literal": ("invariant_literal", SMALL_CRITIC),
    **{
        label: (
            "invariant",
            dict(
                critic_update=rule, target_grad_ratio=ratio, temperature=0.1, variables=4, update_models="both", **SMALL_CRITIC
            ),
        )
        for label, rule, ratio in (("relic_r0.3", "relic", 0.3), ("relic_r1", "relic", 1.0), ("frozen_r1", "frozen", 1.0))
    },
}
# critic_update="ema" is not a candidate: on the tests' linear system its raw gradient ratio falls from 0.33 to 0.0025
# within 300 updates (the average only slows the literal critic's collapse), see docs/invariant_trainer.md.
#: Does each critic rule keep the term alive? Raw weight (no gradient-ratio control), so the ratio shows the critic.
CRITIC_RULES: dict[str, tuple[str, dict[str, Any]]] = {
    "literal": ("invariant_literal", SMALL_CRITIC),
    **{
        f"{rule}_tau0.1": (
            "invariant",
            dict(critic_update=rule, temperature=0.1, target_grad_ratio=None, invariance_weight=1.0, **SMALL_CRITIC),
        )
        for rule in ("literal", "relic", "frozen", "ema")
    },
}
#: The report stages: MLE, the pseudocode, and the trainer's defaults as they are in the code when the run is made.
#: ``best_living`` is the selection stage's best eligible living design (``frozen_r1``), reported beside the default.
REPORTED: dict[str, tuple[str, dict[str, Any]]] = {
    "mle": ("mle", {}),
    "literal": ("invariant_literal", SMALL_CRITIC),
    "default": ("invariant", SMALL_CRITIC),
    "best_living": ("invariant", dict(LIVING_OPTIONS, **SMALL_CRITIC)),
}

STAGES: dict[str, dict[str, Any]] = {
    "alive": dict(
        source=TESTBED,
        trainers=CRITIC_RULES,
        sizes=(1000,),
        seeds=(0, 1, 2),
        config=FitConfig(updates=600, batch_size=128, hidden=64),
        test_size=2000,
    ),
    "select": dict(
        source=TESTBED,
        trainers=CANDIDATES,
        sizes=(1000,),
        seeds=(100, 101),
        config=FitConfig(updates=1000, batch_size=128, hidden=64),
        test_size=2000,
    ),
    "testbed": dict(
        source=TESTBED,
        trainers=REPORTED,
        sizes=(1000, 4000),
        seeds=(0, 1, 2, 3, 4),
        config=FitConfig(updates=1000, batch_size=128, hidden=64),
        test_size=2000,
    ),
    "cheetah": dict(
        source=CHEETAH_BUFFER,
        trainers=REPORTED,
        sizes=(10000,),
        seeds=(0, 1, 2, 3, 4),
        config=FitConfig(updates=1000, batch_size=128, hidden=128),
        test_size=5000,
    ),
}


def record_path(stage: str, label: str, size: int, seed: int) -> Path:
    return RECORDS / stage / f"{label}_n{size}_s{seed}.json"


def run_stage(stage: str, progress: bool = True, only: list[str] | None = None) -> None:
    spec = STAGES[stage]
    runs = [
        (label, size, seed)
        for size in spec["sizes"]
        for seed in spec["seeds"]
        for label in spec["trainers"]
        if not only or label in only
    ]
    todo = [run for run in runs if not is_recorded(record_path(stage, *run))]
    print(f"{stage}: {len(runs) - len(todo)} of {len(runs)} runs already recorded")
    if not todo:
        return
    length = max(HORIZONS)
    source = spec["source"]
    if isinstance(source, Path) and not source.exists():
        raise SystemExit(f"error: {source} is missing; make it with: {CHEETAH_COLLECT}")
    if isinstance(source, Path):
        buffer = load_offline_data(source)
        data_for_size = {size: buffer_data(buffer, size, spec["test_size"], length, 2000) for size in spec["sizes"]}
    else:
        data = testbed_data(source, spec["sizes"], spec["test_size"], length, 2000, seed=TESTBED_DATA_SEED)
        data_for_size = {size: data for size in spec["sizes"]}
    config: FitConfig = spec["config"]
    for label, size, seed in tqdm(todo, desc=stage, disable=not progress):
        name, options = spec["trainers"][label]
        ratios: list[float] = []
        trace: list[dict[str, float]] = []

        def watch(done: int, trainer: Any, normalizer: Any) -> None:
            if isinstance(trainer, InvariantModelTrainer) and trainer.diagnostics:
                ratios.append(trainer.diagnostics["invariance_grad_ratio"])  # noqa: B023 (called within this iteration)
                trace.append({"updates": done, **trainer.diagnostics})  # noqa: B023

        start = time.perf_counter()
        rows, reliance, trainer = shift_run(
            (name, options),
            data_for_size[size],
            size,
            seed,
            HORIZONS,
            config,
            check_every=max(config.updates // 20, 1),
            on_fit=watch,
        )
        record = {
            "label": label,
            "trainer": name,
            "options": options,
            "size": size,
            "seed": seed,
            "seconds": time.perf_counter() - start,
            "rows": rows,
            "reliance": reliance,
            "grad_ratio_trace": ratios,
            "diagnostics_trace": trace,
            "trainer_settings": {
                key: value for key, value in vars(trainer).items() if isinstance(value, (int, float, str, bool, type(None)))
            },
        }
        save_record(record_path(stage, label, size, seed), record)


def earlier_sections(path: Path) -> dict[str, str]:
    """The ``## Stage`` sections of an earlier report, by stage: kept for the stages whose records are not here."""
    if not path.exists():
        return {}
    sections = re.split(r"(?m)^(?=## Stage `)", path.read_text())[1:]
    return {re.match(r"## Stage `(\w+)`", section).group(1): section.rstrip("\n") for section in sections}


def rerun_command(stage: str) -> str:
    return f"OMP_NUM_THREADS=1 python -m benchmarks.invariance --stage {stage}"


def without_records(stage: str, section: str) -> str:
    """
    An earlier ``## Stage`` section kept as it was, marked as not rebuilt from committed records (the mark is
    replaced, never repeated, on the next report).
    """
    note = (
        f"Records not committed; rerun with `{rerun_command(stage)}` (a rerun commits its records under "
        f"`benchmarks/results/invariance/runs/{stage}/`; this section is rebuilt from them once all are there)."
    )
    heading, _, rest = section.partition("\n\n")
    if rest.startswith("Records not committed"):
        rest = rest.partition("\n\n")[2]
    return f"{heading}\n\n{note}\n\n{rest}"


def stage_records(stage: str) -> list[dict[str, Any]]:
    """The stage's records that parse (a broken one is left out with a warning, and its run is done again)."""
    return load_records(RECORDS / stage)


def mean_and_error(values: list[float]) -> tuple[float, float]:
    """Mean and std. error over seeds (0 for a lone seed, as the tables print it)."""
    mean, _, sem = mean_std_sem(values, lone=0.0)
    return mean, sem


def paired_to_mle(values: dict[tuple[str, int], float]) -> dict[str, tuple[float, float]]:
    """Per label of ``{(label, seed): value}``: mean and std. error over seeds of value / MLE's value on the same seed."""
    out = {}
    for label in sorted({label for label, _ in values}):
        ratios = [
            values[(label, seed)] / values[("mle", seed)]
            for other, seed in values
            if other == label and ("mle", seed) in values
        ]
        if ratios:
            out[label] = mean_and_error(ratios)
    return out


def ratio_to_mle(records: list[dict[str, Any]], test: str, horizon: int, size: int) -> dict[str, tuple[float, float]]:
    """Per label: mean and std. error over seeds of error / MLE's error on the same seed."""
    errors: dict[tuple[str, int], float] = {}
    for record in records:
        for row in record["rows"]:
            if row["test"] == test and row["horizon"] == horizon and record["size"] == size:
                errors[(record["label"], record["seed"])] = row["error"]
    return paired_to_mle(errors)


def reliance_ratio(records: list[dict[str, Any]], size: int) -> dict[str, tuple[float, float]]:
    """Per label: reliance on non-parents over MLE's on the same seed (mean and std. error)."""
    return paired_to_mle(
        {(r["label"], r["seed"]): r["reliance"]["reliance"] for r in records if r["reliance"] and r["size"] == size}
    )


def select_default(records: list[dict[str, Any]]) -> tuple[str, str]:
    """
    The rule, fixed before the runs: among the living designs (not ``mle``, not ``literal``), keep those whose
    in-distribution error is at most 1.1x MLE's at every k; pick the lowest mean shifted-error ratio (mean over k).
    The pick becomes the default only if its shifted ratio is below 1 at every k; else the literal pseudocode stays.
    """
    size = min(r["size"] for r in records)
    shifted = {k: ratio_to_mle(records, "shifted", k, size) for k in HORIZONS}
    in_dist = {k: ratio_to_mle(records, "in_distribution", k, size) for k in HORIZONS}
    living = [label for label in shifted[HORIZONS[0]] if label not in ("mle", "literal")]
    eligible = [label for label in living if all(in_dist[k][label][0] <= 1.1 for k in HORIZONS)]
    if not eligible:
        return "literal", f"no living design keeps the in-distribution error within 1.1x MLE's at every k ({living})"
    best = min(eligible, key=lambda label: np.mean([shifted[k][label][0] for k in HORIZONS]))
    if all(shifted[k][best][0] < 1.0 for k in HORIZONS):
        return best, f"{best}: lowest mean shifted-error ratio among {eligible}, below MLE at every k"
    return "literal", f"the best eligible design {best} does not beat MLE under the shift at every k"


def stage_tables(stage: str, records: list[dict[str, Any]]) -> list[str]:
    lines = [f"## Stage `{stage}`", ""]
    rows = [{"trainer": r["label"], **row} for r in records for row in r["rows"]]
    write_csv(rows, RESULTS / f"invariance_{stage}.csv", SHIFT_FIELDS)
    for test in ("in_distribution", "shifted"):
        lines += [
            f"k-step error, {test} (normalized; mean ± std. error over seeds):",
            "",
            markdown_table([row for row in rows if row["test"] == test], ("horizon", "trainer"), "size", "error"),
            "",
        ]
    for size in sorted({r["size"] for r in records}):
        lines += [
            f"Ratio to MLE on the same seed, N = {size} (mean ± std. error):",
            "",
            "| trainer | "
            + " | ".join(f"{test} k={k}" for test in ("shifted", "in_distribution") for k in HORIZONS)
            + " | reliance |",
            "|---" * (2 * len(HORIZONS) + 2) + "|",
        ]
        cells = {(test, k): ratio_to_mle(records, test, k, size) for test in ("shifted", "in_distribution") for k in HORIZONS}
        reliance = reliance_ratio(records, size)
        for label in sorted(cells[("shifted", 1)]):
            parts = [f"{cells[key][label][0]:.3f} ± {cells[key][label][1]:.3f}" for key in cells]
            rel = f"{reliance[label][0]:.3f} ± {reliance[label][1]:.3f}" if label in reliance else "-"
            lines.append(f"| {label} | " + " | ".join(parts) + f" | {rel} |")
        lines.append("")
    reliance_rows = [{"trainer": r["label"], **r["reliance"]} for r in records if r["reliance"]]
    if reliance_rows:
        write_csv(reliance_rows, RESULTS / f"invariance_{stage}_reliance.csv", RELIANCE_FIELDS)
        lines += [
            "Reliance on non-parents (mean non-parent / parent input sensitivity):",
            "",
            markdown_table(reliance_rows, ("trainer",), "size", "reliance"),
            "",
        ]
    traces = {r["label"]: [] for r in records if r["grad_ratio_trace"]}
    for r in records:
        if r["grad_ratio_trace"]:
            traces[r["label"]] += r["grad_ratio_trace"][1:]  # after the first measurement
    if traces:
        lines += [
            "`invariance_grad_ratio` through training (after the first measurement; all seeds and sizes):",
            "",
            "| trainer | min | median | max |",
            "|---|---|---|---|",
        ]
        lines += [f"| {label} | {min(v):.3g} | {np.median(v):.3g} | {max(v):.3g} |" for label, v in traces.items() if v]
        lines.append("")
    if stage == "alive":
        lines += [
            "Diagnostics through training (mean over seeds): raw gradient ratio ||grad inv|| / ||grad MLE|| at lambda = 1, "
            "and the std. of the critic's cosine matrix:",
            "",
            "| trainer | updates | raw grad ratio | similarity spread |",
            "|---|---|---|---|",
        ]
        for label in sorted({r["label"] for r in records}):
            points: dict[int, list[tuple[float, float]]] = {}
            for r in records:
                if r["label"] == label:
                    for point in r["diagnostics_trace"]:
                        points.setdefault(point["updates"], []).append(
                            (point["invariance_raw_grad_ratio"], point["critic_similarity_spread"])
                        )
            for updates in sorted({*sorted(points)[:: max(len(points) // 4, 1)], max(points, default=0)} & set(points)):
                raw, spread = np.mean(points[updates], axis=0)
                lines.append(f"| {label} | {updates} | {raw:.3g} | {spread:.3g} |")
        lines.append("")
    lines.append(
        "Seconds per run (mean): "
        + ", ".join(
            f"{label} {np.mean([r['seconds'] for r in records if r['label'] == label]):.0f}"
            for label in sorted({r["label"] for r in records})
        )
    )
    lines.append("")
    if stage == "select":
        choice, why = select_default(records)
        lines += [f"**Selection rule outcome:** `{choice}` ({why}).", ""]
    if stage != "select":
        shifted = [{**row, "trainer": f"{row['trainer']} ({row['test']})"} for row in rows]
        plot_error_curves(
            shifted,
            RESULTS / f"invariance_{stage}_figure.png",
            x="size",
            line="trainer",
            xlabel="number of samples",
            log_x=len({r["size"] for r in records}) > 1,
            title=f"{stage}: k-step error under a policy shift",
        )
    return lines


def report() -> None:
    lines = [
        "# Invariance benchmark (`benchmarks/invariance.py`)",
        "",
        "Machine: 2-core CPU machine, one thread per run (shared with other jobs, so seconds are indicative).",
        "",
    ]
    earlier = earlier_sections(RESULTS / "invariance.md")
    for stage in STAGES:
        records = stage_records(stage)
        expected = len(STAGES[stage]["trainers"]) * len(STAGES[stage]["sizes"]) * len(STAGES[stage]["seeds"])
        if stage in earlier and len(records) < expected:  # an earlier full table is kept until the rerun is complete
            lines += [without_records(stage, earlier[stage]), ""]
        elif records:
            tables = stage_tables(stage, records)
            lines += tables[:2] + [f"{len(records)} of {expected} runs recorded.", ""] + tables[2:]
    text = "\n".join(lines)
    write_atomically(RESULTS / "invariance.md", text.rstrip("\n") + "\n")
    print(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--stage", choices=[*STAGES, "report"], required=True)
    parser.add_argument("--only", nargs="+", help="run only these trainer labels of the stage")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args()
    th.set_num_threads(1)
    if args.stage != "report":
        run_stage(args.stage, progress=not args.no_progress, only=args.only)
    report()


if __name__ == "__main__":
    main()
