"""
Issue 40's calibration of ``discovery="drop_test"``: its effect floor ``min_rise`` and false discovery rate ``fdr``,
chosen by :data:`~benchmarks.parent_test_probe.CALIBRATION_RULE` (written before these runs) on data the tables never
use. Three stages, each resumable (rerun the same command after a stop):

- ``testbed``: both testbed variants, N = 1000, 4000, 16000, the selection seeds 100-102; one drop_test warm-up per
  run (the causal benchmark's fit), then every setting's mask from the same held-out errors
  (:meth:`~sb3_invariant_mbrl.research.discovery.TestedDropDiscovery.drop_errors`), with its graph F1. One JSON record
  per run under ``benchmarks/results/causal/calibration/``.
- ``walker``: the Figure 5 protocol (``offline shift``, paper_experiments' fit) on a Walker2d-v4 buffer of 100k SAC
  steps, N = 5k, 20k, 80k, seeds 100-102: MLE and the causal trainer with each setting, into one CSV (resumed row by
  row). The buffer comes from ``--stage collect`` (``offline collect``, about an hour on one core; not committed).
- ``report``: the table and the rule's verdict -> ``benchmarks/results/causal/parent_test_calibration.md``.

    OMP_NUM_THREADS=1 python -m benchmarks.parent_test_calibration --stage testbed
    OMP_NUM_THREADS=1 python -m benchmarks.parent_test_calibration --stage collect
    OMP_NUM_THREADS=1 python -m benchmarks.parent_test_calibration --stage walker
    python -m benchmarks.parent_test_calibration --stage report
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

if not __package__:  # run by its path: the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np

from benchmarks.jobs import run_jobs
from benchmarks.parent_test_probe import CALIBRATION_RULE, SEEDS, SIZES, WARMUP_UPDATES, selection_runs
from benchmarks.records import load_records
from sb3_invariant_mbrl.files import write_atomically

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results" / "causal"
RUNS = RESULTS / "calibration"
OUTPUT = RESULTS / "parent_test_calibration.md"
WALKER = "Walker2d-v4"
WALKER_CSV = RESULTS / "calibration_walker2d.csv"
WALKER_BUFFER = ROOT / "data" / "walker2d_sac_100k.pkl"
WALKER_SIZES = ("5000", "20000", "80000")
MIN_RISES = (0.05, 0.1, 0.2)
FDRS = (0.01, 0.05)
#: The rule's bar on the testbed, at N >= F1_FROM, and its tie margin on Walker2d's error ratio.
F1_BAR, F1_FROM, TIE = 0.95, 4000, 0.01


def settings() -> list[tuple[float, float]]:
    """Every (min_rise, fdr) the rule chooses among."""
    return [(min_rise, fdr) for min_rise in MIN_RISES for fdr in FDRS]


def label(min_rise: float, fdr: float) -> str:
    """A setting's name in the records and the CSV (a plain identifier, as ``offline shift`` labels must be)."""
    return f"rise{min_rise:g}_fdr{fdr:g}".replace(".", "p")


def run_path(env_id: str, size: int, seed: int) -> Path:
    return RUNS / f"{env_id}_N{size}_s{seed}.json"


def testbed_record(env_id: str, size: int, seed: int) -> dict[str, Any]:
    """One drop_test warm-up on the testbed, then each setting's mask from the same held-out errors, with its F1."""
    import torch as th

    from benchmarks.causal import CONFIG, HORIZONS, MAX_TEST_WINDOWS, TEST_SIZE
    from sb3_invariant_mbrl.offline.evaluate import fresh_world_model
    from sb3_invariant_mbrl.offline.shift import testbed_data
    from sb3_invariant_mbrl.trainers.causal import edge_agreement
    from sb3_invariant_mbrl.trainers.parent_tests import significant_edges

    th.set_num_threads(1)
    data = testbed_data(env_id, [size], TEST_SIZE, max(HORIZONS), MAX_TEST_WINDOWS, seed=seed)
    th.manual_seed(seed)
    world_model = fresh_world_model(
        "causal",
        data.train,
        (0, size),
        seed,
        CONFIG,
        max(HORIZONS),
        discovery="drop_test",
        warmup_updates=WARMUP_UPDATES + 1,
    )
    for _ in range(WARMUP_UPDATES):
        world_model.update()
    trainer = world_model.trainer
    rule = trainer.discovery
    rule.set_data_size(trainer.data_size)  # as the trainer tells the rule when it fixes the mask
    full, dropped = rule.drop_errors(trainer.model, world_model.sample)
    record: dict[str, Any] = dict(env=env_id, size=size, seed=seed, scored=int(full.shape[0]), f1={}, edges={})
    for min_rise, fdr in settings():
        kept = significant_edges(full, dropped, fdr, min_rise, rule.free_edges)[0] | ~rule.free_edges
        learned = kept.cpu().numpy()
        record["f1"][label(min_rise, fdr)] = edge_agreement(learned, data.parents)["f1"]
        record["edges"][label(min_rise, fdr)] = int(learned.sum())
    return record


