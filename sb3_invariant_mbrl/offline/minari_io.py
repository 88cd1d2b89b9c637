"""
Minari datasets in the offline commands: read one into the same in-memory ``ReplayBuffer`` that
:func:`~sb3_invariant_mbrl.offline.replay.load_replay_buffer` gives, and write an SB3 buffer as one.

Reading. The episodes are laid end to end, in their stored order, in one env column (``n_envs=1``): row ``t`` is
one transition, ``next_observations`` the episode's next observation (the real terminal one at its end).
Minari's flags map onto SB3's as SB3's ``VecEnv`` sets them: ``dones = terminations | truncations`` and
``timeouts = truncations & ~terminations`` (a step both terminated and truncated is a true termination). The
end of an episode flagged neither (possible in datasets not written by Minari's ``DataCollector``) is taken
as a truncation, the rule ``DataCollector`` itself applies, so no window runs from one episode into the next.
Actions are scaled to [-1, 1] by the dataset's action space, as SB3 stores them (kept as they are where a
bound is infinite). Nothing is downloaded: a dataset id must be in Minari's local storage
(``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``).

Writing. Each env column of the buffer, in time order, is cut into episodes at its ``dones``; an episode's
observations are its stored ones plus the last ``next_observation``, its actions unscaled to the env's
units, ``terminations = dones & ~timeouts`` and ``truncations = dones & timeouts``. A column's last,
unfinished episode is marked truncated (Minari's convention); episodes are written in the order of their
first step. Only ``minari[hdf5]`` is needed (``create_dataset_from_buffers``, no jax).
"""

import os
import re
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_invariant_mbrl.buffers import chronological_rows, chronological_size
from sb3_invariant_mbrl.offline.replay import ReplayBufferError, load_replay_buffer

INSTALL_HINT = "pip install 'minari[hdf5]>=0.5,<0.6' (from a clone of this repository: pip install -e '.[minari]')"

#: ``(namespace/)name-vN``, Minari's dataset id form (a version is required); told apart from file paths by it.
DATASET_ID = re.compile(r"^(?:[-\w]+/)*[-\w]+-v\d+$")


class MinariDatasetError(ReplayBufferError):
    """A Minari dataset that is missing, cannot be read, or holds data the world model cannot use."""


class SourceNotFoundError(MinariDatasetError):
    """No replay-buffer file, Minari dataset directory or local Minari dataset at the source given."""


class MinariNotInstalledError(MinariDatasetError):
    """Minari (with its HDF5 storage) is not installed, so a Minari dataset id cannot be looked up."""


def import_minari() -> Any:
    """The ``minari`` module, or a :class:`MinariDatasetError` saying how to install it (h5py included)."""
    try:
        import h5py  # noqa: F401  (Minari's default storage; a plain `pip install minari` lacks it)
        import minari
    except ImportError as error:
        raise MinariNotInstalledError(
            f"Minari datasets need the minari package with its HDF5 storage ({error}): {INSTALL_HINT}."
        ) from error
    return minari


def is_dataset_id(text: str) -> bool:
    """Whether ``text`` has the form of a Minari dataset id, e.g. ``mujoco/pendulum/expert-v0``."""
    return bool(DATASET_ID.match(text))


def _datasets_root() -> str:
    return os.environ.get("MINARI_DATASETS_PATH") or os.path.join("~", ".minari", "datasets")


def _local_path(dataset_id: str) -> Path:
    """Where Minari keeps ``dataset_id`` locally (under ``MINARI_DATASETS_PATH`` when set)."""
    import_minari()
    from minari.storage.datasets_root_dir import get_dataset_path

    return Path(get_dataset_path(dataset_id))


def dataset_data_path(source: str | Path) -> Path:
    """
    The ``data`` folder of a Minari dataset given by its directory (or that ``data`` folder) or its local id.

    :raise MinariDatasetError: When there is no such dataset; for an id, the message says how to download it.
    """
    import_minari()
    path = Path(source)
    if path.is_dir():
        for candidate in (path / "data", path):
            if (candidate / "metadata.json").is_file():
                return candidate
        raise MinariDatasetError(f"{path} is a directory but not a Minari dataset (no data/metadata.json in it).")
    if not is_dataset_id(str(source)):
        raise MinariDatasetError(
            f"{source!r} is neither a Minari dataset directory nor a dataset id of the form (namespace/)name-vN."
        )
    data = _local_path(str(source)) / "data"
    if not (data / "metadata.json").is_file():
        raise SourceNotFoundError(
            f"Minari dataset {source} is not in local storage ({_datasets_root()}; set MINARI_DATASETS_PATH to look "
            "elsewhere); "
            f"this command never downloads: get it with `minari download {source}`."
        )
    return data


