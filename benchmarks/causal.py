"""
The causal world model on the ground-truth testbed (issue 23): which discovery rule is the default, and how close
the learned graph gets to the oracle under the policy shift.

Stages, each resumable (one small JSON record per run under ``benchmarks/results/causal/<stage>/``, committed; a
recorded run is skipped, a record that does not parse is rerun):

- ``select``: the discovery rules (``drop``, ``gated``) and the oracle on both testbed variants at N = 1000 and
  4000, on selection seeds (100-102) that the table never uses. The rule that picks the default is fixed in
  :data:`SELECTION_RULE` before the runs and applied by :func:`select_default`.
- ``testbed``: the evidence table: both variants, N = 500, 1000, 4000, 16000, seeds 0-4 (the data varies with the
  seed), trainers MLE, dense, oracle and the rules: graph F1, in-distribution and shifted error at k = 1, 3, 5.
- ``cost``: one causal update against one MLE update at the CPU preset's model size (HalfCheetah's sizes;
  ``--cost-sizes Humanoid-v4``: Humanoid's 376 state variables, where the per-variable networks cost the most).
- ``report``: the markdown tables from the records only (``benchmarks/results/causal/causal.md``).

Every fit: 1000 updates of 128 windows of 5 transitions, width 64 (the issue's settings).

    nice -n 10 env OMP_NUM_THREADS=1 python -m benchmarks.causal --stage select
    nice -n 10 env OMP_NUM_THREADS=1 python -m benchmarks.causal --stage testbed
    OMP_NUM_THREADS=1 python -m benchmarks.causal --stage cost [--cost-sizes Humanoid-v4]
    python -m benchmarks.causal --stage report

Two processes given the same ``select`` or ``testbed`` command split its runs (:func:`benchmarks.claims.claim`).
"""

import argparse
import math
import statistics
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

if not __package__:  # run by its path (python benchmarks/causal.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np
import torch as th

from benchmarks.claims import claim, release
from benchmarks.records import load_records, read_record, save_record
from sb3_invariant_mbrl.algorithms.presets import CPU
from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.envs.spurious import TESTBED_ENVS
from sb3_invariant_mbrl.files import write_atomically
from sb3_invariant_mbrl.offline.evaluate import FitConfig
from sb3_invariant_mbrl.offline.shift import ShiftData, shift_run, testbed_data
from sb3_invariant_mbrl.summary import mean_std_sem
from sb3_invariant_mbrl.trainers import make_trainer
from sb3_invariant_mbrl.trainers.causal import edge_agreement

RESULTS = Path(__file__).resolve().parent / "results" / "causal"
HORIZONS = (1, 3, 5)
CONFIG = FitConfig(updates=1000, batch_size=128, hidden=64)
TEST_SIZE, MAX_TEST_WINDOWS = 2000, 1000
RULES = ("drop", "gated")

#: Fixed before the selection runs.
SELECTION_RULE = (
    "The default discovery rule is the one of drop and gated with the higher mean graph F1 over both testbed "
    "variants, N = 1000 and 4000, seeds 100-102; if the two means are within 0.01, the one with the lower mean "
    "shifted k=1 error relative to the oracle (same variant, N and seed) wins."
)


def trainer_choices(env_id: str) -> dict[str, tuple[str, dict[str, Any]]]:
    """Every trainer of the tables, by label."""
    choices: dict[str, tuple[str, dict[str, Any]]] = {
        "mle": ("mle", {}),
        "dense": ("causal", dict(discovery="dense")),
        "oracle": ("causal", dict(discovery="oracle", mask=env_id)),
    }
    for rule in (*RULES, DEFAULT_RULE):
        choices[rule] = ("causal", dict(discovery=rule))
    choices[CANDIDATE_RULE] = ("causal", dict(discovery=DEFAULT_RULE, discovery_kwargs=dict(floor_decay=0.5)))
    return choices


