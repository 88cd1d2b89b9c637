"""Issue 40's run-average cost: the schedule it walks is the trainer's own, and the average is what it says."""

import numpy as np
import pytest
import torch as th

from benchmarks import causal_run_cost as run_cost
from benchmarks.causal import random_windows
from sb3_invariant_mbrl.trainers import make_trainer

OPTIONS = dict(
    discovery="drop_test",
    warmup_updates=50,
    discovery_kwargs=dict(retest_updates=20, min_score_windows=8),
    batch_size=16,
    dynamics_kwargs=dict(hidden=(8,)),
)


def sampler(seed: int):
    rng = np.random.default_rng(seed)
    return lambda n: random_windows(3, 1, 2, n, rng)


def test_the_walked_schedule_is_the_one_update_runs():
    th.manual_seed(0)
    walked = make_trainer("causal", **OPTIONS)
    walked.setup(3, 1)
    schedule = run_cost.run_schedule(walked, sampler(0), steps=800, learning_starts=100)
    trained = make_trainer("causal", **OPTIONS)
    trained.setup(3, 1)
    warmup_updates, tests, sample = 0, [], sampler(1)
    for update in range(700):
        trained.set_data_size(101 + update)
        tested_before = int(trained.discovery.tested_at_size)
        metrics = trained.update(sample)
        warmup_updates += metrics["mask_fixed"] == 0.0
        if int(trained.discovery.tested_at_size) != tested_before:  # a test at this update's data size
            tests.append(int(trained.discovery.tested_at_size))
    # the first test after the 50-update warm-up (data 151), then each retest's start and its test 20 updates on
    assert schedule["tests"] == [151, 322, 664] and len(schedule["test_seconds"]) == 3
    assert tests == schedule["tests"]
    assert schedule["warmup_updates"] == warmup_updates == 50 + 20 + 20
    assert schedule["updates"] == 700 and int(walked.discovery.updates_done) == 700


def test_the_run_average_weighs_each_phase_by_its_updates():
    per_update = {"mle": 0.010, "rule_warmup": 0.020, "rule_fixed": 0.012}
    schedule = dict(updates=1000, warmup_updates=100, tests=[1, 2], test_seconds=[0.5, 0.7])
    # (100 x 0.020 + 900 x 0.012 + 1.2) / (1000 x 0.010) = (2.0 + 10.8 + 1.2) / 10
    assert run_cost.run_average(per_update, schedule, "rule") == pytest.approx(1.4)


def test_the_table_says_met_or_missed_against_the_target():
    schedules = {rule: dict(updates=10, warmup_updates=2, tests=[5], test_seconds=[0.1]) for rule in run_cost.RULES}
    per = {"mle": 0.01, **{f"{rule}_{phase}": 0.01 for rule in run_cost.RULES for phase in ("warmup", "fixed")}}
    record = dict(
        obs_dim=17,
        action_dim=6,
        horizon=3,
        batch_size=256,
        steps=50_000,
        learning_starts=1000,
        torch_threads=1,
        seconds_per_update=per,
        schedules=schedules,
        run_average={"drop": 1.29, "drop_test": 1.31},
        load_average_1min=0.1,
    )
    text = run_cost.table(record)
    assert "| drop | 10.00 ms | 10.00 ms | 2 of 10 | 5 | 0.10 s | 1.290x (met) |" in text
    assert "1.310x (missed)" in text