def walker_command(device: str = "cpu") -> list[str]:
    """The ``offline shift`` command of the walker stage: MLE and every setting, resumed into :data:`WALKER_CSV`."""
    from benchmarks.paper_experiments import offline, resumed_into, shift_scoring

    causal = {
        label(min_rise, fdr): dict(discovery="drop_test", discovery_kwargs=dict(min_rise=min_rise, fdr=fdr))
        for min_rise, fdr in settings()
    }
    return offline(
        "shift",
        str(WALKER_BUFFER),
        "--trainers",
        "mle",
        *(f"{name}=causal" for name in causal),
        "--trainer-kwargs",
        json.dumps(causal),
        "--sizes",
        *WALKER_SIZES,
        *shift_scoring([str(seed) for seed in SEEDS]),
        *resumed_into(WALKER_CSV, ["--threads", "1", "--device", device]),
    )


def collect_command() -> list[str]:
    """``offline collect`` of the Walker2d-v4 buffer, as paper_experiments collects its buffers (seed 0)."""
    from benchmarks.paper_experiments import BUFFER_STEPS, offline

    return offline(
        *("collect", "--env", WALKER, "--steps", str(BUFFER_STEPS), "--learning-starts", "10000", "--seed", "0"),
        *("--output", str(WALKER_BUFFER), "--threads", "1"),
    )


def testbed_f1(records: list[dict[str, Any]]) -> dict[str, dict[str, dict[int, float]]]:
    """Mean F1 over the seeds: setting -> env -> N."""
    means: dict[str, dict[str, dict[int, float]]] = {}
    for name in (label(*setting) for setting in settings()):
        for env_id in sorted({r["env"] for r in records}):
            for size in sorted({r["size"] for r in records if r["env"] == env_id}):
                runs = [r["f1"][name] for r in records if r["env"] == env_id and r["size"] == size]
                means.setdefault(name, {}).setdefault(env_id, {})[size] = float(np.mean(runs))
    return means