#: Issue 40's default rule, chosen by the parent-test calibration (``benchmarks/parent_test_calibration.py``): the
#: testbed table has its rows beside issue 23's rules.
DEFAULT_RULE = "drop_test"
#: The calibration's fourth-round choice (drop_test with a floor falling with the data, ``floor_decay=0.5``), measured
#: beside the default before it may replace it.
CANDIDATE_RULE = "drop_test_decay"
STAGES: dict[str, dict[str, Any]] = {
    "select": dict(sizes=(1000, 4000), seeds=(100, 101, 102), trainers=("oracle", *RULES)),
    "testbed": dict(
        sizes=(500, 1000, 4000, 16000),
        seeds=(0, 1, 2, 3, 4),
        trainers=("mle", "dense", "oracle", *RULES, DEFAULT_RULE, CANDIDATE_RULE),
    ),
}


def write_record(path: Path, record: dict[str, Any]) -> None:
    """Save ``record`` atomically with its keys sorted (the committed records' form)."""
    save_record(path, record, sort_keys=True)


def record_path(stage: str, env_id: str, size: int, trainer: str, seed: int) -> Path:
    return RESULTS / stage / f"{env_id}_N{size}_{trainer}_s{seed}.json"


def one_run(data: ShiftData, env_id: str, size: int, label: str, seed: int) -> dict[str, Any]:
    """Fit one trainer on the first ``size`` behaviour steps and score it (see :func:`shift_run`)."""
    start = time.perf_counter()
    rows, reliance, trainer = shift_run(trainer_choices(env_id)[label], data, size, seed, HORIZONS, CONFIG)
    seconds = time.perf_counter() - start
    record: dict[str, Any] = {
        "env": env_id,
        "size": size,
        "trainer": label,
        "seed": seed,
        "data_seed": seed,
        "updates": CONFIG.updates,
        "fit_seconds": seconds,
        "error": {f"{row['test']}_k{row['horizon']}": row["error"] for row in rows},
        "reliance": None if reliance is None else reliance["reliance"],
    }
    if hasattr(trainer, "parent_mask"):
        mask = trainer.parent_mask()
        record.update(edges=int(mask.sum()), mask=mask.astype(int).tolist(), **edge_agreement(mask, data.parents))
    return record


def run_stage(stage: str) -> None:
    spec = STAGES[stage]
    for seed in spec["seeds"]:  # seed by seed, both variants, so a partial table has every variant
        for env_id in TESTBED_ENVS:
            todo = [
                (size, label)
                for size in spec["sizes"]
                for label in spec["trainers"]
                if read_record(record_path(stage, env_id, size, label, seed)) is None
            ]
            if not todo:
                continue
            data = testbed_data(env_id, spec["sizes"], TEST_SIZE, max(HORIZONS), MAX_TEST_WINDOWS, seed=seed)
            for size, label in todo:
                path = record_path(stage, env_id, size, label, seed)
                if not claim(path):  # recorded, or running in another process
                    continue
                try:
                    record = one_run(data, env_id, size, label, seed)
                    write_record(path, record)
                finally:
                    release(path)
                print(f"{stage} {env_id} N={size} {label} seed={seed}: {record['error']} F1={record.get('f1')}", flush=True)


def records(stage: str) -> list[dict[str, Any]]:
    return load_records(RESULTS / stage)


def _mean(values: Iterable[float]) -> float:
    """The mean (:func:`~sb3_invariant_mbrl.summary.mean_std_sem`), NaN when there is no value (a table's "-")."""
    values = list(values)
    return mean_std_sem(values)[0] if values else math.nan


