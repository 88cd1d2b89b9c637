"""The verdict rules of benchmarks/paper_report.py, on made-up errors whose answer is known."""

import json
from pathlib import Path

import numpy as np

from benchmarks import fig5_tables as fig5
from benchmarks import paper_report as report
from sb3_invariant_mbrl.summary import welch_difference

SIZES, HORIZONS = [5000, 10000, 80000], [1, 3]


def fig5_rows(ratio_at: dict[int, float], noise: float = 0.01, seeds: int = 5) -> list[dict]:
    rng = np.random.default_rng(0)
    rows = []
    for seed in range(seeds):
        for size in SIZES:
            for h in HORIZONS:
                mle = 1.0 + rng.random()
                for trainer, ratio in (("mle", 1.0), ("invariant", ratio_at[size] * (1 + noise * rng.standard_normal()))):
                    rows.append(dict(trainer=trainer, seed=seed, size=size, test="shifted", horizon=h, error=mle * ratio))
    return rows


def verdict(rows: list[dict]) -> str:
    return fig5.fig5_verdict(fig5.paired_ratios(rows, "invariant", "shifted"), HORIZONS)


def test_fig5_gain_at_small_data_that_closes_at_large_data_is_reproduced():
    assert verdict(fig5_rows({5000: 0.7, 10000: 0.8, 80000: 1.0})).startswith("reproduced")


def test_fig5_no_gain_or_no_convergence_or_a_noisy_gain_is_not_reproduced():
    assert "small-data gain: no" in verdict(fig5_rows({5000: 1.0, 10000: 0.98, 80000: 1.0}))
    assert "convergence at N=80000: no" in verdict(fig5_rows({5000: 0.7, 10000: 0.7, 80000: 0.7}))
    # a mean ratio of 0.85 whose seeds scatter so much that the interval reaches 1
    assert "small-data gain: no" in verdict(fig5_rows({5000: 0.85, 10000: 0.85, 80000: 1.0}, noise=0.4))


def test_fig5_with_a_size_or_seeds_missing_decides_nothing():
    rows = [row for row in fig5_rows({5000: 0.7, 10000: 0.8, 80000: 1.0}) if row["size"] != 80000]
    assert fig5.fig5_verdict(fig5.paired_ratios(rows, "invariant", "shifted"), HORIZONS).startswith("not decided")
    few_seeds = fig5_rows({5000: 0.7, 10000: 0.8, 80000: 1.0}, seeds=4)
    assert fig5.fig5_verdict(fig5.paired_ratios(few_seeds, "invariant", "shifted"), HORIZONS).startswith("not decided")


def test_fig4_verdict_needs_mask_below_and_mask_2_above_no_mask_at_every_horizon():
    def rows(mask: float, mask_2: float) -> list[dict]:
        rng = np.random.default_rng(1)
        return [
            dict(scheme=scheme, seed=seed, updates=100, horizon=h, error=base + 0.01 * rng.random())
            for seed in range(5)
            for h in (3, 5)
            for scheme, base in (("No_Mask", 1.0), ("Mask", mask), ("Mask_2", mask_2))
        ]

    assert "**reproduced**" in "\n".join(report.fig4_lines(rows(0.9, 1.1)))
    assert "**not reproduced**" in "\n".join(report.fig4_lines(rows(1.0, 1.1)))
    assert "**not reproduced**" in "\n".join(report.fig4_lines(rows(1.05, 1.2)))


def test_fig5_ratio_figure_pairs_each_fit_with_mles_on_the_same_seed_size_slice_and_horizon(tmp_path):
    rows = fig5_rows({5000: 0.7, 10000: 0.8, 80000: 1.0}, noise=0.0)
    rows.append(
        dict(trainer="invariant", seed=99, size=5000, test="shifted", horizon=1, error=5.0)
    )  # no MLE partner: left out
    ratios = fig5.ratio_rows(rows)
    assert len(ratios) == 5 * len(SIZES) * len(HORIZONS)
    for row in ratios:
        expected = {5000: 0.7, 10000: 0.8, 80000: 1.0}[row["size"]]
        assert abs(row["error"] - expected) < 1e-12 and row["horizon"].startswith("shifted, H=")
    path = fig5.plot_fig5_ratios(rows, "Toy-v0", tmp_path / "ratio.png")
    assert path.stat().st_size > 10_000
    assert fig5.plot_fig5_ratios([r for r in rows if r["trainer"] == "mle"], "Toy-v0", tmp_path / "none.png") is None