def check_spaces(observation_space: gym.Space, action_space: gym.Space, source: str) -> None:
    """Raise :class:`MinariDatasetError` unless observations are flat vectors and actions continuous."""
    if isinstance(observation_space, (spaces.Dict, spaces.Tuple)):
        raise MinariDatasetError(
            f"{source} has {type(observation_space).__name__} observations ({observation_space}); model-error evaluation "
            "needs flat "
            "vector observations: write the dataset from an env wrapped in gymnasium.wrappers.FlattenObservation."
        )
    if not isinstance(observation_space, spaces.Box):
        raise MinariDatasetError(
            f"{source} has {type(observation_space).__name__} observations; the world model needs a Box of 1-D state vectors."
        )
    if len(observation_space.shape) != 1:
        kind = "image observations" if len(observation_space.shape) in (2, 3) else "observations"
        raise MinariDatasetError(
            f"{source} has {kind} of shape {observation_space.shape}; the world model needs 1-D state vectors, not pixels: "
            "use a dataset of the env's state observations."
        )
    if not (isinstance(action_space, spaces.Box) and len(action_space.shape) == 1):
        raise MinariDatasetError(f"{source} has {action_space} actions; the world model needs continuous (1-D Box) actions.")


def _bounded(space: spaces.Box) -> bool:
    return bool(np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)))


def scale_actions(actions: np.ndarray, space: spaces.Box) -> np.ndarray:
    """Env units -> [-1, 1], SB3's ``policy.scale_action`` (in float64); unchanged where a bound is infinite."""
    if not _bounded(space):
        return actions
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    return 2.0 * ((np.asarray(actions, dtype=np.float64) - low) / (high - low)) - 1.0


def unscale_actions(actions: np.ndarray, space: spaces.Box) -> np.ndarray:
    """[-1, 1] -> env units, SB3's ``policy.unscale_action`` (in the space's dtype, as the env received them)."""
    if not _bounded(space):
        return actions
    low, high = space.low, space.high
    return (low + (0.5 * (actions.astype(space.dtype) + 1.0) * (high - low))).astype(space.dtype)


def episodes_to_buffer(episodes: Any, observation_space: spaces.Box, action_space: spaces.Box) -> ReplayBuffer:
    """
    Lay episodes (objects or dicts with ``observations`` (T + 1), ``actions``, ``rewards``, ``terminations``
    and ``truncations`` (T)) end to end in a one-column ``ReplayBuffer``, with the rules of the module docstring.
    """
    parts: dict[str, list[np.ndarray]] = {key: [] for key in ("obs", "next_obs", "actions", "rewards", "dones", "timeouts")}
    for episode in episodes:
        get = episode.get if isinstance(episode, dict) else lambda key, episode=episode: getattr(episode, key)
        observations, rewards = np.asarray(get("observations")), np.asarray(get("rewards"))
        steps = len(rewards)
        if steps == 0:
            continue
        terminated, truncated = np.asarray(get("terminations"), dtype=bool), np.asarray(get("truncations"), dtype=bool)
        ends = terminated | truncated
        ends[-1] = True
        parts["obs"].append(observations[:-1])
        parts["next_obs"].append(observations[1:])
        parts["actions"].append(scale_actions(np.asarray(get("actions")), action_space))
        parts["rewards"].append(rewards)
        parts["dones"].append(ends)
        parts["timeouts"].append(ends & ~terminated)
    data = {key: np.concatenate(value) if value else np.zeros(0) for key, value in parts.items()}
    total = len(data["rewards"])
    buffer = ReplayBuffer(total + 1, observation_space, action_space, device="cpu", n_envs=1, handle_timeout_termination=True)
    obs_dim, action_dim = observation_space.shape[0], action_space.shape[0]
    buffer.observations[:total, 0] = data["obs"].reshape(total, obs_dim)
    buffer.next_observations[:total, 0] = data["next_obs"].reshape(total, obs_dim)
    buffer.actions[:total, 0] = data["actions"].reshape(total, action_dim)
    buffer.rewards[:total, 0] = data["rewards"]
    buffer.dones[:total, 0] = data["dones"]
    buffer.timeouts[:total, 0] = data["timeouts"]
    buffer.pos = total
    return buffer


def load_minari_dataset(source: str | Path) -> ReplayBuffer:
    """
    Read a local Minari dataset (its id or its directory) as a one-column SB3 ``ReplayBuffer``; never downloads.

    :raise MinariDatasetError: When minari is not installed, the dataset is not present locally, or it holds
        dict, tuple, image or other non-vector observations, non-continuous actions, or no step.
    """
    minari = import_minari()
    data_path = dataset_data_path(source)
    try:
        dataset = minari.MinariDataset(data_path)
    except (ValueError, KeyError, OSError) as error:
        raise MinariDatasetError(f"Cannot read the Minari dataset at {data_path}: {error}") from error
    check_spaces(dataset.observation_space, dataset.action_space, f"Minari dataset {source}")
    if dataset.total_steps == 0:
        raise MinariDatasetError(f"Minari dataset {source} is empty: it holds no step.")
    return episodes_to_buffer(dataset.iterate_episodes(), dataset.observation_space, dataset.action_space)