def select_default(found: list[dict[str, Any]]) -> tuple[str, dict[str, dict[str, float]]]:
    """Apply :data:`SELECTION_RULE` to the selection records: ``(winner, {rule: {mean_f1, shifted_k1_vs_oracle}})``."""
    oracle = {(r["env"], r["size"], r["seed"]): r["error"]["shifted_k1"] for r in found if r["trainer"] == "oracle"}
    summary = {}
    for rule in RULES:
        runs = [r for r in found if r["trainer"] == rule and (r["env"], r["size"], r["seed"]) in oracle]
        summary[rule] = {
            "runs": len(runs),
            "mean_f1": _mean(r["f1"] for r in runs),
            "shifted_k1_vs_oracle": _mean(r["error"]["shifted_k1"] / oracle[(r["env"], r["size"], r["seed"])] for r in runs),
        }
    first, second = RULES
    if abs(summary[first]["mean_f1"] - summary[second]["mean_f1"]) > 0.01:
        winner = max(RULES, key=lambda rule: summary[rule]["mean_f1"])
    else:
        winner = min(RULES, key=lambda rule: summary[rule]["shifted_k1_vs_oracle"])
    return winner, summary


def random_windows(obs_dim: int, action_dim: int, horizon: int, batch: int, rng: np.random.Generator) -> TransitionWindows:
    def tensor(*shape: int) -> th.Tensor:
        return th.as_tensor(rng.normal(size=shape), dtype=th.float32)

    return TransitionWindows(
        observations=tensor(horizon + 1, batch, obs_dim),
        actions=tensor(horizon, batch, action_dim).clamp(-1, 1),
        rewards=tensor(horizon, batch),
        terminated=th.zeros(horizon, batch),
    )


#: The cost stage's sizes: its record and :func:`measure_cost`'s options (Humanoid's updates cost about a second each
#: on this CPU, so its blocks are shorter).
COST_SIZES: dict[str, tuple[str, dict[str, int]]] = {
    "HalfCheetah-v4": ("cost.json", dict(obs_dim=17, action_dim=6)),
    "Humanoid-v4": ("cost_humanoid.json", dict(obs_dim=376, action_dim=17, repeats=3, updates=5)),
}


def measure_cost(obs_dim: int = 17, action_dim: int = 6, horizon: int = 3, repeats: int = 7, updates: int = 100) -> dict:
    """
    Wall seconds per ``update()`` at the CPU preset's model size (batch 256, windows of ``horizon``): MLE, the causal
    trainer in its drop warm-up and after the mask is fixed. Blocks of ``updates`` updates, interleaved, ``repeats``
    times; the median per trainer.
    """
    rng = np.random.default_rng(0)
    batch = CPU["model_batch_size"]

    def sample(n: int) -> TransitionWindows:
        return random_windows(obs_dim, action_dim, horizon, n, rng)

    th.manual_seed(0)
    mle = make_trainer("mle", dynamics_kwargs=CPU["dynamics_kwargs"], batch_size=batch)
    warmup = make_trainer("causal", batch_size=batch, warmup_updates=10**9)
    fixed = make_trainer("causal", batch_size=batch, warmup_updates=1, discovery_kwargs=dict(score_windows=batch))
    for trainer in (mle, warmup, fixed):
        trainer.setup(obs_dim, action_dim)
        for _ in range(5):
            trainer.update(sample)
    times: dict[str, list[float]] = {"mle": [], "causal_warmup": [], "causal_fixed": []}
    for _ in range(repeats):
        for name, trainer in zip(times, (mle, warmup, fixed)):
            start = time.perf_counter()
            for _ in range(updates):
                trainer.update(sample)
            times[name].append((time.perf_counter() - start) / updates)
    medians = {name: statistics.median(values) for name, values in times.items()}
    return {
        "obs_dim": obs_dim,
        "action_dim": action_dim,
        "horizon": horizon,
        "batch_size": batch,
        "updates": updates,
        "torch_threads": th.get_num_threads(),
        "seconds_per_update": medians,
        "ratio_warmup_vs_mle": medians["causal_warmup"] / medians["mle"],
        "ratio_fixed_vs_mle": medians["causal_fixed"] / medians["mle"],
        "all_seconds": times,
    }


def fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def table_rows(found: list[dict[str, Any]], labels: Iterable[str]) -> list[str]:
    """Markdown rows per (env, N, trainer): mean F1 and mean errors relative to MLE and to the oracle (per seed)."""
    by_key = {(r["env"], r["size"], r["trainer"], r["seed"]): r for r in found}
    lines = []
    for env_id in TESTBED_ENVS:
        for size in sorted({r["size"] for r in found}):
            for label in labels:
                runs = [r for (e, n, t, _), r in by_key.items() if (e, n, t) == (env_id, size, label)]
                if not runs:
                    continue
                cells = [env_id, str(size), label, str(len(runs)), fmt(_mean(r["f1"] for r in runs if "f1" in r))]
                for test in ("shifted", "in_distribution"):
                    for k in HORIZONS:
                        key = f"{test}_k{k}"
                        ratios = {}
                        for reference in ("mle", "oracle"):
                            pairs = [
                                (r["error"][key], by_key[(env_id, size, reference, r["seed"])]["error"][key])
                                for r in runs
                                if (env_id, size, reference, r["seed"]) in by_key
                            ]
                            ratios[reference] = _mean(a / b for a, b in pairs) if pairs else None
                        cells.append(f"{fmt(ratios['mle'])} / {fmt(ratios['oracle'])}")
                lines.append("| " + " | ".join(cells) + " |")
    return lines


def report() -> None:
    lines = ["# Causal world model on the testbed (benchmarks/causal.py)", ""]
    selection = records("select")
    lines += ["## Selection of the default discovery rule", "", f"Rule, fixed before the runs: {SELECTION_RULE}", ""]
    if selection:
        winner, summary = select_default(selection)
        lines += ["| rule | runs | mean F1 | shifted k=1 / oracle |", "|---|---|---|---|"]
        lines += [
            f"| {rule} | {s['runs']} | {fmt(s['mean_f1'], 3)} | {fmt(s['shifted_k1_vs_oracle'], 3)} |"
            for rule, s in summary.items()
        ]
        lines += ["", f"Winner: **{winner}**", ""]
    header = "| env | N | trainer | seeds | F1 | " + " | ".join(
        f"{test} k={k} (/MLE / /oracle)" for test in ("shifted", "in-dist") for k in HORIZONS
    )
    for stage, labels in (("select", STAGES["select"]["trainers"]), ("testbed", STAGES["testbed"]["trainers"])):
        found = records(stage)
        if found:
            lines += [
                f"## Stage {stage}: errors relative to MLE and to the oracle (mean over seeds of the per-seed ratio)",
                "",
            ]
            lines += [header + " |", "|" + "---|" * (5 + 2 * len(HORIZONS))]
            lines += table_rows(found, labels) + [""]
    for sizes, (file_name, _) in COST_SIZES.items():
        cost = read_record(RESULTS / file_name)
        if not cost:
            continue
        per = cost["seconds_per_update"]
        lines += [
            f"## Cost per update (CPU preset's model size, {sizes}'s sizes: {cost['obs_dim']} state, "
            f"{cost['action_dim']} action; batch 256, windows of 3)",
            "",
            f"MLE {per['mle'] * 1e3:.2f} ms, causal warm-up {per['causal_warmup'] * 1e3:.2f} ms "
            f"({cost['ratio_warmup_vs_mle']:.2f}x), causal after the mask is fixed {per['causal_fixed'] * 1e3:.2f} ms "
            f"({cost['ratio_fixed_vs_mle']:.2f}x); median of {len(cost['all_seconds']['mle'])} blocks of "
            f"{cost.get('updates', 100)} updates, {cost['torch_threads']} torch thread(s).",
            "",
        ]
    write_atomically(RESULTS / "causal.md", "\n".join(lines))
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--stage", choices=(*STAGES, "cost", "report"), required=True)
    parser.add_argument(
        "--cost-sizes", choices=list(COST_SIZES), default="HalfCheetah-v4", help="whose sizes the cost stage measures at"
    )
    args = parser.parse_args()
    if args.stage == "cost":
        file_name, options = COST_SIZES[args.cost_sizes]
        write_record(RESULTS / file_name, measure_cost(**options))
        report()
    elif args.stage == "report":
        report()
    else:
        run_stage(args.stage)
        report()


if __name__ == "__main__":
    main()
