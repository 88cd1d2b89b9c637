"""
Length-``T`` windows of consecutive transitions from SB3's ``ReplayBuffer``.

SB3 stores arrays shaped ``(buffer_size // n_envs, n_envs, ...)``: consecutive rows of one env column are
consecutive time steps of that env. A window is valid when its ``T`` rows are written, lie in ring order
without crossing the write position ``pos`` (where the newest row meets the oldest), and no transition
before its last one ends an episode (termination or time-limit truncation). Its last transition may end one:
its next observation is the real terminal observation SB3 keeps in ``next_observations``.

SB3 resets the envs at a ``learn()`` call after ``load()`` or with ``reset_num_timesteps=True`` without ending
the episode in the buffer; :func:`mark_episode_break` marks that row as a time-limit truncation so that the
same validity check keeps windows from chaining across the reset.

Rows are addressed in chronological order: index 0 is the oldest valid row (``pos`` once the buffer is
full, else 0), which is what the offline evaluation needs to split data by time.
"""

from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer


@dataclass
class TransitionWindows:
    """
    A batch of windows of ``T`` consecutive transitions, time first.

    :param observations: ``(T + 1, batch, obs_dim)``: the ``T + 1`` states the window visits.
    :param actions: ``(T, batch, action_dim)``, scaled to [-1, 1] as SB3 stores them.
    :param rewards: ``(T, batch)``.
    :param terminated: ``(T, batch)``: true termination (1.0) after each transition; only the last can be 1.
    """

    observations: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    terminated: th.Tensor

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])

    @property
    def batch_size(self) -> int:
        return int(self.actions.shape[1])


def chronological_size(buffer: ReplayBuffer) -> int:
    """Number of valid rows (time steps per env column) in the buffer."""
    return buffer.buffer_size if buffer.full else buffer.pos


def _oldest_row(buffer: ReplayBuffer) -> int:
    return buffer.pos if buffer.full else 0


def check_window_buffer(buffer: ReplayBuffer) -> None:
    """Raise a clear error for a buffer that windows cannot be read from."""
    if not isinstance(buffer, ReplayBuffer):
        raise TypeError(f"Expected an SB3 ReplayBuffer, got {type(buffer).__name__}.")
    if buffer.optimize_memory_usage:
        raise ValueError(
            "This replay buffer was created with optimize_memory_usage=True, which does not keep "
            "next_observations (terminal observations are lost); windows need them. "
            "Use optimize_memory_usage=False."
        )


def mark_episode_break(buffer: ReplayBuffer) -> np.ndarray:
    """
    End every env's episode at the newest stored transition, as a time-limit truncation (``dones=1``,
    ``timeouts=1``): call it before the envs are reset without an episode end being stored.

    Windows then stop at that transition, while SAC's critic target (``dones * (1 - timeouts)``) and the
    termination label still bootstrap through it; transitions that already end an episode are left as
    they are. (A buffer with ``handle_timeout_termination=False`` treats every truncation as terminal in
    SAC's target, this one too.)

    :return: The env columns that were marked (empty for an empty buffer).
    """
    if chronological_size(buffer) == 0:
        return np.zeros(0, dtype=int)
    newest = (buffer.pos - 1) % buffer.buffer_size
    columns = np.flatnonzero(~buffer.dones[newest].astype(bool))
    buffer.dones[newest, columns] = 1.0
    buffer.timeouts[newest, columns] = 1.0
    return columns


def window_start_is_valid(buffer: ReplayBuffer, starts: np.ndarray, env_indices: np.ndarray, length: int) -> np.ndarray:
    """
    Whether each window, given by its chronological start and env column, is valid (see module docstring).

    :param starts: Chronological start indices, shape ``(n,)``.
    :param env_indices: Env column of each window, shape ``(n,)``.
    :param length: Number of transitions ``T`` per window.
    """
    n_rows = chronological_size(buffer)
    inside = (starts >= 0) & (starts + length <= n_rows)
    if length <= 1:
        return inside
    offsets = np.arange(length - 1)
    rows = (_oldest_row(buffer) + np.clip(starts, 0, max(n_rows - length, 0))[:, None] + offsets) % buffer.buffer_size
    ends_early = buffer.dones[rows, env_indices[:, None]].astype(bool).any(axis=1)
    return inside & ~ends_early


def _clipped_range(buffer: ReplayBuffer, time_range: tuple[int, int] | None) -> tuple[int, int]:
    """``time_range`` (the whole buffer by default) clipped to the chronological rows the buffer holds."""
    n_rows = chronological_size(buffer)
    lo, hi = time_range if time_range is not None else (0, n_rows)
    return max(lo, 0), min(hi, n_rows)


def _integers(rng: np.random.Generator | None, low: int, high: int, size: int) -> np.ndarray:
    return rng.integers(low, high, size=size) if rng is not None else np.random.randint(low, high, size=size)