def load_offline_data(source: str | Path) -> ReplayBuffer:
    """
    What the offline commands read: an SB3 replay-buffer file, a Minari dataset directory, or a local Minari dataset id.

    A path that exists (or exists with ``.pkl``) is a buffer file, or a Minari dataset if it is a directory;
    otherwise a text of the form ``(namespace/)name-vN`` is a Minari dataset id.
    """
    path = Path(source)
    if path.is_dir():
        return load_minari_dataset(path)
    if path.exists() or path.with_name(path.name + ".pkl").exists() or path.with_suffix(".pkl").exists():
        return load_replay_buffer(path)
    if is_dataset_id(str(source)):
        return load_minari_dataset(str(source))
    raise SourceNotFoundError(
        f"No replay buffer or Minari dataset at {source}: pass a file written by `model.save_replay_buffer(path)` (or "
        "`collect`), "
        "a Minari dataset directory, or a local Minari dataset id such as mujoco/pendulum/expert-v0."
    )


def buffer_episodes(buffer: ReplayBuffer, action_space: spaces.Box) -> list[dict[str, np.ndarray]]:
    """Cut each env column of ``buffer`` into episodes (the writing rules of the module docstring), oldest first."""
    rows = chronological_rows(buffer, 0, chronological_size(buffer))
    timeouts_all = buffer.timeouts if buffer.handle_timeout_termination else np.zeros_like(buffer.dones)
    found: list[tuple[int, int, dict[str, np.ndarray]]] = []
    for env in range(buffer.n_envs):
        dones = buffer.dones[rows, env].astype(bool)
        timeouts = timeouts_all[rows, env].astype(bool) & dones
        stops = [*(np.flatnonzero(dones) + 1).tolist(), len(rows)]
        start = 0
        for stop in stops:
            if stop <= start:
                continue
            span = rows[start:stop]
            truncated = timeouts[start:stop].copy()
            if stop == len(rows) and not dones[stop - 1]:
                truncated[-1] = True  # the column's unfinished last episode
            episode = {
                "observations": np.concatenate([buffer.observations[span, env], buffer.next_observations[span[-1:], env]]),
                "actions": unscale_actions(buffer.actions[span, env], action_space),
                "rewards": buffer.rewards[span, env].astype(np.float64),
                "terminations": dones[start:stop] & ~timeouts[start:stop],
                "truncations": truncated,
            }
            found.append((start, env, episode))
            start = stop
    return [episode for _start, _env, episode in sorted(found, key=lambda item: item[:2])]


def check_new_dataset_id(dataset_id: str) -> Path:
    """
    Check, before any long work, that ``dataset_id`` can be written to Minari's local storage.

    :return: The dataset's directory.
    :raise MinariDatasetError: When minari is missing, the id is malformed, or the dataset exists already.
    """
    import_minari()
    if not is_dataset_id(dataset_id):
        raise MinariDatasetError(
            f"{dataset_id!r} is not a Minari dataset id: use the form (namespace/)name-vN, e.g. sb3/pendulum/sac-v0."
        )
    path = _local_path(dataset_id)
    if path.exists():
        raise MinariDatasetError(
            f"Minari dataset {dataset_id} exists already at {path}: pick another name or version, or delete it (`minari "
            f"delete {dataset_id}`)."
        )
    return path


def write_minari_dataset(
    buffer: ReplayBuffer, dataset_id: str, env_id: str, algorithm_name: str | None = None, description: str | None = None
) -> Path:
    """
    Write ``buffer`` (collected on ``env_id``) as the local Minari dataset ``dataset_id``.

    :param algorithm_name: Stored in the dataset's metadata, e.g. ``"SB3 SAC"``.
    :param description: Stored in the dataset's metadata.
    :return: The dataset's directory.
    """
    path = check_new_dataset_id(dataset_id)
    from minari.data_collector.episode_buffer import EpisodeBuffer

    env = gym.make(env_id)
    try:
        check_spaces(env.observation_space, env.action_space, env_id)
        action_space = env.action_space
        assert isinstance(action_space, spaces.Box)
        episodes = [EpisodeBuffer(id=i, **episode) for i, episode in enumerate(buffer_episodes(buffer, action_space))]
        with warnings.catch_warnings():  # Minari asks for author, e-mail, code link ...: optional metadata
            warnings.filterwarnings("ignore", message=r".*is set to None", category=UserWarning)
            import_minari().create_dataset_from_buffers(
                dataset_id,
                episodes,
                env=env,
                algorithm_name=algorithm_name,
                description=description,
            )
    finally:
        env.close()
    return path