def test_knee_summary_reads_the_mask_and_parent_joints_of_each_stored_fit(tmp_path):
    import gymnasium as gym

    from sb3_invariant_mbrl.offline.parents import joint_observation_indices, run_key

    env = gym.make("Humanoid-v4")
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    joints = joint_observation_indices(env, ["left_knee", "left_shoulder1", "left_hip_x"])
    runs = {}
    for seed, (spurious, parent) in enumerate([(1.0, 4.0), (3.0, 2.0)]):
        matrix = np.zeros((obs_dim, obs_dim + action_dim))
        matrix[joints["left_knee"].qpos[0], joints["left_shoulder1"].qpos[0]] = spurious  # a Mask joint
        matrix[joints["left_hip_x"].qpos[0], joints["left_shoulder1"].qpos[0]] = 100.0  # another variable's row: ignored
        matrix[joints["left_knee"].qpos[0], joints["left_hip_x"].qpos[0]] = parent  # a Mask_2 joint
        runs[run_key("invariant", seed)] = matrix
    env.close()
    np.savez_compressed(tmp_path / "parents.npz", **runs)
    rows = report.knee_rows(tmp_path / "parents.npz")
    assert sorted((r["seed"], r["ratio"]) for r in rows) == [(0, 0.25), (1, 1.5)]
    table = report.parents_lines(rows)
    assert "| invariant | 2 | 0.875 ± 0.625 |" in table


def curve_records(finals: dict[tuple[str, str], list[float]]) -> list[dict]:
    """
    Compare-algorithms records whose return at 50k is given (negated at 25k, so that reading the wrong checkpoint flips the
    order).
    """
    return [
        dict(env=env_id, algorithm=algorithm, seed=seed, checkpoints=[25000, 50000], returns=[-final, final])
        for (env_id, algorithm), values in finals.items()
        for seed, final in enumerate(values)
    ]


def test_curves_target_needs_both_agents_above_sacs_mean_at_50k_on_every_env():
    above = {
        ("Hopper-v4", "SAC"): [100.0, 110.0, 120.0],
        ("Hopper-v4", "SACSVG-H3"): [150.0, 100.0, 140.0],
        ("Hopper-v4", "InvariantSACSVG-H3"): [111.0, 112.0, 113.0],
    }
    lines = report.curves_lines(curve_records(above))
    assert lines[-2] == "Target: **met**."
    row = next(line for line in lines if "| SACSVG-H3 |" in line)
    assert "| 130.0 ± 15.3 | 110.0 ± 5.8 | +20.0 (" in row and row.endswith("| yes |")
    below = {**above, ("Hopper-v4", "InvariantSACSVG-H3"): [109.0, 110.0, 110.0]}
    assert report.curves_lines(curve_records(below))[-2] == "Target: **missed (1 of 2 below SAC)**."


def test_curves_target_with_a_seed_or_the_50k_checkpoint_missing_decides_nothing():
    finals = {
        ("HalfCheetah-v4", "SAC"): [1.0, 2.0, 3.0],
        ("HalfCheetah-v4", "SACSVG-H3"): [5.0, 6.0, 7.0],
        ("HalfCheetah-v4", "InvariantSACSVG-H3"): [5.0, 6.0],
    }
    assert report.curves_lines(curve_records(finals))[-2] == "Target: **not decided**."
    assert report.curves_lines([])[-2] == "Target: **not decided**."
    one_miss = {**finals, ("Hopper-v4", "SAC"): [9.0, 9.0, 9.0], ("Hopper-v4", "SACSVG-H3"): [1.0, 2.0, 3.0]}
    assert (
        report.curves_lines(curve_records(one_miss))[-2] == "Target: **missed (1 of 2 below SAC; the rest not decided yet)**."
    )
    short = [
        dict(r, checkpoints=[10000, 25000])
        for r in curve_records({**finals, ("HalfCheetah-v4", "InvariantSACSVG-H3"): [5.0, 6.0, 7.0]})
    ]
    assert report.curves_lines(short)[-2] == "Target: **not decided**."


