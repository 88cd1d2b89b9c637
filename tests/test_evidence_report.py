"""
Issue 39's report: rliable's statistics on records of one library set, the two decisions by their rules written
before the runs, and a cache of bootstrap estimates that cannot hold a number rliable would not give.
"""

import json
import zlib
from pathlib import Path

import numpy as np
import pytest

from benchmarks import evidence
from benchmarks.evidence_report import (
    CACHE,
    COMPARISONS,
    Evidence,
    aggregate_estimate,
    causal_answer,
    improvement,
    lead_answer,
    lead_verdict,
    trust_answer,
    write_report,
)
from benchmarks.interval_estimates import Estimate, IntervalCache, compute

ENVS = evidence.ENVS
RANDOM = {env_id: dict(env=env_id, mean_return=-100.0) for env_id in ENVS}


def record(agent: str, env_id: str, seed: int, level: float, library_set: str = "set-a", spread: float = 50.0) -> dict:
    rng = np.random.default_rng(zlib.crc32(f"{agent} {env_id} {seed}".encode()))  # not hash(): salted per process
    returns = list(rng.normal(level, spread, size=len(evidence.CHECKPOINTS)))
    stamp = dict(library_set=library_set, versions={"torch": "x"}, python="3.11", commit="abc", cpu="cpu")
    return dict(
        algorithm=agent,
        env=env_id,
        seed=seed,
        checkpoints=evidence.CHECKPOINTS,
        returns=returns,
        auc=float(np.mean(returns[4:])),
        machine=stamp,
    )


def evidence_of(levels: dict[str, float], seeds: int = 10, extra: list | None = None) -> Evidence:
    records = [
        record(agent, env_id, seed, level) for agent, level in levels.items() for env_id in ENVS for seed in range(seeds)
    ]
    return Evidence(records + (extra or []), RANDOM, "set-a")


def small_cache() -> IntervalCache:
    return IntervalCache(None, iqm_reps=200, improvement_reps=100)


LEVELS = {
    "SAC": 1000.0,
    "SACSVG-H3": 800.0,
    "InvariantSACSVG-H3": 1500.0,
    "InvariantSACSVG-H3-w0": 1500.0,
    "SACSVG-H3-no-trust": 800.0,
}


@pytest.mark.parametrize(
    ("changes", "answer"),
    [
        ({}, "comes from the second model"),
        ({"InvariantSACSVG-H3-w0": 800.0}, "comes from the invariance term"),
        ({"InvariantSACSVG-H3": 800.0, "InvariantSACSVG-H3-w0": 800.0}, "No lead at 10 seeds"),
    ],
)
def test_the_lead_rule_answers_from_the_records(changes, answer):
    data = evidence_of({**LEVELS, **changes})
    assert answer in lead_answer(data, small_cache(), ENVS)


def test_the_lead_rule_when_neither_source_is_clear():
    clear, unclear = Estimate(0.8, 0.6, 0.9), Estimate(0.6, 0.45, 0.75)
    assert "cannot say where" in lead_verdict(clear, unclear, unclear)
    assert "invariance term" in lead_verdict(clear, clear, unclear)
    assert "No lead" in lead_verdict(unclear, clear, clear)


def test_the_trust_rule_keeps_in_range_only_on_evidence_that_it_wins():
    assert "in_range stays" in trust_answer(evidence_of({**LEVELS, "SACSVG-H3": 900.0}), small_cache(), ENVS)
    assert "becomes None" in trust_answer(evidence_of(LEVELS), small_cache(), ENVS)  # a tie goes to the literal
    assert "becomes None" in trust_answer(evidence_of({**LEVELS, "SACSVG-H3": 700.0}), small_cache(), ENVS)


def test_nothing_is_decided_before_ten_seeds_per_cell():
    data = evidence_of({**LEVELS, "SACSVG-H3": 900.0}, seeds=9)
    assert "Not decided yet**: 9 of 10" in trust_answer(data, small_cache(), ENVS)
    assert "Not decided yet**: 9 of 10" in lead_answer(data, small_cache(), ENVS)


