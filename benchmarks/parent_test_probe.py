"""
Issue 40's first probe of a statistical parent test, before any rule is built on it: after the drop rule's warm-up
(500 updates with random input drops, the causal benchmark's fit settings), which edges would a paired one-sided
test with Benjamini-Hochberg control keep (:mod:`sb3_invariant_mbrl.trainers.parent_tests`), scored on the training
transitions themselves or on fresh transitions of the same behaviour policy (held out), with and without a floor on
the effect (the error's relative rise when the input is dropped)? The drop rule's fixed ratio 1.5 is the reference.

    OMP_NUM_THREADS=1 python -m benchmarks.parent_test_probe        # the records (resumable), then the table
    python -m benchmarks.parent_test_probe --report                 # only the table

Both testbed variants, N = 1000, 4000, 16000, the selection seeds 100-102 (the testbed table never uses them).
The scored transitions are one per window, N / 2 of them (at least 512, at most 8192). Records go to
``benchmarks/results/causal/probe/``, the table to ``benchmarks/results/causal/parent_test_probe.md``. This probe
chooses nothing: it says what a rule must add to the test to keep the testbed's graph.
"""

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

if not __package__:  # run by its path (python benchmarks/parent_test_probe.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np

from benchmarks.jobs import Job, run_jobs
from benchmarks.records import load_records
from sb3_invariant_mbrl.files import write_atomically

RESULTS = Path(__file__).resolve().parent / "results" / "causal"
RUNS = RESULTS / "probe"
OUTPUT = RESULTS / "parent_test_probe.md"
SIZES = (1000, 4000, 16000)
SEEDS = (100, 101, 102)
#: The held-out transitions' data seed is the run's plus this (fresh behaviour-policy episodes).
HELD_OUT_SEED_OFFSET = 1000
FDRS = (0.01, 0.05)
#: Floors on the mean relative rise of the error, ``mean(dropped - full) / mean(full)``, besides significance.
EFFECT_FLOORS = (0.0, 0.05, 0.2)
DROP_THRESHOLD = 1.5
WARMUP_UPDATES = 500
MIN_SCORED, MAX_SCORED = 512, 8192


#: How ``discovery="drop_test"``'s floor and rate will be chosen (issue 40), written before the calibration runs (run by
#: ``benchmarks.parent_test_calibration``).
CALIBRATION_RULE = (
    "drop_test's min_rise (0.05, 0.1 or 0.2) and fdr (0.01 or 0.05) are chosen on data the tables never use: the "
    "testbed's selection seeds 100-102 (both variants, N = 1000, 4000 and 16000, the causal benchmark's fit) and a "
    "Walker2d-v4 buffer of 100k SAC steps (offline collect, seed 0), fit as the Figure 5 protocol at N = 5k, 20k and "
    "80k with seeds 100-102. Among the settings whose mean graph F1 is at least 0.95 at N >= 4000 on both testbed "
    "variants, the one with the lowest mean shifted 1-step error over MLE's on Walker2d-v4 wins; within 0.01 of it, "
    "the larger min_rise (the sparser mask), then the smaller fdr. If no setting reaches the F1, none becomes a default."
)


def selection_runs(path: Callable[[str, int, int], Path], record: Callable[..., dict[str, Any]]) -> list[Job]:
    """One job per testbed variant, N and selection seed, seed-major: ``record(env_id, size, seed)`` into ``path(...)``."""
    from sb3_invariant_mbrl.envs.spurious import TESTBED_ENVS

    return [
        (path(env_id, size, seed), (record, env_id, size, seed)) for seed in SEEDS for env_id in TESTBED_ENVS for size in SIZES
    ]


def run_path(env_id: str, size: int, seed: int) -> Path:
    return RUNS / f"{env_id}_N{size}_s{seed}.json"


def rules() -> list[str]:
    return [f"ratio>{DROP_THRESHOLD}"] + [f"fdr{q} floor{floor}" for q in FDRS for floor in EFFECT_FLOORS]