def walker_ratios(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Per setting, the mean over N and seeds of its shifted 1-step error over MLE's (same N and seed)."""
    shifted = {(r["trainer"], r["seed"], r["size"]): r["error"] for r in rows if r["test"] == "shifted" and r["horizon"] == 1}
    ratios: dict[str, float] = {}
    for name in (label(*setting) for setting in settings()):
        pairs = [
            value / shifted[("mle", seed, size)]
            for (trainer, seed, size), value in shifted.items()
            if trainer == name and ("mle", seed, size) in shifted
        ]
        if pairs:
            ratios[name] = float(np.mean(pairs))
    return ratios


def passes_bar(f1: dict[str, dict[str, dict[int, float]]], name: str, envs: list[str]) -> bool:
    """Whether setting ``name`` has a mean F1 of at least :data:`F1_BAR` at every N >= :data:`F1_FROM` on every variant."""
    return all(
        any(size >= F1_FROM for size in f1[name].get(env_id, {}))
        and all(value >= F1_BAR for size, value in f1[name][env_id].items() if size >= F1_FROM)
        for env_id in envs
    )


def choose(f1: dict[str, dict[str, dict[int, float]]], ratios: dict[str, float], envs: list[str]) -> str | None:
    """
    The rule: among the settings that pass the testbed's bar (:func:`passes_bar`), the lowest Walker2d-v4 ratio; within
    :data:`TIE` of it, the larger min_rise, then the smaller fdr. None when no setting passes the bar or none has a
    Walker2d-v4 ratio.
    """
    passing = [setting for setting in settings() if passes_bar(f1, label(*setting), envs) and label(*setting) in ratios]
    if not passing:
        return None
    best = min(ratios[label(*setting)] for setting in passing)
    tied = [setting for setting in passing if ratios[label(*setting)] <= best + TIE]
    return label(*max(tied, key=lambda setting: (setting[0], -setting[1])))


def table(records: list[dict[str, Any]], rows: list[dict[str, Any]]) -> str:
    """The table and the rule's verdict, from the testbed records and the Walker2d-v4 CSV's rows."""
    from sb3_invariant_mbrl.envs.spurious import TESTBED_ENVS

    f1 = testbed_f1(records)
    ratios = walker_ratios(rows)
    expected = len(TESTBED_ENVS) * len(SIZES) * len(SEEDS)
    walker_fits = len({(r["trainer"], r["seed"], r["size"]) for r in rows})
    walker_expected = (1 + len(settings())) * len(WALKER_SIZES) * len(SEEDS)
    lines = [
        "# Calibrating drop_test's min_rise and fdr (issue 40)",
        "",
        "Rebuilt by `python -m benchmarks.parent_test_calibration --stage report` from "
        "`benchmarks/results/causal/calibration/` and `calibration_walker2d.csv`; the runs by `--stage testbed` and "
        "`--stage walker` (`OMP_NUM_THREADS=1`). The rule, written before the runs:",
        "",
        f"> {CALIBRATION_RULE}",
        "",
        f"Testbed runs recorded: {len(records)} of {expected}. Walker2d-v4 fits recorded: {walker_fits} of {walker_expected}.",
        "",
        "| setting | " + " | ".join(f"{env_id} F1 (N={size})" for env_id in TESTBED_ENVS for size in SIZES) + " | "
        f"{WALKER} shifted 1-step error / MLE's |",
        "|---|" + "---|" * (len(TESTBED_ENVS) * len(SIZES) + 1),
    ]
    names = [label(*setting) for setting in settings()]
    for name in names:
        cells = [
            f"{f1[name][env_id][size]:.3f}" if size in f1.get(name, {}).get(env_id, {}) else "-"
            for env_id in TESTBED_ENVS
            for size in SIZES
        ]
        ratio = f"{ratios[name]:.3f}" if name in ratios else "-"
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {ratio} |")
    testbed_complete = len(records) == expected
    passing = [name for name in names if testbed_complete and passes_bar(f1, name, list(TESTBED_ENVS))]
    if testbed_complete and not passing:
        worst = {
            name: min((by_size[size], env_id) for env_id, by_size in f1[name].items() for size in by_size if size >= F1_FROM)
            for name in names
        }
        closest = max(value for value, _ in worst.values())
        nearest = ", ".join(f"`{name}` ({worst[name][1]})" for name in names if worst[name][0] == closest)
        verdict = (
            f"No setting keeps the testbed's graph: none reaches a mean F1 of {F1_BAR} at every N >= {F1_FROM} on both "
            f"variants (the closest reach {closest:.3f} at worst: {nearest}), so by the rule none becomes a default, "
            "whatever the Walker2d-v4 fits would give."
        )
    elif not testbed_complete or walker_fits < walker_expected:
        verdict = "Not decided: the runs are not all recorded yet (the rule is applied to complete runs only)."
    else:
        chosen = choose(f1, ratios, list(TESTBED_ENVS))
        verdict = f"The rule chooses `{chosen}`." if chosen else "No setting passes the rule: none becomes a default."
    lines += ["", f"**Verdict.** {verdict}"]
    return "\n".join(lines)


def report() -> str:
    """Rebuild :data:`OUTPUT` from what is recorded, and return it."""
    from sb3_invariant_mbrl.offline.report import read_csv

    text = table(load_records(RUNS), read_csv(WALKER_CSV) if WALKER_CSV.exists() else [])
    write_atomically(OUTPUT, text + "\n")
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--stage", choices=["testbed", "collect", "walker", "report"], required=True)
    parser.add_argument("--device", default="cpu", help="the walker stage's fits (cpu or cuda)")
    args = parser.parse_args(argv)
    if args.stage == "report":
        print(report())
        return
    if args.stage == "testbed":
        run_jobs(selection_runs(run_path, testbed_record), "drop_test calibration (testbed)", report)
        return
    if args.stage == "collect":
        if WALKER_BUFFER.exists():
            print(f"{WALKER_BUFFER.relative_to(ROOT.parent)} exists: nothing to collect.")
            return
        subprocess.run(collect_command(), check=True, cwd=ROOT.parent)
        return
    if not WALKER_BUFFER.exists():
        sys.exit(f"error: {WALKER_BUFFER.relative_to(ROOT.parent)} is missing: run --stage collect first.")
    subprocess.run(walker_command(args.device), check=True, cwd=ROOT.parent)
    report()


if __name__ == "__main__":
    main()