def test_records_of_another_library_set_are_left_out_and_said(tmp_path):
    far_off = [record("SACSVG-H3", env_id, seed, 1e6, library_set="set-b") for env_id in ENVS for seed in range(10)]
    data = evidence_of(LEVELS, extra=far_off)
    assert len(data.records) == 50 * 3 and data.excluded == {"set-b": 30}
    estimate, runs = improvement(data, small_cache(), "SACSVG-H3", "SAC", ENVS)
    assert runs == 10 and estimate.high < 0.5  # set-b's huge returns would put SACSVG-H3 above SAC
    text = write_report(data, output=tmp_path / "evidence.md", cache=small_cache(), figures=None)
    assert "Left out, from other library sets: 30 of set-b" in text


def test_normalised_scores_put_sac_at_one_and_the_random_policy_at_zero():
    data = evidence_of({**LEVELS, "SACSVG-H3": -100.0})
    sac = aggregate_estimate(data, small_cache(), "SAC", ENVS, "auc")
    random_like = aggregate_estimate(data, small_cache(), "SACSVG-H3", ENVS, "auc")
    assert sac.value == pytest.approx(1.0, abs=0.05) and sac.low < 1.0 < sac.high
    assert random_like.value == pytest.approx(0.0, abs=0.06)


def test_the_report_says_every_comparison_and_draws_its_figures(tmp_path):
    text = write_report(
        evidence_of(LEVELS, seeds=4), output=tmp_path / "evidence.md", cache=small_cache(), figures=tmp_path, figure_reps=50
    )
    for x, y in COMPARISONS:
        assert f"| {x} > {y} |" in text
    assert "Not decided yet**: 4 of 10" in text
    for name in ("evidence_curves_figure.png", "evidence_figure.png", "evidence_profile_figure.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    assert (tmp_path / "evidence.md").read_text() == text


def test_the_figures_draw_the_reported_estimates(tmp_path, monkeypatch):
    """What the figures plot, not only that they exist: each agent's curve is its IQM per checkpoint, each interval
    marker its IQM of the AUC, per env and over envs (the report's numbers)."""
    from matplotlib.figure import Figure

    from benchmarks.evidence_report import env_estimate

    drawn: dict[str, Figure] = {}
    monkeypatch.setattr(Figure, "savefig", lambda figure, path, **kwargs: drawn.__setitem__(Path(path).name, figure))
    data, cache = evidence_of(LEVELS, seeds=4), small_cache()
    write_report(data, output=tmp_path / "evidence.md", cache=cache, figures=tmp_path, figure_reps=50)
    assert set(drawn) == {"evidence_curves_figure.png", "evidence_figure.png", "evidence_profile_figure.png"}
    curves = drawn["evidence_curves_figure.png"].axes
    assert [axis.get_title() for axis in curves] == list(ENVS)
    for axis, env_id in zip(curves, ENVS):
        lines = {line.get_label(): line for line in axis.get_lines()}
        assert set(lines) == {f"{agent} (4)" for agent in LEVELS}
        for agent in LEVELS:
            runs = data.runs[(agent, env_id)]
            last = np.array([[runs[seed]["returns"][-1]] for seed in sorted(runs)])
            assert lines[f"{agent} (4)"].get_ydata()[-1] == pytest.approx(cache.iqm(last, reps=50).value)
    intervals = drawn["evidence_figure.png"].axes
    assert [axis.get_title() for axis in intervals] == [*ENVS, "all envs, normalised"]
    for axis, env_id in zip(intervals, ENVS):
        markers = [line for line in axis.get_lines() if line.get_marker() == "o"]
        assert len(markers) == len(LEVELS)
        for row, agent in enumerate(LEVELS):
            expected = env_estimate(data, cache, agent, env_id, "auc").value
            assert markers[row].get_xdata()[0] == pytest.approx(expected) and markers[row].get_ydata()[0] == row


def test_a_cached_estimate_is_what_rliable_gives_for_its_scores(tmp_path):
    """One entry of the committed cache (or, before it exists, of a fresh one), computed again on its own."""
    if CACHE.exists():
        entries = json.loads(CACHE.read_text())
    else:
        cache = IntervalCache(tmp_path / "cache.json", iqm_reps=300, improvement_reps=100)
        data = evidence_of(LEVELS, seeds=5)
        improvement(data, cache, "SACSVG-H3", "SAC", ENVS)
        aggregate_estimate(data, cache, "SAC", ENVS, "auc")
        cache.save()
        entries = json.loads((tmp_path / "cache.json").read_text())
    rng = np.random.default_rng(39)
    for key in rng.choice(sorted(entries), size=min(2, len(entries)), replace=False):
        entry = entries[key]
        again = compute(entry["statistic"], [np.array(a) for a in entry["arrays"]], entry["reps"], entry["seed"])
        assert [again.value, again.low, again.high] == entry["estimate"], key


def test_random_records_and_the_plan_go_seed_by_seed():
    first, again = evidence.random_record("Hopper-v4", episodes=3), evidence.random_record("Hopper-v4", episodes=3)
    assert first == again and len(first["episode_returns"]) == 3 and first["mean_return"] < 100
    jobs = evidence.planned_jobs(["SAC", "SACSVG-H3"], ["Hopper-v4", "Walker2d-v4"], [0, 1])
    assert [path.name for path, _ in jobs[:2]] == ["Hopper-v4.json", "Walker2d-v4.json"]
    assert [path.stem for path, _ in jobs[2:6]] == [
        "SAC__Hopper-v4__0",
        "SACSVG-H3__Hopper-v4__0",
        "SAC__Walker2d-v4__0",
        "SACSVG-H3__Walker2d-v4__0",
    ]


def test_the_bootstrap_leaves_the_logging_of_the_process_as_it_was():
    """rliable logs through absl, which adds a stderr handler to the root logger and keeps the stderr of its import."""
    import logging
    import sys

    from absl import logging as absl_logging

    before = list(logging.root.handlers)
    compute("iqm", [np.arange(12.0).reshape(6, 2)], 20)
    assert logging.root.handlers == before
    # absl's handler would close a captured stderr at a later logging shutdown (it broke a later test's capture)
    assert absl_logging.get_absl_handler().python_handler.stream is sys.__stderr__


@pytest.mark.parametrize(
    ("causal", "answer"),
    [
        (700.0, "Target missed** on HalfCheetah-v4, Hopper-v4"),  # below SACSVG-H3's 800 on both envs
        (900.0, "Target met; InvariantSACSVG keeps the invariant trainer"),  # above MLE, below Invariant's 1500
        (1800.0, "Target met; the causal model becomes InvariantSACSVG's default trainer"),
    ],
)
def test_the_causal_rule_answers_from_the_records(causal, answer):
    data = evidence_of({**LEVELS, "SACSVG-H3-causal": causal, "SACSVG-H3-factored": 900.0})
    assert answer in causal_answer(data, small_cache())


def test_the_causal_rule_reads_each_env_and_waits_for_ten_seeds():
    levels = {**LEVELS, "SACSVG-H3-causal": 900.0}
    one_env_below = [record("SACSVG-H3-causal", "Hopper-v4", seed, 500.0) for seed in range(10)]
    data = evidence_of(levels)
    data = Evidence(
        [r for r in data.records if (r["algorithm"], r["env"]) != ("SACSVG-H3-causal", "Hopper-v4")] + one_env_below,
        RANDOM,
        "set-a",
    )
    assert "Target missed** on Hopper-v4:" in causal_answer(data, small_cache())
    assert "Not decided yet**: 9 of 10" in causal_answer(evidence_of(levels, seeds=9), small_cache())


def test_the_report_has_issue_40s_section_and_counts_issue_39s_runs_apart(tmp_path):
    data = evidence_of({**LEVELS, "SACSVG-H3-causal": 900.0, "SACSVG-H3-factored": 900.0}, seeds=4)
    text = write_report(data, output=tmp_path / "evidence.md", cache=small_cache(), figures=None)
    assert "60 of 150 planned runs are recorded" in text  # issue 39's five agents on three envs, 4 seeds
    assert "16 of 40 planned runs are recorded" in text  # issue 40's two agents on two envs (Walker2d's not counted)
    assert "| SACSVG-H3-factored > SACSVG-H3 |" in text and "Rule (causal)" in text
