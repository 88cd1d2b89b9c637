"""
Issue 40's cost target: what the causal trainer costs per model update **averaged over a learning run**, its mask
tests and retests included, against an MLE update. The run is the evidence protocol's (50k env steps, learning from
1000, one model update per env step, so the data grow by one transition per update) at the CPU preset's model size
(HalfCheetah-v4's sizes: 17 state variables, 6 action dimensions; batch 256, windows of 3).

Per rule (``drop``, ``drop_test``, the default, with its retests, and ``drop_test_decay``, the calibration's fourth-round
choice):

- the wall seconds of one update in the warm-up and after the mask is fixed (blocks of updates, interleaved with
  MLE's, the median of each);
- the run's schedule, walked with the trainer's own :meth:`~sb3_invariant_mbrl.trainers.causal.CausalModelTrainer.
  advance_schedule` at each update's data size: how many updates are warm-up updates, and when the mask is tested;
  each test is timed as it happens (drop_test scores more held-out transitions as the data grow);
- the run average, ``(warm-up updates x warm-up time + fixed updates x fixed time + the tests' time) / (updates x
  MLE's time)``.

    OMP_NUM_THREADS=1 python -m benchmarks.causal_run_cost            # measure (about a minute), then the table
    python -m benchmarks.causal_run_cost --report                     # only the table

The record is ``benchmarks/results/causal/run_cost.json``, the table ``benchmarks/results/causal/run_cost.md``. Time
it on an idle machine: the record keeps the 1-minute load average beside the numbers.
"""

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

if not __package__:  # run by its path: the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np
import torch as th

from benchmarks.causal import random_windows, write_record
from benchmarks.machine import machine_stamp
from benchmarks.records import read_record
from sb3_invariant_mbrl.algorithms.presets import CPU
from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.files import write_atomically
from sb3_invariant_mbrl.trainers import make_trainer
from sb3_invariant_mbrl.trainers.causal import CausalModelTrainer

RESULTS = Path(__file__).resolve().parent / "results" / "causal"
RECORD = RESULTS / "run_cost.json"
OUTPUT = RESULTS / "run_cost.md"
#: The evidence protocol's run: env steps, the first step that trains, one model update per env step.
STEPS, LEARNING_STARTS = 50_000, 1000
#: HalfCheetah-v4's sizes and the windows of the CPU preset's horizon 3.
OBS_DIM, ACTION_DIM, HORIZON = 17, 6, 3
#: The rules measured: label -> the causal trainer's options.
RULES: dict[str, dict[str, Any]] = {
    "drop": dict(discovery="drop"),
    "drop_test": dict(discovery="drop_test"),
    # the calibration's fourth-round choice, measured before it may become the default
    "drop_test_decay": dict(discovery="drop_test", discovery_kwargs=dict(floor_decay=0.5)),
}
#: Issue 40's bar on the run average of a rule with retests.
TARGET = 1.3


def run_schedule(
    trainer: CausalModelTrainer, sample: Any, steps: int = STEPS, learning_starts: int = LEARNING_STARTS
) -> dict[str, Any]:
    """
    Walk a learning run's schedule without fitting: at each model update the data size SACSVG gives the trainer
    (``learning_starts + 1 + update``), :meth:`CausalModelTrainer.advance_schedule`, whose mask tests run for real and
    are timed. The trainer's update count advances as :meth:`~CausalModelTrainer.update` advances it.

    :return: ``updates``, ``warmup_updates`` (those that fit through random drops), ``tests`` (the data size of each
        mask test) and ``test_seconds`` (each test's wall time).
    """
    updates = steps - learning_starts
    warmup_updates, tests, test_seconds = 0, [], []
    for update in range(updates):
        data_size = learning_starts + 1 + update
        trainer.set_data_size(data_size)
        start = time.perf_counter()
        if trainer.advance_schedule(sample):
            test_seconds.append(time.perf_counter() - start)
            tests.append(data_size)
        warmup_updates += not trainer.mask_fixed
        trainer.discovery.updates_done.add_(1)
    return dict(updates=updates, warmup_updates=warmup_updates, tests=tests, test_seconds=test_seconds)


def update_seconds(trainers: dict[str, Any], sample: Any, repeats: int, updates: int) -> dict[str, float]:
    """The median wall seconds of one ``update()`` per trainer: blocks of ``updates``, interleaved, ``repeats`` times."""
    for trainer in trainers.values():
        for _ in range(5):
            trainer.update(sample)
    times: dict[str, list[float]] = {name: [] for name in trainers}
    for _ in range(repeats):
        for name, trainer in trainers.items():
            start = time.perf_counter()
            for _ in range(updates):
                trainer.update(sample)
            times[name].append((time.perf_counter() - start) / updates)
    return {name: statistics.median(values) for name, values in times.items()}