def sample_window_starts(
    buffer: ReplayBuffer,
    batch_size: int,
    length: int,
    time_range: tuple[int, int] | None = None,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """
    Uniformly sample valid windows, independently, with no loop: ``2 * batch_size`` candidate (start, env) pairs
    are drawn uniformly and the first ``batch_size`` valid ones kept (rejection, one vectorised check); in the
    rare case that fewer are valid, the rest are drawn, with one more call, from the enumerated valid windows
    (:func:`all_window_starts`). Both parts are uniform over the valid windows, so every sampled window is.
    When the candidates suffice (episodes much longer than the window), the draws are exactly those of the
    earlier rejection loop's first round, so seeded runs reproduce.

    :param batch_size: Number of windows.
    :param length: Number of transitions ``T`` per window.
    :param time_range: ``(start, stop)`` chronological rows the whole window must lie in; the whole buffer by default.
    :param rng: Generator to draw from; NumPy's global one by default (seeded by SB3's ``set_random_seed``).
    :return: Chronological start indices and env columns, each of shape ``(batch_size,)``.
    """
    check_window_buffer(buffer)
    lo, hi = _clipped_range(buffer, time_range)
    if hi - lo < length:
        raise ValueError(
            f"Cannot sample windows of {length} transitions: the buffer (range {lo}:{hi}) holds only "
            f"{max(hi - lo, 0)} time steps per env. Collect more data or use a shorter horizon."
        )
    starts = _integers(rng, lo, hi - length + 1, 2 * batch_size)
    envs = _integers(rng, 0, buffer.n_envs, 2 * batch_size)
    keep = np.flatnonzero(window_start_is_valid(buffer, starts, envs, length))[:batch_size]
    starts, envs = starts[keep], envs[keep]
    missing = batch_size - len(keep)
    if missing == 0:
        return starts, envs
    valid_starts, valid_envs = all_window_starts(buffer, length, time_range=(lo, hi))
    if len(valid_starts) == 0:
        raise ValueError(
            f"Could not find {batch_size} windows of {length} transitions without an episode end inside: "
            "episodes in this buffer are too short for this horizon."
        )
    chosen = _integers(rng, 0, len(valid_starts), missing)
    return np.concatenate([starts, valid_starts[chosen]]), np.concatenate([envs, valid_envs[chosen]])


def gather_windows(
    buffer: ReplayBuffer, starts: np.ndarray, env_indices: np.ndarray, length: int, device: th.device | str = "cpu"
) -> TransitionWindows:
    """Read the windows starting at the given chronological rows and env columns (no validity check)."""
    rows = (_oldest_row(buffer) + starts[None, :] + np.arange(length)[:, None]) % buffer.buffer_size  # (T, B)
    envs = np.broadcast_to(env_indices[None, :], rows.shape)
    first = buffer.observations[rows[0], env_indices][None]
    observations = np.concatenate([first, buffer.next_observations[rows, envs]], axis=0)
    dones = buffer.dones[rows, envs]
    timeouts = buffer.timeouts[rows, envs] if buffer.handle_timeout_termination else np.zeros_like(dones)

    def as_tensor(array: np.ndarray) -> th.Tensor:
        return th.as_tensor(np.asarray(array, dtype=np.float32), device=device)

    return TransitionWindows(
        observations=as_tensor(observations),
        actions=as_tensor(buffer.actions[rows, envs]),
        rewards=as_tensor(buffer.rewards[rows, envs]),
        terminated=as_tensor(dones * (1.0 - timeouts)),
    )


def sample_windows(
    buffer: ReplayBuffer,
    batch_size: int,
    length: int,
    device: th.device | str = "cpu",
    time_range: tuple[int, int] | None = None,
    rng: np.random.Generator | None = None,
) -> TransitionWindows:
    """Sample ``batch_size`` valid windows of ``length`` transitions (see :func:`sample_window_starts`)."""
    starts, envs = sample_window_starts(buffer, batch_size, length, time_range=time_range, rng=rng)
    return gather_windows(buffer, starts, envs, length, device=device)


def chronological_rows(buffer: ReplayBuffer, start: int, stop: int) -> np.ndarray:
    """Storage rows of the chronological rows ``start:stop`` (clipped to the valid ones), oldest first."""
    n_rows = chronological_size(buffer)
    start, stop = max(start, 0), min(stop, n_rows)
    return (_oldest_row(buffer) + np.arange(start, max(stop, start))) % buffer.buffer_size


def all_window_starts(
    buffer: ReplayBuffer, length: int, time_range: tuple[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """
    Every valid window of ``length`` transitions lying wholly in ``time_range`` (chronological rows, the whole
    buffer by default), in time order and, at equal time, env order; for scoring on a fixed set of windows.

    :return: Chronological start indices and env columns, each of shape ``(n,)`` (``n`` may be 0).
    """
    check_window_buffer(buffer)
    lo, hi = _clipped_range(buffer, time_range)
    starts = np.repeat(np.arange(lo, max(hi - length + 1, lo)), buffer.n_envs)
    envs = np.tile(np.arange(buffer.n_envs), len(starts) // buffer.n_envs)
    keep = window_start_is_valid(buffer, starts, envs, length)
    return starts[keep], envs[keep]
