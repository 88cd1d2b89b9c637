"""The causal model's MuJoCo evidence in the paper report (benchmarks/paper_causal.py), on made-up records."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from benchmarks import fig5_tables
from benchmarks import paper_causal as causal
from sb3_invariant_mbrl.offline.learned_masks import REFERENCE_SUFFIX
from sb3_invariant_mbrl.offline.mask import HUMANOID_SCHEMES, joint_observation_indices
from sb3_invariant_mbrl.offline.parents import run_key, save_runs
from sb3_invariant_mbrl.offline.records import write_csv

SIZES, HORIZONS, SEEDS = [5000, 10000, 20000, 80000], [1, 3], [0, 1, 2]
FIELDS = ["trainer", "seed", "size", "test", "horizon", "error", "raw_error"]
ENVS = ("A-v0", causal.SMALL_ENV)  # the small-data target is the second env's


def mle_error(seed: int, size: int, test: str, horizon: int) -> float:
    return 1.0 + 0.1 * seed + size / 1e5 + horizon + (test == "shifted")


def write_env(
    results: Path,
    env_id: str,
    ratio_at: dict[int, float],
    seeds=SEEDS,
    refit_error_scale: float = 1.0,
    mle_seeds=SEEDS,
    in_distribution: dict[int, float] | None = None,
    before: float = 1.2,
    candidate: float | None = None,
) -> None:
    """
    A committed fig5 CSV (MLE), and the causal CSV: MLE refit (``refit_error_scale`` x the committed errors: another
    buffer unless 1), the causal trainer at ``ratio_at[size]`` x the refit MLE on the shifted slice
    (``in_distribution[size]``, or the same, on the other), the drop rule at ``before`` x, the dense control at 1.5x
    and, if given, the fourth round's candidate at ``candidate`` x.
    """
    committed, ours = [], []
    for seed in SEEDS:
        for size in SIZES:
            for test in ("in_distribution", "shifted"):
                ratio = (in_distribution or ratio_at)[size] if test == "in_distribution" else ratio_at[size]
                for h in HORIZONS:
                    base = dict(seed=seed, size=size, test=test, horizon=h, raw_error=0.0)
                    committed += [dict(trainer="mle", error=mle_error(seed, size, test, h), **base)]
                    refit = refit_error_scale * mle_error(seed, size, test, h)
                    ours += [dict(trainer="mle", error=refit, **base)] if seed in mle_seeds else []
                    if seed in seeds:
                        ours += [dict(trainer="causal", error=ratio * refit, **base)]
                        ours += [dict(trainer="causal_drop", error=before * refit, **base)]
                        ours += [dict(trainer="causal_dense", error=1.5 * refit, **base)]
                        ours += [dict(trainer="causal_decay", error=candidate * refit, **base)] if candidate else []
    write_csv(committed, results / f"fig5_{env_id}.csv", FIELDS)
    write_csv(ours, causal.causal_fig5_path(results, env_id), FIELDS)


def verdict(results: Path, envs=ENVS) -> str:
    lines = causal.causal_fig5_lines(results, list(envs), results, required=ENVS)
    return [line for line in lines if line.startswith("Targets")][0]


@pytest.fixture
def results(tmp_path, monkeypatch):
    monkeypatch.setattr(fig5_tables, "plot_error_curves", lambda rows, path, **kwargs: Path(path))
    return tmp_path


SMALL_GAIN = {5000: 0.2, 10000: 0.25, 20000: 0.9, 80000: 1.0}  # meets both targets on the small-data env
NO_LOSS = {5000: 0.95, 10000: 0.97, 20000: 0.99, 80000: 1.0}


def test_met_when_never_above_mle_and_the_small_data_env_is_below_0_3_up_to_10k(results):
    write_env(results, "A-v0", NO_LOSS)
    write_env(results, causal.SMALL_ENV, SMALL_GAIN)  # 0.9 at 20k: beyond the small-data range
    line = verdict(results)
    assert "everywhere: met (worst 1.000" in line and "N <= 10k: met (worst 0.250" in line
    assert "below the drop rule's ratio in 32 of 32 cells" in line  # 2 envs x 2 slices x 4 sizes x 2 horizons


def test_a_loss_on_either_slice_misses_the_first_target_and_names_its_cell(results):
    write_env(results, "A-v0", NO_LOSS, in_distribution={**NO_LOSS, 80000: 1.02})  # in distribution only
    write_env(results, causal.SMALL_ENV, SMALL_GAIN)
    line = verdict(results)
    assert "everywhere: missed (worst 1.020, A-v0 in_distribution N=80000" in line and "N <= 10k: met" in line
    write_env(results, "A-v0", NO_LOSS, before=0.9)  # the drop rule better everywhere on A
    assert "everywhere: met" in verdict(results) and "in 16 of 32 cells" in verdict(results)


def test_the_small_data_target_reads_only_its_env_and_its_shifted_slice(results):
    write_env(results, "A-v0", {**NO_LOSS, 5000: 0.1, 10000: 0.1})  # A's gain does not count
    write_env(results, causal.SMALL_ENV, {**SMALL_GAIN, 5000: 0.35})
    line = verdict(results)
    assert f"at most 0.3x on {causal.SMALL_ENV}'s shifted slice at N <= 10k: missed (worst 0.350" in line
    # in distribution the small-data env may be well above 0.3 (the target is the shifted slice's)
    write_env(results, causal.SMALL_ENV, SMALL_GAIN, in_distribution={**SMALL_GAIN, 5000: 0.8})
    assert "N <= 10k: met" in verdict(results)


def test_not_decided_until_both_envs_cover_the_committed_grid(results):
    write_env(results, causal.SMALL_ENV, SMALL_GAIN)
    assert "not decided: no causal rows for A-v0 yet" in verdict(results)
    write_env(results, "A-v0", NO_LOSS, seeds=[0, 1])
    assert "not decided: A-v0 lacks seeds" in verdict(results)
    write_env(results, "A-v0", NO_LOSS, mle_seeds=[0, 2])  # a causal fit without its MLE
    assert "not decided: A-v0 lacks seeds" in verdict(results)
    (results / "fig5_A-v0.csv").unlink()
    assert "not decided: A-v0 has no committed Figure 5 grid" in verdict(results)


def test_another_buffer_is_said_and_the_ratios_use_the_mle_refit_on_it(results):
    write_env(results, "A-v0", NO_LOSS, refit_error_scale=1.5)
    write_env(results, causal.SMALL_ENV, SMALL_GAIN)
    lines = causal.causal_fig5_lines(results, list(ENVS), results, required=ENVS)
    assert any("A-v0" in line and "by at most 5.0e-01" in line and "**another buffer**" in line for line in lines)
    assert any(causal.SMALL_ENV in line and "the same buffer." in line for line in lines)
    # divided by the committed MLE, A's causal rows would be 1.4x to 1.5x MLE: a miss
    assert "everywhere: met" in verdict(results)
    assert "| causal | 1 | 0.950 ± 0.000 (3)" in "\n".join(lines)


def test_tables_hold_the_new_rule_the_old_rule_and_the_dense_control(results):
    write_env(results, "A-v0", NO_LOSS)
    text = "\n".join(causal.causal_fig5_lines(results, ["A-v0"], results, required=ENVS))
    for trainer, ratio in (("causal", "0.950"), ("causal_drop", "1.200"), ("causal_dense", "1.500")):
        assert f"| {trainer} | 1 | {ratio} ± 0.000 (3)" in text


def test_knee_mask_rows_count_the_kept_edges_of_each_joint_group(tmp_path):
    env = gym.make("Humanoid-v4")
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    joints = joint_observation_indices(env, ["left_knee", "left_shoulder1", "left_hip_y", "right_knee"])
    knee_row = joints["left_knee"].qpos[0]
    mask = np.zeros((obs_dim, obs_dim + action_dim), dtype=bool)
    mask[knee_row, list(joints["left_knee"].all)] = True  # its own position and velocity: 2 Mask_2 edges
    mask[knee_row, joints["left_hip_y"].qvel[0]] = True  # 1 more Mask_2 edge
    mask[knee_row, joints["left_shoulder1"].qpos[0]] = True  # 1 Mask edge
    mask[knee_row, list(joints["right_knee"].all)] = True  # 2 edges from another joint
    mask[knee_row, obs_dim + 3] = True  # 1 action edge
    mask[knee_row + 1, :] = True  # another variable's row: not counted
    env.close()
    masks = tmp_path / "parents_humanoid_masks.npz"
    save_runs(masks, {run_key("causal", 4): mask, "causal" + REFERENCE_SUFFIX: mask})
    (row,) = causal.knee_mask_rows(masks)
    assert (row["trainer"], row["seed"], row["mask_edges"], row["mask_2_edges"]) == ("causal", 4, 1, 3)
    assert (row["other_joint_edges"], row["action_edges"]) == (2, 1)
    assert set(row["parent_joints"].split(";")) == {"left_knee", "left_hip_y", "left_shoulder1", "right_knee"}
    text = "\n".join(causal.knee_mask_lines([row]))
    assert "| causal | 4 | 1 | 3 | 2 | 1 |" in text and all(joint in text for joint in HUMANOID_SCHEMES["Mask"])


def test_the_candidate_rule_is_judged_by_the_same_targets_once_it_has_rows(results):
    write_env(results, "A-v0", NO_LOSS)
    write_env(results, causal.SMALL_ENV, SMALL_GAIN)
    assert not any("causal_decay" in line for line in causal.causal_fig5_lines(results, list(ENVS), results, ENVS))
    write_env(results, "A-v0", NO_LOSS, candidate=1.1)
    write_env(results, causal.SMALL_ENV, SMALL_GAIN, candidate=0.2)
    lines = causal.causal_fig5_lines(results, list(ENVS), results, ENVS)
    (line,) = [line for line in lines if line.startswith("The same targets for `causal_decay`")]
    assert "everywhere: missed (worst 1.100, A-v0" in line and "N <= 10k: met (worst 0.200" in line
    assert "everywhere: met" in verdict(results)  # the default's verdict is its own rows'