def run_average(per_update: dict[str, float], schedule: dict[str, Any], rule: str) -> float:
    """The rule's run-average cost per update over MLE's (see the module docstring)."""
    fixed_updates = schedule["updates"] - schedule["warmup_updates"]
    total = (
        schedule["warmup_updates"] * per_update[f"{rule}_warmup"]
        + fixed_updates * per_update[f"{rule}_fixed"]
        + sum(schedule["test_seconds"])
    )
    return total / (schedule["updates"] * per_update["mle"])


def measure(repeats: int = 7, updates: int = 100, steps: int = STEPS, learning_starts: int = LEARNING_STARTS) -> dict:
    """Every rule's per-update times, its run's schedule and run average (see the module docstring)."""
    rng = np.random.default_rng(0)
    batch = CPU["model_batch_size"]

    def sample(n: int) -> TransitionWindows:
        return random_windows(OBS_DIM, ACTION_DIM, HORIZON, n, rng)

    th.manual_seed(0)
    trainers: dict[str, Any] = {"mle": make_trainer("mle", dynamics_kwargs=CPU["dynamics_kwargs"], batch_size=batch)}
    schedules = {}
    for rule, options in RULES.items():
        # one trainer that never leaves its warm-up, one whose mask is fixed after one update, one that walks the run
        trainers[f"{rule}_warmup"] = make_trainer("causal", batch_size=batch, **options, warmup_updates=10**9)
        trainers[f"{rule}_fixed"] = make_trainer("causal", batch_size=batch, **options, warmup_updates=1)
        walker = make_trainer("causal", batch_size=batch, **options)
        walker.setup(OBS_DIM, ACTION_DIM)
        schedules[rule] = run_schedule(walker, sample, steps, learning_starts)
    for name, trainer in trainers.items():
        trainer.setup(OBS_DIM, ACTION_DIM)
        if name.endswith("_fixed"):
            trainer.set_data_size(steps)  # the fixed mask of a full buffer (drop_test scores as many as it allows)
    per_update = update_seconds(trainers, sample, repeats, updates)
    return dict(
        obs_dim=OBS_DIM,
        action_dim=ACTION_DIM,
        horizon=HORIZON,
        batch_size=batch,
        steps=steps,
        learning_starts=learning_starts,
        torch_threads=th.get_num_threads(),
        seconds_per_update=per_update,
        schedules=schedules,
        run_average={rule: run_average(per_update, schedules[rule], rule) for rule in RULES},
        load_average_1min=os.getloadavg()[0],
        machine=machine_stamp(),
    )


def table(record: dict[str, Any]) -> str:
    """The run-average table, from the record."""
    per = record["seconds_per_update"]
    lines = [
        "# The causal trainer's cost per model update over a learning run (issue 40)",
        "",
        "Printed by `python -m benchmarks.causal_run_cost --report` from `run_cost.json`, measured by "
        "`OMP_NUM_THREADS=1 python -m benchmarks.causal_run_cost`: a run of "
        f"{record['steps']} env steps learning from {record['learning_starts']}, one model update per step, the CPU "
        f"preset's model at {record['obs_dim']} state variables and {record['action_dim']} action dimensions (batch "
        f"{record['batch_size']}, windows of {record['horizon']}), {record['torch_threads']} torch thread(s), a 1-minute "
        f"load average of {record['load_average_1min']:.2f} when it ended. MLE's update: {per['mle'] * 1e3:.2f} ms.",
        "",
        "| rule | warm-up update | fixed-mask update | warm-up updates in the run | mask tests (data size) "
        f"| tests' time | run average over MLE (target {TARGET}x) |",
        "|---|---|---|---|---|---|---|",
    ]
    for rule in record["run_average"]:  # the rules the record measured
        schedule, average = record["schedules"][rule], record["run_average"][rule]
        verdict = "met" if average <= TARGET else "missed"
        lines.append(
            f"| {rule} | {per[f'{rule}_warmup'] * 1e3:.2f} ms | {per[f'{rule}_fixed'] * 1e3:.2f} ms | "
            f"{schedule['warmup_updates']} of {schedule['updates']} | {', '.join(str(n) for n in schedule['tests'])} | "
            f"{sum(schedule['test_seconds']):.2f} s | {average:.3f}x ({verdict}) |"
        )
    return "\n".join(lines)


def report() -> str:
    record = read_record(RECORD)
    if not record:
        sys.exit(f"error: {RECORD.name} is not there yet: run python -m benchmarks.causal_run_cost first.")
    text = table(record)
    write_atomically(OUTPUT, text + "\n")
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--report", action="store_true", help="only rebuild the table from the record")
    args = parser.parse_args(argv)
    if not args.report:
        write_record(RECORD, measure())
    print(report())


if __name__ == "__main__":
    main()
