"""
Reading replay buffers as SB3 saves them (``model.save_replay_buffer(path)`` pickles the ``ReplayBuffer``).

Rows are addressed in chronological order (see :mod:`sb3_invariant_mbrl.buffers`): row 0 is the oldest kept
time step of every env column, whether or not the ring buffer has wrapped. Splits by time are made on rows;
a row holds one transition per env, so ``n`` transitions are ``n // n_envs`` rows.
"""

import hashlib
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.save_util import load_from_pkl

from sb3_invariant_mbrl.buffers import check_window_buffer, chronological_rows, chronological_size
from sb3_invariant_mbrl.offline.errors import OfflineInputError


class ReplayBufferError(OfflineInputError):
    """A file that cannot be read as a replay buffer, or a buffer too small for what was asked."""


def load_replay_buffer(path: str | Path) -> ReplayBuffer:
    """
    Load and check a replay buffer written by SB3's ``save_replay_buffer``.

    :param path: The ``.pkl`` file (the suffix may be left out, as in SB3).
    :raise ReplayBufferError: When the file is missing, is not a pickled ``ReplayBuffer``, holds dict
        observations, was saved with ``optimize_memory_usage=True`` or holds no transition.
    """
    path = Path(path)
    if not path.exists() and path.with_suffix(".pkl").exists():
        path = path.with_suffix(".pkl")
    if not path.is_file():
        raise ReplayBufferError(
            f"No replay buffer at {path}: write one with `model.save_replay_buffer(path)` or the `collect` command."
        )
    try:
        buffer = load_from_pkl(path)
    except (
        pickle.UnpicklingError,
        EOFError,
        UnicodeDecodeError,
        AttributeError,
        ImportError,
        IndexError,
        TypeError,
        ValueError,
    ) as error:
        raise ReplayBufferError(
            f"{path} is not a pickled SB3 replay buffer ({type(error).__name__}: {error}). "
            "Pass the file written by `model.save_replay_buffer(path)` (or `collect --output`), not a saved model (.zip) or "
            "another file."
        ) from error
    check_replay_buffer(buffer, source=str(path))
    return buffer


def check_replay_buffer(buffer: object, source: str = "the buffer") -> None:
    """Raise :class:`ReplayBufferError` saying why and what to do, unless ``buffer`` can be evaluated."""
    if isinstance(buffer, DictReplayBuffer):
        raise ReplayBufferError(
            f"{source} is a {type(buffer).__name__} (dict observations); model-error evaluation needs flat vector "
            "observations. Collect with a flattened observation space (gymnasium.wrappers.FlattenObservation)."
        )
    if not isinstance(buffer, ReplayBuffer):
        raise ReplayBufferError(
            f"{source} holds a {type(buffer).__module__}.{type(buffer).__name__}, not an SB3 ReplayBuffer. "
            "Pass the file written by `model.save_replay_buffer(path)` (or `collect --output`)."
        )
    if buffer.optimize_memory_usage:
        raise ReplayBufferError(
            f"{source} was saved with optimize_memory_usage=True: it keeps no next_observations, so the real "
            "terminal observations at episode ends are lost. Collect again with optimize_memory_usage=False."
        )
    check_window_buffer(buffer)
    if len(buffer.obs_shape) != 1:
        raise ReplayBufferError(
            f"{source} has observations of shape {buffer.obs_shape}; the world model needs 1-D state vectors."
        )
    if chronological_size(buffer) == 0:
        raise ReplayBufferError(f"{source} is empty: no transition was stored.")


@dataclass(frozen=True)
class BufferSummary:
    """What a buffer holds, counted over its valid rows."""

    n_envs: int
    rows: int
    transitions: int
    obs_dim: int
    action_dim: int
    terminations: int
    truncations: int
    wrapped: bool

    def __str__(self) -> str:
        ring = ", buffer full (read in ring order)" if self.wrapped else ""
        return (
            f"{self.transitions} transitions ({self.rows} steps x {self.n_envs} envs{ring}), obs_dim={self.obs_dim}, "
            f"action_dim={self.action_dim}, {self.terminations} terminations, {self.truncations} time-limit truncations"
        )


