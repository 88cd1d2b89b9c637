"""Window sampling never crosses an episode end or the ring buffer's write position, for any n_envs."""

import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_invariant_mbrl.buffers import (
    chronological_size,
    gather_windows,
    sample_window_starts,
    sample_windows,
    window_start_is_valid,
)

OBS_SPACE = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
ACTION_SPACE = spaces.Box(-1, 1, shape=(1,), dtype=np.float32)


def filled_buffer(
    buffer_size: int, n_envs: int, n_steps: int, episode_len: dict[int, int], truncate: set[int] = frozenset()
) -> ReplayBuffer:
    """
    A buffer whose observation encodes (global step, env): obs = [step, env]. Env ``e`` ends an episode
    every ``episode_len[e]`` steps; steps in ``truncate`` end by time limit instead of termination.
    """
    buffer = ReplayBuffer(buffer_size, OBS_SPACE, ACTION_SPACE, device="cpu", n_envs=n_envs)
    for step in range(n_steps):
        obs = np.array([[step, env] for env in range(n_envs)], dtype=np.float32)
        next_obs = obs + np.array([1.0, 0.0], dtype=np.float32)
        dones = np.array([(step + 1) % episode_len[env] == 0 for env in range(n_envs)])
        infos = [{"TimeLimit.truncated": bool(done and step in truncate)} for done in dones]
        buffer.add(obs, next_obs, np.zeros((n_envs, 1)), np.full(n_envs, float(step)), dones, infos)
    return buffer


def brute_force_valid(buffer: ReplayBuffer, start: int, env: int, length: int) -> bool:
    """Validity by walking the window row by row in chronological order."""
    rows = chronological_size(buffer)
    if start + length > rows:
        return False
    oldest = buffer.pos if buffer.full else 0
    for k in range(length - 1):
        if buffer.dones[(oldest + start + k) % buffer.buffer_size, env]:
            return False
    return True


@pytest.mark.parametrize("n_steps", [7, 10, 23])  # partly filled, exactly full, wrapped around
@pytest.mark.parametrize("n_envs", [1, 2])
def test_validity_agrees_with_a_row_by_row_walk(n_steps, n_envs):
    buffer = filled_buffer(10 * n_envs, n_envs, n_steps, episode_len={0: 4, 1: 3})
    for length in (1, 2, 3, 5):
        starts = np.repeat(np.arange(-1, 12), n_envs)
        envs = np.tile(np.arange(n_envs), 13)
        got = window_start_is_valid(buffer, starts, envs, length)
        expected = [start >= 0 and brute_force_valid(buffer, start, env, length) for start, env in zip(starts, envs)]
        assert got.tolist() == expected


def test_sampled_windows_are_consecutive_steps_of_one_episode_of_one_env():
    buffer = filled_buffer(40, 2, 57, episode_len={0: 5, 1: 7}, truncate={34})  # wrapped: pos = 57 % 20
    windows = sample_windows(buffer, batch_size=500, length=3)
    steps, envs = windows.observations[..., 0].numpy(), windows.observations[..., 1].numpy()
    assert (np.diff(steps, axis=0) == 1).all(), "states of a window are consecutive time steps"
    assert (envs == envs[0]).all(), "a window stays in one env column"
    ep_len = np.where(envs[0] == 0, 5, 7)
    # every transition but the last stays inside its episode: none of the first T-1 steps ends one
    assert (((steps[:-2] + 1) % ep_len) != 0).all()
    oldest_step = 57 - 20
    assert steps.min() >= oldest_step, "no window reaches across the write position into overwritten data"
    np.testing.assert_array_equal(windows.rewards.numpy(), steps[:-1])


def test_terminated_excludes_time_limit_truncation():
    buffer = filled_buffer(20, 1, 20, episode_len={0: 4}, truncate={7})  # episodes end at steps 3, 7, 11, ...
    windows = gather_windows(buffer, np.array([2, 6, 10]), np.zeros(3, dtype=int), length=2)
    # window at 2..3 ends by termination (step 3); 6..7 by truncation (step 7); 10..11 by termination
    np.testing.assert_array_equal(windows.terminated[-1].numpy(), [1.0, 0.0, 1.0])
    assert windows.terminated[0].sum() == 0
    # the last state is the real terminal observation kept in next_observations
    np.testing.assert_array_equal(windows.observations[-1, :, 0].numpy(), [4, 8, 12])