def probe_record(env_id: str, size: int, seed: int) -> dict[str, Any]:
    """One warm-up, then every rule's mask on both scorings, with its F1 against the true parents."""
    import torch as th

    from benchmarks.causal import CONFIG, HORIZONS, MAX_TEST_WINDOWS, TEST_SIZE
    from sb3_invariant_mbrl.offline.evaluate import fresh_world_model, window_sampler
    from sb3_invariant_mbrl.offline.shift import testbed_data
    from sb3_invariant_mbrl.trainers.causal import edge_agreement
    from sb3_invariant_mbrl.trainers.discovery import first_step_errors
    from sb3_invariant_mbrl.trainers.parent_tests import significant_edges

    th.set_num_threads(1)
    data = testbed_data(env_id, [size], TEST_SIZE, max(HORIZONS), MAX_TEST_WINDOWS, seed=seed)
    fresh = testbed_data(env_id, [size], TEST_SIZE, max(HORIZONS), MAX_TEST_WINDOWS, seed=seed + HELD_OUT_SEED_OFFSET)
    th.manual_seed(seed)
    world_model = fresh_world_model(
        "causal", data.train, (0, size), seed, CONFIG, max(HORIZONS), discovery="drop", warmup_updates=WARMUP_UPDATES + 1
    )
    for _ in range(WARMUP_UPDATES):
        world_model.update()
    model, rule = world_model.trainer.model, world_model.trainer.discovery
    held_out = window_sampler(fresh.train, 1, (0, size), np.random.default_rng(seed))

    def from_held_out(count: int):
        windows = held_out(count)
        windows.observations = world_model.normalize(windows.observations)
        return windows

    scored = int(min(max(size // 2, MIN_SCORED), MAX_SCORED))
    n_inputs = rule.obs_dim + rule.action_dim
    record: dict[str, Any] = dict(env=env_id, size=size, seed=seed, scored=scored, masks={}, f1={}, edges={})
    for scoring, sample in (("in-sample", world_model.sample), ("held-out", from_held_out)):
        with th.no_grad():
            windows = sample(scored)
            full = first_step_errors(model, windows)
            drops = 1.0 - th.eye(n_inputs)
            dropped = th.stack([first_step_errors(model, windows, drops[j]) for j in range(n_inputs)], dim=-1)
        free = rule.free_edges
        ratio = (dropped.mean(0) + 1e-6) / (full.mean(0).unsqueeze(-1) + 1e-6)
        masks = {f"ratio>{DROP_THRESHOLD}": (ratio > DROP_THRESHOLD) | ~free}
        for q in FDRS:
            for floor in EFFECT_FLOORS:
                masks[f"fdr{q} floor{floor}"] = significant_edges(full, dropped, q, floor, free)[0] | ~free
        for name, mask in masks.items():
            key = f"{scoring} {name}"
            learned = mask.cpu().numpy()
            record["masks"][key] = learned.astype(int).tolist()
            record["f1"][key] = edge_agreement(learned, data.parents)["f1"]
            record["edges"][key] = int(learned.sum())
    return record


def table(records: list[dict[str, Any]]) -> str:
    """Mean F1 (and edges) over the seeds, per env, N, scoring and rule."""
    lines = [
        "# A statistical parent test on the testbed: what it keeps (issue 40's probe)",
        "",
        "Rebuilt by `python -m benchmarks.parent_test_probe --report` from `benchmarks/results/causal/probe/`; runs by "
        "`OMP_NUM_THREADS=1 python -m benchmarks.parent_test_probe`. After the drop rule's 500-update warm-up, each "
        "rule's mask on N / 2 scored transitions (512 to 8192): the training ones (in-sample) or fresh ones of the "
        "behaviour policy (held-out). `fdr q floor f`: Benjamini-Hochberg at q on the paired one-sided test, and a mean "
        "relative rise of the error of at least f. Mean graph F1 against the true parents over the selection seeds (the "
        "edges kept, and the seeds).",
        "",
    ]
    envs = sorted({r["env"] for r in records})
    scorings = ("in-sample", "held-out")
    for env_id in envs:
        sizes = sorted({r["size"] for r in records if r["env"] == env_id})
        lines += [f"## {env_id}", "", "| scoring | rule | " + " | ".join(f"N={s}" for s in sizes) + " |"]
        lines.append("|---|---|" + "---|" * len(sizes))
        for scoring in scorings:
            for name in rules():
                cells = []
                for size in sizes:
                    runs = [r for r in records if r["env"] == env_id and r["size"] == size]
                    key = f"{scoring} {name}"
                    f1 = np.mean([r["f1"][key] for r in runs])
                    edges = np.mean([r["edges"][key] for r in runs])
                    cells.append(f"{f1:.2f} ({edges:.0f}, {len(runs)} seeds)")
                lines.append(f"| {scoring} | {name} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def write_table() -> str:
    text = table(load_records(RUNS))
    write_atomically(OUTPUT, text + "\n")
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--report", action="store_true", help="only rebuild the table from the records")
    args = parser.parse_args(argv)
    if args.report:
        print(write_table())
        return
    run_jobs(selection_runs(run_path, probe_record), "parent-test probe", write_table)


if __name__ == "__main__":
    main()