def summarize(buffer: ReplayBuffer) -> BufferSummary:
    rows = chronological_rows(buffer, 0, chronological_size(buffer))
    dones = buffer.dones[rows].astype(bool)
    timeouts = buffer.timeouts[rows].astype(bool) if buffer.handle_timeout_termination else np.zeros_like(dones)
    return BufferSummary(
        n_envs=buffer.n_envs,
        rows=len(rows),
        transitions=len(rows) * buffer.n_envs,
        obs_dim=int(buffer.obs_shape[0]),
        action_dim=int(buffer.action_dim),
        terminations=int((dones & ~timeouts).sum()),
        truncations=int((dones & timeouts).sum()),
        wrapped=bool(buffer.full),
    )


def data_fingerprint(buffer: ReplayBuffer) -> str:
    """
    A digest of the transitions ``buffer`` holds, in chronological order (observations, actions, rewards, next
    observations, dones, timeouts): two buffers with the same digest hold the same data. ``--resume`` records it, so
    that a buffer rebuilt under the same path (``collect`` is not bit-reproducible across machines) is not mixed
    with the results of the old one.
    """
    rows = chronological_rows(buffer, 0, chronological_size(buffer))
    digest = hashlib.sha256()
    arrays = [buffer.observations, buffer.actions, buffer.rewards, buffer.next_observations, buffer.dones]
    for array in arrays + ([buffer.timeouts] if buffer.handle_timeout_termination else []):
        digest.update(np.ascontiguousarray(array[rows], dtype=np.float64).tobytes())
    return digest.hexdigest()[:16]


@dataclass(frozen=True)
class TimeSplit:
    """Chronological row ranges ``[start, stop)`` of the training and the held-out data."""

    train: tuple[int, int]
    test: tuple[int, int]


def transitions_to_rows(buffer: ReplayBuffer, transitions: int) -> int:
    """Rows holding ``transitions`` transitions (rounded down to whole rows of ``n_envs`` transitions)."""
    return transitions // buffer.n_envs


def time_split(
    buffer: ReplayBuffer, train_size: int, test_size: int, test_slice: str = "end", largest_train_size: int | None = None
) -> TimeSplit:
    """
    Train on the first ``train_size`` transitions in time order; hold out ``test_size`` later transitions.

    :param test_slice: ``"end"``: the last ``test_size`` transitions of the buffer, the same held-out set for
        every training size (the newest policy's data); ``"next"``: the ``test_size`` transitions right after
        the training data.
    :param largest_train_size: With ``"end"``, the largest training size of the experiment: the check that
        training and test data do not overlap is made for it, so every size shares one test set.
    :raise ReplayBufferError: When the buffer holds too few transitions for the split.
    """
    n_rows = chronological_size(buffer)
    train_rows, test_rows = transitions_to_rows(buffer, train_size), transitions_to_rows(buffer, test_size)
    if train_rows < 1 or test_rows < 1:
        raise ReplayBufferError(
            f"Training ({train_size}) and test ({test_size}) sizes must each be at least n_envs={buffer.n_envs} transitions."
        )
    if test_slice == "end":
        needed = transitions_to_rows(buffer, max(train_size, largest_train_size or 0)) + test_rows
        test = (n_rows - test_rows, n_rows)
    elif test_slice == "next":
        needed = train_rows + test_rows
        test = (train_rows, train_rows + test_rows)
    else:
        raise ValueError(f"test_slice must be 'end' or 'next', got {test_slice!r}.")
    if needed > n_rows:
        raise ReplayBufferError(
            f"The buffer holds {n_rows * buffer.n_envs} transitions ({n_rows} steps x {buffer.n_envs} envs), but training on "
            f"{max(train_size, largest_train_size or 0) if test_slice == 'end' else train_size} and holding out {test_size} "
            f"needs {needed * buffer.n_envs}. Use smaller --sizes / --test-size or collect a longer buffer."
        )
    return TimeSplit(train=(0, train_rows), test=test)