def test_welch_interval_matches_scipys_welch_test():
    from scipy import stats

    a, b = [150.0, 100.0, 140.0], [100.0, 110.0, 120.0, 90.0]
    diff, low, high = welch_difference(a, b)
    expected = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    np.testing.assert_allclose([diff, low, high], [25.0, expected.low, expected.high])


def test_learning_curve_figure_draws_an_env_where_an_algorithm_has_no_run_yet(tmp_path, monkeypatch):
    from sb3_invariant_mbrl.offline import report as offline_report

    records = curve_records(
        {("HalfCheetah-v4", "SAC"): [1.0, 2.0], ("HalfCheetah-v4", "SACSVG-H3"): [3.0, 4.0], ("Hopper-v4", "SACSVG-H3"): [5.0]}
    )
    drawn = {}
    monkeypatch.setattr(offline_report, "_save", lambda figure, path: drawn.setdefault("figure", figure) and Path(path))
    report.plot_curves(records, tmp_path / "curves_figure.png")
    cheetah, hopper = drawn["figure"].axes[:2]
    color = {axis.get_title(): {line.get_label(): line.get_color() for line in axis.get_lines()} for axis in (cheetah, hopper)}
    assert sorted(color["HalfCheetah-v4"]) == ["SAC", "SACSVG-H3"] and list(color["Hopper-v4"]) == ["SACSVG-H3"]
    assert color["Hopper-v4"]["SACSVG-H3"] == color["HalfCheetah-v4"]["SACSVG-H3"]  # one color per algorithm in every panel
    assert [text.get_text() for text in drawn["figure"].legends[0].get_texts()] == ["SAC", "SACSVG-H3"]


def test_report_rebuilds_the_curve_tables_from_the_records_and_never_shows_stale_ones(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "REPOSITORY", tmp_path)
    runs = tmp_path / "curves_runs"
    runs.mkdir()
    finals = {("Hopper-v4", "SAC"): [100.0, 110.0, 120.0], ("Hopper-v4", "SACSVG-H3"): [150.0, 100.0, 140.0]}
    for record in curve_records(finals):
        record.update(seconds_per_step=0.01, train_seconds=600.0)
        (runs / f"{record['algorithm']}__{record['env']}__{record['seed']}.json").write_text(json.dumps(record))
    (tmp_path / "curves.md").write_text("| SAC | 2 | stale |\n")
    text = report.write_report(tmp_path, tmp_path / "report.md").read_text()
    rebuilt = (tmp_path / "curves.md").read_text()
    assert "stale" not in rebuilt and "stale" not in text
    assert (
        "| SAC | 3 | -110.0 ± 5.8 | 110.0 ± 5.8 |" in rebuilt and "| SACSVG-H3 | 3 | -130.0 ± 15.3 | 130.0 ± 15.3 |" in rebuilt
    )
    assert rebuilt.strip() in text and (tmp_path / "curves_figure.png").exists()


def test_causal_curves_target_compares_with_sacsvg_at_50k_and_waits_for_three_seeds_on_both_envs():
    finals = {
        ("HalfCheetah-v4", "SACSVG-H3"): [10.0, 20.0, 30.0],
        ("HalfCheetah-v4", "SACSVG-H3-causal"): [20.0, 20.0, 26.0],
        ("Hopper-v4", "SACSVG-H3"): [5.0, 6.0, 7.0],
        ("Hopper-v4", "SACSVG-H3-causal"): [8.0, 9.0],
    }
    assert report.causal_curves_lines(curve_records({("Hopper-v4", "SAC"): [1.0]})) == []  # no causal run: no section
    lines = report.causal_curves_lines(curve_records(finals))
    assert lines[-2] == "Target: **not decided**."  # Hopper has 2 seeds
    row = next(line for line in lines if line.startswith("| HalfCheetah-v4 |"))
    assert "| 22.0 ± 2.0 | 20.0 ± 5.8 | +2.0 (" in row and row.endswith("| yes |")
    finals[("Hopper-v4", "SACSVG-H3-causal")] = [8.0, 9.0, 10.0]
    assert report.causal_curves_lines(curve_records(finals))[-2] == "Target: **met**."
    finals[("HalfCheetah-v4", "SACSVG-H3-causal")] = [19.0, 19.0, 19.0]  # below at 50k (above at 25k, negated)
    assert report.causal_curves_lines(curve_records(finals))[-2] == "Target: **missed**."
