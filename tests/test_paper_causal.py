"""Issue 23's MuJoCo evidence in the paper report (benchmarks/paper_causal.py), on made-up records whose answer is known."""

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

SIZES, HORIZONS, SEEDS = [5000, 20000, 80000], [1, 3], [0, 1, 2]
FIELDS = ["trainer", "seed", "size", "test", "horizon", "error", "raw_error"]


def mle_error(seed: int, size: int, test: str, horizon: int) -> float:
    return 1.0 + 0.1 * seed + size / 1e5 + horizon + (test == "shifted")


def write_env(
    results: Path, env_id: str, ratio_at: dict[int, float], seeds=SEEDS, refit_error_scale: float = 1.0, mle_seeds=SEEDS
) -> None:
    """
    A committed fig5 CSV (MLE), and the causal CSV: MLE refit (``refit_error_scale`` x the committed errors: another
    buffer unless 1), ``invariant_living`` at 2x and the causal trainer at ``ratio_at[size]`` x the refit MLE.
    """
    committed, ours = [], []
    for seed in SEEDS:
        for size in SIZES:
            for test in ("in_distribution", "shifted"):
                for h in HORIZONS:
                    base = dict(seed=seed, size=size, test=test, horizon=h, raw_error=0.0)
                    committed += [dict(trainer="mle", error=mle_error(seed, size, test, h), **base)]
                    refit = refit_error_scale * mle_error(seed, size, test, h)
                    ours += [dict(trainer="mle", error=refit, **base)] if seed in mle_seeds else []
                    ours += [dict(trainer="invariant_living", error=2 * refit, **base)]
                    if seed in seeds:
                        ours += [dict(trainer="causal", error=ratio_at[size] * refit, **base)]
                        ours += [dict(trainer="causal_dense", error=1.5 * refit, **base)]
    write_csv(committed, results / f"fig5_{env_id}.csv", FIELDS)
    write_csv(ours, causal.causal_fig5_path(results, env_id), FIELDS)


def verdict(results: Path, envs=("A-v0", "B-v0")) -> str:
    return [line for line in causal.causal_fig5_lines(results, list(envs), results) if line.startswith("Target")][0]


@pytest.fixture
def results(tmp_path, monkeypatch):
    monkeypatch.setattr(fig5_tables, "plot_error_curves", lambda rows, path, **kwargs: Path(path))
    return tmp_path


def test_met_when_never_above_mle_and_below_0_9_at_small_data_on_one_env(results):
    write_env(results, "A-v0", {5000: 0.8, 20000: 0.85, 80000: 1.0})
    write_env(results, "B-v0", {5000: 0.95, 20000: 0.97, 80000: 0.99})
    assert "**met" in verdict(results)


def test_missed_when_above_mle_anywhere_or_no_env_has_the_small_data_gain(results):
    write_env(results, "A-v0", {5000: 0.8, 20000: 0.85, 80000: 1.02})  # a large-data penalty
    write_env(results, "B-v0", {5000: 0.95, 20000: 0.97, 80000: 0.99})
    line = verdict(results)
    assert "**missed" in line and "everywhere: no (worst 1.020)" in line and "on one env: yes" in line
    write_env(results, "A-v0", {5000: 0.91, 20000: 0.85, 80000: 1.0})  # 0.91 at 5k: no env has the gain
    line = verdict(results)
    assert "**missed" in line and "everywhere: yes" in line and "on one env: no" in line


def test_not_decided_until_mle_and_causal_cover_the_committed_grid(results):
    write_env(results, "A-v0", {5000: 0.8, 20000: 0.8, 80000: 0.8}, seeds=[0, 1])
    write_env(results, "B-v0", {5000: 0.8, 20000: 0.8, 80000: 0.8})
    assert "not decided: A-v0 lacks seeds" in verdict(results)
    write_env(results, "A-v0", {5000: 0.8, 20000: 0.8, 80000: 0.8}, mle_seeds=[0, 2])  # a causal fit without its MLE
    assert "not decided: A-v0 lacks seeds" in verdict(results)
    (results / "fig5_A-v0.csv").unlink()
    assert "not decided: A-v0 has no committed Figure 5 grid" in verdict(results)


def test_another_buffer_is_said_and_the_ratios_use_the_mle_refit_on_it(results):
    write_env(results, "A-v0", {5000: 0.8, 20000: 0.85, 80000: 1.0}, refit_error_scale=1.5)
    write_env(results, "B-v0", {5000: 0.95, 20000: 0.97, 80000: 0.99})
    lines = causal.causal_fig5_lines(results, ["A-v0", "B-v0"], results)
    assert any("A-v0" in line and "by at most 5.0e-01" in line and "**another buffer**" in line for line in lines)
    assert any("B-v0" in line and "the same buffer." in line for line in lines)
    # divided by the committed MLE, A's causal rows would be 1.2x to 1.5x MLE: a miss
    assert "**met" in verdict(results)
    assert "| causal | 1 | 0.800 ± 0.000 (3)" in "\n".join(lines)


def test_tables_hold_the_committed_and_the_causal_trainers(results):
    write_env(results, "A-v0", {5000: 0.8, 20000: 0.85, 80000: 1.0})
    text = "\n".join(causal.causal_fig5_lines(results, ["A-v0"], results))
    for trainer, ratio in (("invariant_living", "2.000"), ("causal", "0.800"), ("causal_dense", "1.500")):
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