def test_too_small_buffer_and_too_short_episodes_give_clear_errors():
    with pytest.raises(ValueError, match="holds only 3 time steps"):
        sample_windows(filled_buffer(10, 1, 3, episode_len={0: 100}), batch_size=4, length=5)
    with pytest.raises(ValueError, match="episodes in this buffer are too short"):
        sample_windows(filled_buffer(50, 1, 50, episode_len={0: 2}), batch_size=4, length=4)


def test_optimize_memory_usage_buffer_is_rejected():
    buffer = ReplayBuffer(
        10, OBS_SPACE, ACTION_SPACE, device="cpu", optimize_memory_usage=True, handle_timeout_termination=False
    )
    with pytest.raises(ValueError, match="optimize_memory_usage=True"):
        sample_windows(buffer, batch_size=1, length=1)


def test_time_range_restricts_windows_to_chronological_rows():
    buffer = filled_buffer(30, 1, 45, episode_len={0: 1000})  # wrapped: oldest step is 15
    windows = sample_windows(buffer, batch_size=200, length=2, time_range=(5, 10), rng=np.random.default_rng(0))
    steps = windows.observations[..., 0].numpy()
    assert steps.min() >= 15 + 5 and steps[:-1].max() <= 15 + 9


def test_sampling_is_uniform_over_valid_windows_when_candidates_run_short():
    # episodes of 3 and 4 steps, windows of 3: 5 starts in 12 are valid, so 2 * batch candidates rarely suffice
    # and every batch is completed from the enumerated valid windows; each valid window must be equally likely
    buffer = filled_buffer(60, 2, 30, episode_len={0: 3, 1: 4})
    rng = np.random.default_rng(0)
    counts: dict[tuple[int, int], int] = {}
    for _ in range(400):
        windows = sample_windows(buffer, batch_size=16, length=3, rng=rng)
        for step, env in zip(windows.observations[0, :, 0].numpy(), windows.observations[0, :, 1].numpy()):
            counts[int(step), int(env)] = counts.get((int(step), int(env)), 0) + 1
    valid = {(s, e) for s in range(28) for e in range(2) if brute_force_valid(buffer, s, e, 3)}
    assert set(counts) == valid  # no invalid window, every valid one drawn
    observed = np.array([counts[key] for key in sorted(valid)])
    expected = observed.sum() / len(valid)
    chi2 = ((observed - expected) ** 2 / expected).sum()
    # 24 valid of 56 candidates (43%): 32 candidates give about 14 valid windows for a batch of 16, so nearly
    # every batch is completed from the enumeration. 99.9% quantile of chi-square with 23 degrees of freedom:
    # 49.7 (a wrong weighting, e.g. a start drawn first and then its first valid env, lands far above it)
    assert len(valid) == 24 and chi2 < 49.7, (chi2, observed)


def test_sampling_draws_the_rejection_loops_first_round_when_it_suffices():
    # the same draws the sampler made before it lost its retry loop: the first 2 * batch candidates, first valid kept
    buffer = filled_buffer(400, 2, 150, episode_len={0: 40, 1: 55})
    rng_old, rng_new = np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(20):
        candidates = rng_old.integers(0, 150 - 4 + 1, size=64), rng_old.integers(0, 2, size=64)
        keep = window_start_is_valid(buffer, *candidates, 4)
        expected = candidates[0][keep][:32], candidates[1][keep][:32]
        assert len(expected[0]) == 32
        starts, envs = sample_window_starts(buffer, 32, 4, rng=rng_new)
        np.testing.assert_array_equal(starts, expected[0])
        np.testing.assert_array_equal(envs, expected[1])


def test_sampler_draws_are_those_main_drew_before_the_loop_went():
    # golden digest of benchmarks/mle_checksum.py's 80 seeded batches (NumPy's global and Generator streams),
    # printed by the sampler with its retry loop, before this change; integer draws, so any machine gives it
    from benchmarks.mle_checksum import sampler_digest

    assert sampler_digest() == "cdb89428be9b8d8454e9c9c672852c8d3c70687326f5ec933c39724e71b9b0ba"
